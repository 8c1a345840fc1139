"""Decoupling learning laws (seed 000 Sec. VI-B) and the per-direction learner.

Learning law, Eq. (10): ``u[k+1] = S u[k] + E (y_d - y[k])`` with, from the
SVD ``P = L [Sigma | 0] R^T`` of the lifted model, ``S = R Lambda_S R^T`` and
``E = R Lambda_E L^T``.  In the rotated coordinates every direction learns on
its own (Eqs. (14), (15)) with the rate ``|s_i - e_i sigma_i|``, which must be
below 1.  Laws (:data:`LAWS`):

* ``'paper'``: ``e_i = 1 / sigma_0``, ``s_i = 1`` on the range and 0 on the
  null space (Sec. VI-B): converges to the minimum-norm input, Eq. (18);
* ``'transpose'``: ``E = P^T / c`` (``e_i = sigma_i / c``, ``c`` default
  ``sigma_0^2``; any ``c > sigma_0^2 / 2`` converges);
* ``'pinv'``: ``E = P^+`` (``e_i = 1 / sigma_i``): one-step on the linear
  model, but amplifies everything in the small-sigma directions.

The input mixes volts and metres.  Its two blocks are scaled before the SVD
(``u = D u~``, ``P~ = P D``, the law designed for ``P~``, then mapped back):
without that the preset-voltage block's singular direction is ~1e-8 of
``sigma_0`` (its column norm is ~1e-5 of the reference block's and it lies
almost inside the reference block's range) and the preset voltage never
learns.  See :class:`ILCLearner` for the default.

Everything (SVD, law, filters, scaling) is designed once in the constructor;
:meth:`ILCLearner.update` is two mat-vec products plus bookkeeping.
"""

import math
from collections import namedtuple

import numpy as np
from scipy.signal import butter, filtfilt

from emv_ilc.lifted import CONTACT_GAP, contact_clamp, lifted_model

__all__ = ['DEFAULT_SIZES', 'LAWS', 'ConvergenceError', 'CycleData', 'Decoupling', 'DesignReport',
           'Eq9Planner', 'HermitePlanner', 'ILCLearner', 'Lifting', 'TrustRegion', 'Update',
           'decoupling_law']

LAWS = ('paper', 'transpose', 'pinv')

#: the decoupling law and the preset block's scaling (see :class:`ILCLearner`)
Decoupling = namedtuple('Decoupling', 'law gain transpose_c rcond check voltage_scale balance',
                        defaults=('paper', 1.0, None, None, 'raise', 'balanced', 1.0))
#: what one cycle's update may change (see :class:`ILCLearner`)
Update = namedtuple('Update', 'forgetting q_cutoff max_step_voltage max_step_reference',
                    defaults=(1.0, None, None, None))
#: bad cycles, backtracking and settling (see :class:`ILCLearner`)
TrustRegion = namedtuple('TrustRegion', 'fallback_ratio fallback_floor max_backtracks '
                                        'resume_ratio', defaults=(2.0, 0.1, 8, 2.0))
#: options of :func:`emv_ilc.lifted.lifted_model` and a given ``p_phi``
Lifting = namedtuple('Lifting', 'flux_gain initial_state coil_index p_phi',
                     defaults=(1.0, None, 2, None))

#: design-time convergence report: ``sigma`` singular values (N), ``e``, ``s``
#: (M) the law's diagonals, ``rates`` ``|s_i - e_i sigma_i|`` on the range and
#: ``|s_i|`` on the null space (M), ``failing`` the direction indices with rate
#: >= 1, ``rank`` the numerical rank, ``ok`` = no failing direction
DesignReport = namedtuple('DesignReport', 'law sigma e s rates failing rank ok')

#: one finished event as the learner needs it: ``y`` measured positions (m) from
#: the switch sample on (``y[0]`` at ``k_fb``), ``k_fb`` switch sample counted
#: from the release (None: never switched), ``y_fb``/``v_fb`` the controller's
#: estimates at the switch, ``v_c`` impact velocity (m/s, None if unknown or
#: missed), ``landed``, and optionally ``y_r`` the reference actually applied
#: from the switch on (only needed when the learner had issued none), ``k_c`` the
#: first sample at or after the first impact (from the plant's contact topic;
#: None: found from ``y`` with the 10 um contact gap of Sec. IV)
CycleData = namedtuple('CycleData', 'y k_fb y_fb v_fb v_c landed y_r k_c',
                       defaults=(None, True, None, None))


