"""Lifted (cycle-domain) model of the EMV feedforward, seed 000 Sec. VI-C.

One valve event maps the learned input vector (Sec. VI-C)

    u = [u_l[n_fb - M + N] ... u_l[n_fb - 1] | y_r[n_fb] ... y_r[n_fb + N - 1]]

(M - N preset-voltage samples before the feedback switch n_fb, N reference
samples from it on; deviations from the closed loop's equilibrium) onto the
position samples ``y = [y[n_fb + 1] ... y[n_fb + N]]``.  Linearised,
``y = P u`` with (Eqs. (19)-(22))

    P = [p_phi h_phi^T | P_yr].

* ``h_phi`` (Eq. (20)): the lower flux at the switch from the preset
  voltage, through the constant-reluctance flux circuit
  ``phi(s)/u(s) = T_r / (s T_r + 1)``, zero-order-hold discretised.
* ``p_phi`` (Eq. (21)): the closed loop's output over the window for a unit
  flux deviation at the switch.  The paper finds it "by simulation".
  :func:`flux_response` takes the linear closed loop's initial-condition
  response (an initial state on the plant's coil state) as the clean
  equivalent; it misses what the preset does to the flight (V_fb) and the
  seat, and on the seed 000 LQR loop it is 3-10x too small in the first
  window samples and of the wrong shape after them.
  :func:`simulated_flux_response` determines it on the nonlinear loop.
* ``P_yr``: the convolution (Toeplitz) matrix of the closed loop's impulse
  response from ``y_r`` to ``y``.

The closed loop is any inner-loop controller's ``closed_loop()`` (a discrete
python-control StateSpace from the reference deviation to the position
deviation); nothing here knows which controller built it.
"""

from collections import namedtuple

import control
import numpy as np

__all__ = ['CONTACT_GAP', 'LiftedModel', 'averaged_time_constant', 'contact_clamp',
           'convolution_matrix', 'flux_impulse', 'flux_response', 'lifted_model',
           'markov_parameters', 'paper_time_constant', 'simulated_flux_response']

#: seed 000 Sec. IV: contact when the gap is below 10 um
CONTACT_GAP = 1.0e-5

#: the lifted model and its parts (SI units; ``P`` is N x M)
LiftedModel = namedtuple('LiftedModel', 'P p_phi h_phi P_yr n_out n_in sample_time '
                                        'time_constant')


def markov_parameters(sys, count):
    """Markov parameters ``[D, CB, CAB, ...]`` (``count`` of them) of a discrete SISO system.

    From python-control's ``impulse_response``, which for a discrete system
    applies an impulse of *unit area*, i.e. height ``1/dt``: its output is
    ``h[k] / dt``, so it is multiplied by ``dt`` here.
    """
    dt = sys.dt
    if dt is None or dt is True or dt == 0:
        raise ValueError('markov_parameters needs a discrete system with a numeric dt')
    t = np.arange(count) * dt
    r = control.impulse_response(sys, timepts=t, input_indices=0, output_indices=0)
    return np.ravel(r.outputs) * dt


def convolution_matrix(h, n_out):
    """``P_yr`` (n_out x n_out): ``y[n_fb + 1 + i] = sum_j h[i + 1 - j] y_r[n_fb + j]``.

    ``h`` = Markov parameters ``[D, CB, CAB, ...]`` (at least ``n_out + 1``);
    a nonzero ``D`` would reach one sample beyond the window and is dropped
    there (it never is for a strictly proper loop).
    """
    h = np.asarray(h, dtype=float)
    i, j = np.indices((n_out, n_out))
    lag = i + 1 - j
    return np.where(lag >= 0, h[np.clip(lag, 0, len(h) - 1)], 0.0)


def flux_impulse(time_constant, sample_time, count, gain=1.0):
    """``h_phi`` of Eq. (20): ``[h[count], ..., h[1]]`` of the ZOH-discretised
    ``gain T_r / (s T_r + 1)`` (``gain`` = 1 for a flux coil state; 1/L for a
    current state, see :func:`averaged_time_constant`)."""
    g = control.tf([gain * time_constant], [time_constant, 1.0])
    gd = control.sample_system(control.tf2ss(g), sample_time, method='zoh')
    h = markov_parameters(gd, count + 1)
    return h[1:][::-1].copy()