class ConvergenceError(ValueError):
    """A learning law violates ``|s_i - e_i sigma_i| < 1``; ``.report`` says where."""

    def __init__(self, report):
        self.report = report
        worst = report.failing[:8]
        super().__init__(
            f"ILC law '{report.law}' does not converge in {len(report.failing)} direction(s) "
            f"{list(worst)}{' ...' if len(report.failing) > 8 else ''}: rates "
            f"{[round(float(report.rates[i]), 4) for i in worst]} (need < 1)")


def decoupling_law(p, law='paper', gain=1.0, c=None, rcond=None, check='raise'):
    """``(S, E, report)`` of a decoupling learning law for ``P`` (N x M, M >= N), Sec. VI-B.

    Parameters
    ----------
    p : array (N, M)
    law : {'paper', 'transpose', 'pinv'}
    gain : float
        Multiplies every ``e_i`` (1 = the law as published; > 2 breaks the
        paper's law in its first direction).
    c : float, optional
        ``c`` of the transpose law, default ``sigma_0^2``.
    rcond : float, optional
        Singular values below ``rcond sigma_0`` are numerically zero (default
        ``M`` times the machine epsilon, numpy's rank convention); their
        directions count as null space (``s_i = e_i = 0``).
    check : {'raise', 'report'}
        Raise :class:`ConvergenceError` if a rate is >= 1, or only report it.
    """
    if law not in LAWS:
        raise ValueError(f"law must be one of {LAWS}, got {law!r}")
    p = np.asarray(p, dtype=float)
    n, m = p.shape
    if m < n:
        raise ValueError(f'need M >= N, got {p.shape}')
    left, sig, rt = np.linalg.svd(p)
    r = rt.T
    rcond = m * np.finfo(float).eps if rcond is None else float(rcond)
    live = sig > rcond * sig[0]
    if law == 'paper':
        e = np.full(n, gain / sig[0])
    elif law == 'transpose':
        c = sig[0] ** 2 if c is None else float(c)
        e = gain * sig / c
    else:
        e = np.where(live, gain / np.where(live, sig, 1.0), 0.0)
    e = np.where(live, e, 0.0)
    s = np.zeros(m)
    s[:n] = np.where(live, 1.0, 0.0)
    rates = np.concatenate([np.abs(s[:n] - e * sig), np.abs(s[n:])])
    failing = np.flatnonzero(rates >= 1.0)
    report = DesignReport(law, sig, e, s, rates, tuple(int(i) for i in failing),
                          int(live.sum()), len(failing) == 0)
    if not report.ok and check == 'raise':
        raise ConvergenceError(report)
    big_s = (r * s) @ r.T
    big_e = (r[:, :n] * e) @ left.T
    return big_s, big_e, report


class Eq9Planner:
    """Seed 000 Eq. (9): ``Y_d = -y_seat + gap_fb exp(V_fb t / gap_fb)``, the smooth
    continuation of the free flight from the estimated ``(Y_fb, V_fb)``.

    It reaches the 10 um contact gap only after ``(gap_fb/|V_fb|) ln(gap_fb/10 um)``
    and then moves at ``V_fb 10 um / gap_fb``: from Y_fb = -3.70 mm at about
    -1.1 m/s that is ~0.85 ms after the switch at ~0.04 m/s.
    """

    name = 'eq9'

    def __init__(self, y_seat):
        self.y_seat = float(y_seat)

    def __call__(self, y_fb, v_fb, t_fb, t):
        """``Y_d`` (m) at the times ``t`` (s, array) after a switch at ``t_fb`` after release."""
        gap = y_fb + self.y_seat
        t = np.asarray(t, dtype=float)
        if gap <= 0.0 or v_fb >= 0.0:
            return np.full(t.shape, -self.y_seat)
        return -self.y_seat + gap * np.exp(v_fb / gap * t)


class HermitePlanner:
    """Alternative to Eq. (9): a cubic from ``(Y_fb, V_fb)`` to the seat at ``v_land``.

    Eq. (9) tracked exactly cannot land in 4 ms at 0.05 m/s from the seed 000
    switch (it needs ~4.2-4.4 ms, or |V_c| >= ~0.057 m/s for 4 ms).  This planner
    lands at a chosen velocity at a chosen time: cubic Hermite interpolation
    of position and velocity between the switch and the seat, then the seat.

    Parameters
    ----------
    y_seat : float
    v_land : float
        Velocity at the seat (m/s, negative = towards the lower seat).
    travel : float, optional
        Target time of the landing after the *release* (s); the duration after
        the switch is ``travel - t_fb``.
    duration : float, optional
        Fixed duration after the switch (s) instead of ``travel``.

    With neither, and whenever the requested duration is longer, the duration
    is the longest monotone one, ``3 gap_fb / (|V_fb| + |v_land|)`` (Fritsch-
    Carlson: a cubic Hermite with normalised end slopes a + b <= 3 does not
    overshoot, i.e. never dips below the seat).  It is never shorter than
    ``gap_fb / |V_fb|``, the time at the switch velocity.
    """

    name = 'hermite'

    def __init__(self, y_seat, v_land=-0.03, travel=None, duration=None):
        if v_land > 0.0:
            raise ValueError(f'v_land must be <= 0 (towards the seat), got {v_land}')
        self.y_seat = float(y_seat)
        self.v_land = float(v_land)
        self.travel = None if travel is None else float(travel)
        self.duration_request = None if duration is None else float(duration)

    def duration(self, y_fb, v_fb, t_fb):
        """Duration (s) from the switch to the planned landing."""
        gap = y_fb + self.y_seat
        longest = 3.0 * gap / (abs(v_fb) + abs(self.v_land))
        shortest = gap / abs(v_fb)
        want = self.duration_request
        if want is None and self.travel is not None:
            want = self.travel - t_fb
        want = longest if want is None else want
        return min(longest, max(shortest, want))

    def __call__(self, y_fb, v_fb, t_fb, t):
        """``Y_d`` (m) at the times ``t`` (s, array) after a switch at ``t_fb`` after release."""
        gap = y_fb + self.y_seat
        t = np.asarray(t, dtype=float)
        if gap <= 0.0 or v_fb >= 0.0:
            return np.full(t.shape, -self.y_seat)
        big_t = self.duration(y_fb, v_fb, t_fb)
        x = np.clip(t / big_t, 0.0, 1.0)
        h00 = (1.0 + 2.0 * x) * (1.0 - x) ** 2
        h10 = x * (1.0 - x) ** 2
        h11 = x * x * (x - 1.0)
        return -self.y_seat + gap * h00 + big_t * (v_fb * h10 + self.v_land * h11)


def _q_filter(n, cutoff):
    # zero-phase 2nd-order Butterworth as an n x n matrix (filtfilt is linear)
    b, a = butter(2, cutoff)
    return filtfilt(b, a, np.eye(n), axis=0, padlen=min(3 * max(len(a), len(b)), n - 1))