def flux_response(closed_loop, n_out, initial_state=None, coil_index=2):
    """``p_phi`` of Eq. (21): ``y[n_fb + 1 .. n_fb + n_out]`` for a unit flux at the switch.

    The initial-condition response of the linear closed loop, from
    ``initial_state`` (default: 1 on state ``coil_index``, the plant's coil
    state, every other state 0).  The default leaves the observer of an
    observer-based loop without the flux deviation; a caller that knows its
    observer's coordinates may pass the consistent state instead.
    """
    x0 = np.zeros(closed_loop.nstates)
    if initial_state is None:
        x0[coil_index] = 1.0
    else:
        x0[:] = initial_state
    t = np.arange(n_out + 1) * closed_loop.dt
    r = control.initial_response(closed_loop, timepts=t, initial_state=x0, output_indices=0)
    return np.ravel(r.outputs)[1:].copy()


def lifted_model(closed_loop, sample_time, n_out, n_in, time_constant, flux_gain=1.0,
                 initial_state=None, coil_index=2, p_phi=None):
    """Eqs. (19)-(22): ``P = [p_phi h_phi^T | P_yr]``, N = ``n_out`` rows, M = ``n_in`` columns.

    Parameters
    ----------
    closed_loop : control.StateSpace
        Discrete closed loop from ``y_r`` to ``y`` (deviations), sample time
        ``sample_time``.
    n_out, n_in : int
        N (window samples after the switch) and M > N (M - N preset samples).
    time_constant : float
        ``T_r`` of the flux circuit (s), e.g. :func:`paper_time_constant` or
        :func:`averaged_time_constant`.
    flux_gain, initial_state, coil_index
        See :func:`flux_impulse` and :func:`flux_response`.
    """
    if not 0 < n_out < n_in:
        raise ValueError(f'need 0 < N < M, got N = {n_out}, M = {n_in}')
    if abs(closed_loop.dt - sample_time) > 1e-12 * sample_time:
        raise ValueError(f'closed loop dt {closed_loop.dt} != sample_time {sample_time}')
    p_yr = convolution_matrix(markov_parameters(closed_loop, n_out + 1), n_out)
    if p_phi is None:
        p_phi = flux_response(closed_loop, n_out, initial_state, coil_index)
    else:
        p_phi = np.asarray(p_phi, dtype=float).reshape(n_out)
    h_phi = flux_impulse(time_constant, sample_time, n_in - n_out, flux_gain)
    p = np.hstack([np.outer(p_phi, h_phi), p_yr])
    return LiftedModel(p, p_phi, h_phi, p_yr, n_out, n_in, sample_time, time_constant)


def paper_time_constant(model):
    """Seed 000's ``T_r = (L_f + 0.5 dL_f) / R`` as printed (Sec. VI-C), for the
    hoffmann2003 models only.

    The printed value lies outside the model's own inductance range
    ``[L_f - dL_f, L_f]``; the midpoint would be ``L_f - 0.5 dL_f`` (see
    tests/test_ilc_learning.py).
    """
    return (model.l_f + 0.5 * model.dl_f) / model.resistance


def averaged_time_constant(model, y_switch=None, points=200, current=None):
    """"Averaged reluctance" time constant of the catching coil before the switch.

    Generic over the emv_plant models: at ``points`` gaps evenly spread over
    the flight before the switch (lower gap from ``2 y_seat`` down to the
    switch gap, default 0.3 mm), the coil's local decay rate
    ``lambda(g) = -d(dc/dt)/dc`` (c the model's coil state; ``R / L(g)`` for a
    flux state, i.e. R times the reluctance) is taken by central differences of
    ``model.derivatives`` at the coil state of ``current`` (default: the current
    whose resistive drop is 1/4 of the supply, the order of the preset; for an
    unsaturated coil the value does not matter).  The rates are averaged over
    the gap (the paper's "averaged reluctance value") and

        T_r = 1 / mean(lambda),   gain = mean(dc/du)

    are returned: ``gain`` is 1 for flux states (the paper's ``T_r / (s T_r + 1)``)
    and ``1/L`` for current states, for :func:`flux_impulse`.

    Returns
    -------
    (T_r, gain) : (float, float)
    """
    y_switch = -model.y_seat + 0.3e-3 if y_switch is None else float(y_switch)
    gap_fb = y_switch + model.y_seat
    if current is None:
        current = 0.25 * model.default_supply / model.coil_resistance()
    rates, gains = [], []
    for gap in np.linspace(gap_fb, 2.0 * model.y_seat, points):
        y = gap - model.y_seat
        c0 = model.coil_state(current, gap)
        s = [y, 0.0] + [0.0] * (len(model.state_names) - 2)
        dc = max(abs(c0), 1e-9) * 1e-6

        def rate(c, u, s=s):
            s2 = list(s)
            s2[2] = c
            return model.derivatives(s2, u, 0.0, 0.0)[2]
        rates.append(-(rate(c0 + dc, 0.0) - rate(c0 - dc, 0.0)) / (2.0 * dc))
        gains.append(rate(c0, 1.0) - rate(c0, 0.0))
    return 1.0 / float(np.mean(rates)), float(np.mean(gains))


def contact_clamp(y, i_c, y_seat):
    """Positions as the learner compares them: never below the 10 um contact gap
    of Sec. IV, and from window index ``i_c`` (first sample at or after the
    impact; None: no impact) on the armature counts as landed there."""
    floor = CONTACT_GAP - y_seat
    y = np.maximum(np.asarray(y, dtype=float), floor)
    if i_c is not None:
        y[max(i_c, 0):] = floor
    return y


def simulated_flux_response(run, h_phi, n_out, y_seat, u_pre, y_r=(), delta=1e-3):
    """``p_phi`` of Eq. (21) "determined by simulation" on the nonlinear loop.

    The preset window before the switch is perturbed by ``+/- delta h_phi /
    |h_phi|^2`` (by Eq. (20) a lower-flux change of ``+/- delta`` at the
    switch, as the lifted model sees it) around the preset ``u_pre``, with the
    reference ``y_r`` held, and the window outputs (compared as the learner
    does, :func:`contact_clamp`) are differenced centrally.  Unlike
    :func:`flux_response` this includes what the preset does to the flight
    before the switch (``V_fb``) and the seat.

    Parameters
    ----------
    run : callable
        ``run(u_pre, y_r) -> (y, k_fb, k_c)``: one event of the inner loop on
        the (simulated) plant with the release-indexed feedforward lists;
        ``y`` positions from the switch sample on, ``k_fb`` the switch sample,
        ``k_c`` the first sample at or after the impact (None: none).
    h_phi : array (M - N)
    n_out : int
    y_seat : float
    u_pre, y_r : sequence
        Operating point (release-indexed lists, last value holds).
    delta : float
        Flux change (Vs); both runs must switch at the baseline's sample.
    """
    h_phi = np.asarray(h_phi, dtype=float)
    n_pre = len(h_phi)
    u_pre = [float(v) for v in u_pre]
    _, k_fb, _ = run(u_pre, list(y_r))
    if k_fb is None or k_fb < n_pre:
        raise ValueError(f'baseline switches at {k_fb}, before the {n_pre}-sample preset window')
    base = np.array([u_pre[min(k, len(u_pre) - 1)] for k in range(k_fb)])
    outs = []
    for sign in (1.0, -1.0):
        u = base.copy()
        u[k_fb - n_pre:] += sign * delta * h_phi / (h_phi @ h_phi)
        y, k, k_c = run(list(u), list(y_r))
        if k != k_fb:
            raise ValueError(f'perturbed run switched at {k}, not {k_fb}: use a smaller delta')
        y = np.asarray(y[1:n_out + 1], dtype=float)
        y = np.concatenate([y, np.full(n_out - len(y), -y_seat)])
        outs.append(contact_clamp(y, None if k_c is None else k_c - k_fb - 1, y_seat))
    return (outs[0] - outs[1]) / (2.0 * delta)