class ILCLearner:
    """SVD ILC of one event direction (seed 000 Sec. VI) around any inner loop.

    Parameters
    ----------
    closed_loop : control.StateSpace
        Discrete linearised closed loop ``y_r -> y`` (deviations from the
        contact point) of the inner-loop controller, e.g. ``core.closed_loop()``.
    sample_time : float
    n_out, n_in : int
        N window samples after the switch, M inputs (M - N preset samples
        before it).  Defaults in :data:`DEFAULT_SIZES`.
    time_constant : float
        ``T_r`` of the flux circuit (s), see :mod:`emv_ilc.lifted`.
    y_seat : float
        Seat of this direction (m); the deviations are from ``-y_seat``.
    u_eq : float
        Catching-coil voltage of the closed loop's equilibrium (V), the origin
        of the preset deviations (``core.u_eq``).
    supply : float
        The issued preset voltage stays within plus/minus this (V).
    decoupling : Decoupling
        The law and its scaling: ``law, gain, transpose_c, rcond, check`` as
        :func:`decoupling_law` takes them, and ``voltage_scale``: volts per
        unit of the scaled preset block (the reference block is in metres).
        ``'balanced'`` (default): chosen so that the scaled preset block
        ``P_phi`` has ``balance`` times the 2-norm of ``P_yr`` (about 4.4e4 V
        per m for the seed 000 LQR loop); then the preset shares the first
        singular direction with the reference (about half its weight), i.e.
        learns at the fastest rate.  ``1.0`` = SI, the paper as printed: the
        preset's direction is ~4e-8 of ``sigma_0`` and never learns.
        ``balance`` defaults to 1 (on the nonlinear seed 000 loop 0.1 and 10
        learned no faster).
    update : Update
        What one cycle may change.  ``forgetting``: Q = ``forgetting`` I on
        the whole update (1 = off; < 1 pulls the input back towards the
        equilibrium each cycle and bounds what noise can accumulate, at the
        price of a steady error).  ``q_cutoff``: zero-phase 2nd-order
        Butterworth Q-filter on the reference block, cut-off as a fraction of
        the Nyquist rate (None = off).  ``max_step_voltage``,
        ``max_step_reference``: largest change per cycle of any preset sample
        (V) / reference sample (m); a larger update is shortened as a whole
        (its direction kept).
    trust : TrustRegion
        ``fallback_ratio, fallback_floor``: a cycle is *bad* when it misses (no
        switch, not landed, or landed only after the window: the armature
        hovered or lifted off first), its data are unusable, or it lands
        harder than ``max(fallback_ratio * best |V_c| so far,
        fallback_floor)``.  Nothing is learned from it: the next input is the
        last good cycle's input plus half the step last taken from it
        (backtracking; the step scale doubles back per good cycle).
        ``max_backtracks``: after this many bad cycles the learner *settles*:
        it issues the softest input so far (lowest |V_c|) unchanged, as long
        as its cycles stay good and their RMS error within ``resume_ratio``
        times the settled one; otherwise it learns again (from half a step).
        None: never settles.  A trust region the paper does not have: near
        soft landing the nonlinear loop can have a land / no-land boundary the
        linear law keeps stepping across.
    planner : callable, optional
        ``planner(y_fb, v_fb, t_fb, t) -> Y_d`` (m) at times ``t`` after the
        switch; default :class:`Eq9Planner` (Eq. (9)).
    u_pre : float, optional
        Preset voltage of the first event (default ``u_eq``).
    lifting : Lifting
        ``flux_gain, initial_state, coil_index`` of
        :func:`emv_ilc.lifted.lifted_model`, and ``p_phi`` (N), optional:
        ``p_phi`` of Eq. (21) given by the caller, e.g. "determined by
        simulation" with :func:`emv_ilc.lifted.simulated_flux_response`;
        default the linear closed loop's flux response.
    y_r_tail : {'seat', 'hold'}
        After the N learned reference samples: the contact point (default, so
        the loop always ends on the seat) or the last learned value held.
    after_contact : {'clamp', 'mask', 'measured'}
        How the window's positions enter the error.  ``'measured'``: as
        measured (the paper).  ``'clamp'`` (default): positions and desired
        positions are compared only down to the 10 um contact gap of Sec. IV,
        and from the first impact on (``CycleData.k_c``, else the first sample
        within 10 um) the armature counts as landed, so that a lift-off after
        the impact, which the linear model cannot explain, is not learned as
        a tracking error.  ``'mask'``: error zero from the impact on.

    Notes
    -----
    The window is aligned to each cycle's own switch ``k_fb``.  The update
    rebuilds the input that was *actually applied* around that switch (the
    issued preset list read at ``k_fb - (M - N) ..  k_fb - 1``, its first value
    before it and its last beyond it), so an early or late switch enters the
    law as what it was.  The next preset list is mapped onto the release-based
    indexing of ``emv_controller.base.Feedforward`` with the last good cycle's
    ``k_fb`` as the predicted switch.
    """

    def __init__(self, closed_loop, sample_time, n_out, n_in, time_constant, *, y_seat, u_eq,
                 supply, decoupling=None, update=None, trust=None, lifting=None, planner=None,
                 u_pre=None, y_r_tail='seat', after_contact='clamp'):
        dec, upd = decoupling or Decoupling(), update or Update()
        self.trust = trust or TrustRegion()
        lift = lifting or Lifting()
        forgetting = upd.forgetting
        if after_contact not in ('clamp', 'mask', 'measured'):
            raise ValueError(f"after_contact must be 'clamp', 'mask' or 'measured', "
                             f"got {after_contact!r}")
        self.after_contact = after_contact
        if y_r_tail not in ('seat', 'hold'):
            raise ValueError(f"y_r_tail must be 'seat' or 'hold', got {y_r_tail!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f'forgetting must be in (0, 1], got {forgetting}')
        self.sample_time = float(sample_time)
        self.n_out, self.n_in = int(n_out), int(n_in)
        self.n_pre = self.n_in - self.n_out
        self.y_seat = float(y_seat)
        self.y_eq = -self.y_seat
        self.u_eq = float(u_eq)
        self.supply = float(supply)
        self.planner = Eq9Planner(y_seat) if planner is None else planner
        self.y_r_tail = y_r_tail
        self.lifted = lifted_model(closed_loop, sample_time, n_out, n_in, time_constant,
                                   lift.flux_gain, lift.initial_state, lift.coil_index, lift.p_phi)
        p = self.lifted.P
        n_pre = self.n_pre
        voltage_scale = dec.voltage_scale
        if voltage_scale == 'balanced':
            voltage_scale = dec.balance * (np.linalg.norm(self.lifted.P_yr, 2)
                                           / np.linalg.norm(p[:, :n_pre], 2))
        self.voltage_scale = float(voltage_scale)
        d = np.concatenate([np.full(n_pre, self.voltage_scale), np.ones(self.n_out)])
        s_t, e_t, self.report = decoupling_law(p * d, dec.law, dec.gain, dec.transpose_c,
                                               dec.rcond, dec.check)
        s_mat = d[:, None] * s_t / d[None, :]
        e_mat = d[:, None] * e_t
        q = np.eye(self.n_in) * forgetting
        if upd.q_cutoff is not None:
            q[n_pre:, n_pre:] = forgetting * _q_filter(self.n_out, upd.q_cutoff)
        # per cycle: delta = (Q S - I) u + Q E e
        self._a_u = q @ s_mat - np.eye(self.n_in)
        self._a_e = q @ e_mat
        self.S, self.E, self.Q = s_mat, e_mat, q
        self.max_step_voltage = upd.max_step_voltage
        self.max_step_reference = upd.max_step_reference
        self._times = np.arange(1, self.n_out + 1) * self.sample_time
        self.u_pre_initial = self.u_eq if u_pre is None else float(u_pre)
        self.reset()

    # -- state --------------------------------------------------------------

    def reset(self):
        """Forget everything learned; the next event gets the initial feedforward."""
        self.cycle = 0
        self.best_v_c = None
        self._beta = 1.0
        self._backtracks = 0
        self._settled = None       # RMS error of the settled input, None while learning
        self._good_rms = math.nan
        # (u applied, step from it, k_fb) of the last good cycle; (that, rms) of the softest
        self._good = self._best = None
        self._set([self._clip_u(self.u_pre_initial)], [])   # y_r empty: the controller's own

    def state(self):
        """What was learned, JSON-ready (for :meth:`restore` after a restart)."""
        def good(g):
            return None if g is None else [g[0].tolist(), g[1].tolist(), int(g[2])]
        return {'cycle': self.cycle, 'best_v_c': self.best_v_c, 'beta': self._beta,
                'backtracks': self._backtracks, 'settled': self._settled,
                'good_rms': self._good_rms, 'good': good(self._good),
                'best': None if self._best is None else [good(self._best[0]), self._best[1]],
                'u_pre': self._u_pre, 'y_r': self._y_r}

    def restore(self, state):
        """Continue from a :meth:`state` of a learner with the same design."""
        def good(g):
            if g is None:
                return None
            u, step = np.asarray(g[0], dtype=float), np.asarray(g[1], dtype=float)
            if u.shape != (self.n_in,) or step.shape != (self.n_in,):
                raise ValueError(f'learner state of {len(u)} inputs, this design has {self.n_in}')
            return u, step, int(g[2])
        u_pre, y_r = list(map(float, state['u_pre'])), list(map(float, state['y_r']))
        if not all(map(math.isfinite, u_pre + y_r)) or any(abs(u) > self.supply for u in u_pre):
            raise ValueError('learner state holds a non-finite or over-supply feedforward')
        best = state['best']
        self._good, self._best = good(state['good']), None if best is None else (
            good(best[0]), float(best[1]))
        self.cycle, self.best_v_c = int(state['cycle']), state['best_v_c']
        self._beta, self._backtracks = float(state['beta']), int(state['backtracks'])
        self._settled, self._good_rms = state['settled'], float(state['good_rms'])
        self._set(u_pre, y_r)

    def feedforward(self):
        """``(u_pre, y_r)`` lists for the next event (as ``emv_controller.base.Feedforward``)."""
        return list(self._u_pre), list(self._y_r)

    def _set(self, u_pre, y_r):
        self._u_pre_arr = np.asarray(u_pre, dtype=float)
        self._y_r_arr = np.asarray(y_r, dtype=float)
        self._u_pre = self._u_pre_arr.tolist()
        self._y_r = self._y_r_arr.tolist()

    def _clip_u(self, u):
        return max(-self.supply, min(self.supply, float(u)))

    # -- per cycle ----------------------------------------------------------

    def desired(self, y_fb, v_fb, k_fb):
        """``Y_d[k_fb + 1 .. k_fb + N]`` (m) of the planner for this switch."""
        return self.planner(y_fb, v_fb, k_fb * self.sample_time, self._times)

    def _applied(self, k_fb, y_d, cycle_y_r):
        # the input vector as it acted around this cycle's switch (deviations)
        u_pre, n_pre = self._u_pre_arr, self.n_pre
        u_l = u_pre[np.clip(np.arange(k_fb - n_pre, k_fb), 0, len(u_pre) - 1)]
        if self._y_r:
            y_r = self._y_r_arr[np.minimum(np.arange(self.n_out), len(self._y_r) - 1)]
        elif cycle_y_r is not None and len(cycle_y_r) >= self.n_out \
                and all(math.isfinite(v) for v in cycle_y_r[:self.n_out]):
            y_r = np.asarray(cycle_y_r[:self.n_out], dtype=float)
        else:
            y_r = y_d
        return np.concatenate([u_l - self.u_eq, y_r - self.y_eq])

    def _validate(self, c):
        if c.k_fb is None or not c.landed:
            return 'miss' if c.k_fb is not None else 'no switch'
        if not (math.isfinite(c.y_fb) and math.isfinite(c.v_fb)) or c.v_fb >= 0.0 \
                or c.y_fb + self.y_seat <= 0.0:
            return 'bad switch estimate'
        y = list(c.y)
        if len(y) < 2 or not all(math.isfinite(v) for v in y):
            return 'bad samples'
        i_c = self._contact_sample(np.asarray(y[1:self.n_out + 1], dtype=float), c)
        if i_c is None or i_c >= self.n_out:
            return 'late landing'
        if c.v_c is not None and self.best_v_c is not None and abs(c.v_c) > max(
                self.trust.fallback_ratio * self.best_v_c, self.trust.fallback_floor):
            return 'hard landing'
        return None

    def update(self, cycle):
        """Learn from one finished event; return ``(feedforward, info)``.

        ``cycle`` is a :class:`CycleData`.  ``info``: ``cycle``, ``rms`` (RMS of
        ``y_d - y`` over the window, m; NaN when not learned), ``step`` (largest
        change of a preset sample, V, and of a reference sample, m),
        ``step_scale`` (backtracking factor used), ``limited`` (factor of the
        per-cycle bound, 1 = not limited), ``fell_back``, ``reason``,
        ``best_v_c``.
        """
        self.cycle += 1
        reason = self._validate(cycle)
        if reason is not None:
            return self._fall_back(reason)
        y_d = self.desired(cycle.y_fb, cycle.v_fb, cycle.k_fb)
        err = self.error(cycle, y_d)
        rms = float(np.sqrt(np.mean(err * err)))
        if cycle.v_c is not None:
            v = abs(cycle.v_c)
            self.best_v_c = v if self.best_v_c is None else min(self.best_v_c, v)
        if self._settled is not None:
            if rms <= self.trust.resume_ratio * self._settled:
                u, _, k_fb = self._good          # hold: re-issue the settled input
                info = self._issue(u, 0.0 * u, 0.0, k_fb)
                info.update(rms=rms, fell_back=False, reason='settled')
                return self.feedforward(), info
            # conditions changed: learn again, from half the step
            self._settled, self._backtracks, self._beta = None, 0, 0.25
        u = self._applied(cycle.k_fb, y_d, cycle.y_r)
        step = self._a_u @ u + self._a_e @ err
        self._good = (u, step, cycle.k_fb)
        self._good_rms = rms
        if cycle.v_c is None or abs(cycle.v_c) <= self.best_v_c:
            self._best = (self._good, rms)
        self._beta = min(1.0, 2.0 * self._beta)
        info = self._issue(u, step, self._beta, cycle.k_fb)
        info.update(rms=rms, fell_back=False, reason='')
        return self.feedforward(), info

    def error(self, cycle, y_d):
        """Learning error ``y_d - y`` over the window (m), as ``after_contact`` says."""
        n = self.n_out
        y = np.array(cycle.y[1:n + 1], dtype=float)
        y = np.concatenate([y, np.full(n - len(y), -self.y_seat)])   # ended: on the seat
        if self.after_contact == 'measured':
            return y_d - y
        i_c = self._contact_sample(y, cycle)
        err = contact_clamp(y_d, None, self.y_seat) - contact_clamp(y, i_c, self.y_seat)
        if i_c is not None and self.after_contact == 'mask':
            err[i_c:] = 0.0
        return err

    def _contact_sample(self, y, cycle):
        # window index (y[k_fb + 1 + i]) of the first sample at or after the impact
        if cycle.k_c is not None:
            return max(int(cycle.k_c) - cycle.k_fb - 1, 0)
        near = np.flatnonzero(y + self.y_seat < CONTACT_GAP)
        return int(near[0]) if len(near) else None

    def _fall_back(self, reason):
        if self._good is None:
            self._set([self._clip_u(self.u_pre_initial)], [])
            info = {'cycle': self.cycle, 'step': (0.0, 0.0), 'step_scale': 0.0,
                    'limited': 1.0, 'best_v_c': self.best_v_c}
        else:
            u, step, k_fb = self._good
            if self._settled is not None:
                # the settled input failed: hold it, learn again from the next good cycle
                self._settled, self._backtracks, self._beta = None, 0, 0.25
                info = self._issue(u, step, 0.0, k_fb)
            else:
                self._backtracks += 1
                self._beta *= 0.5
                limit = self.trust.max_backtracks
                if limit is not None and self._backtracks >= limit:
                    # stop on the softest input so far
                    self._good, self._settled = self._best
                    self._beta = 0.25
                    u, step, k_fb = self._good
                    info = self._issue(u, step, 0.0, k_fb)
                else:
                    info = self._issue(u, step, self._beta, k_fb)
        info.update(rms=math.nan, fell_back=True, reason=reason)
        return self.feedforward(), info

    def _issue(self, u, step, beta, k_fb):
        # next input = u + beta * step, shortened to the per-cycle bounds
        step = beta * step
        n_pre = self.n_pre
        dv = float(np.max(np.abs(step[:n_pre]))) if n_pre else 0.0
        dy = float(np.max(np.abs(step[n_pre:])))
        factor = 1.0
        if self.max_step_voltage is not None and dv > self.max_step_voltage:
            factor = self.max_step_voltage / dv
        if self.max_step_reference is not None and dy > self.max_step_reference:
            factor = min(factor, self.max_step_reference / dy)
        nxt = u + factor * step
        if not np.all(np.isfinite(nxt)):
            nxt, factor = u.copy(), 0.0
        u_l = np.clip(nxt[:n_pre] + self.u_eq, -self.supply, self.supply)
        y_r = nxt[n_pre:] + self.y_eq
        if self.y_r_tail == 'seat':
            y_r = np.append(y_r, self.y_eq)
        # release-based preset list with the switch predicted at k_fb
        start = k_fb - n_pre
        if start >= 0:
            u_pre = np.concatenate([np.full(start, u_l[0]), u_l])
        else:
            u_pre = u_l[-start:] if -start < n_pre else u_l[-1:]
        self._set(u_pre, y_r)
        return {'cycle': self.cycle, 'step': (factor * dv, factor * dy), 'step_scale': beta,
                'limited': factor, 'best_v_c': self.best_v_c}


#: (N, M) used when nothing else is said: N = 20 samples (2 ms) after the switch
#: cover the landing (0.8-1.2 ms after it) and the settling on the seat;
#: M - N = 30 preset samples (3 ms, about two flux time constants) cover the
#: flight from ~0.3 ms after the release to the switch at ~3.3 ms
DEFAULT_SIZES = (20, 50)
