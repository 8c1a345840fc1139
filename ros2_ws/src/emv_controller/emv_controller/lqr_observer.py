"""Seed 000: LQR state feedback with a full-order observer (Sec. IV-V).

Design (at start-up, from the model): linearisation at the contact point
``Y0 = Y_l + h`` (Sec. III), LQR with ``Q = I``, ``r = 1`` (python-control
``lqr``), observer poles four times the closed-loop poles (``place``), the
observer discretised by Tustin's method (``sample_system``).  Only the
position is measured (c0 = [1 0 0]).

Event (Sec. IV, Fig. 6): the upper coil is disconnected at release (here:
driven at minus the supply until its current is gone, then 0, so a held
armature is released as fast as the paper's idealised release); the lower coil gets the preset voltage ``U_pre[k]`` until the
filtered position reaches ``Y_fb = -3.70 mm``; then the observer-based
feedback tracks the reference ``y_r`` (the ILC's, else the desired
trajectory of Eq. (9) from the estimated ``Y_fb``, ``V_fb``).  The observer is
connected at all times, driven by the voltage actually applied.

``estimator``: the paper's position-only observer (``luenberger``), or one
of :mod:`emv_controller.estimators` (``ekf``, ``kalman``), which fuse
position, currents, voltages and flux; the LQR gain then acts on its
estimate (certainty equivalence) and the closed loop is the ZOH plant under
state feedback.
"""

import math
from collections import deque
from operator import mul

import control
import numpy as np

from emv_controller.base import EventController, float_rows, hold_voltage
from emv_controller.estimators import DEFAULT_PROCESS, ESTIMATORS, make_estimator
from emv_controller.force_steps import Y_CHECK
from emv_controller.linearise import linearise_at_contact

__all__ = ['LQRObserverController', 'desired_trajectory']

#: options of an ``ekf`` / ``kalman`` estimate for landing: the augmented force
#: state (an unknown gas force) with a random walk of 0.3 of the estimator's
#: default.  Measured on hoffmann2003 near the boundary of the preset (30 seeds
#: of seed 000's noise; a boundary search with a gas force): without the state
#: the impact scatters by 0.001 m/s under noise but lands no softer than 0.11
#: (+10 N) and 0.25 m/s (+20 N); with the default walk it lands at 0.03 m/s
#: under both forces but scatters by 0.022 m/s (13-30 % of the events late);
#: at 0.3 of it 0.028 and 0.024 m/s and a scatter of 0.009 m/s, none late.
LANDING_ESTIMATOR = {'augment': ('force',), 'process': DEFAULT_PROCESS._replace(
    force_rate=0.3 * DEFAULT_PROCESS.force_rate, force_slope=0.3 * DEFAULT_PROCESS.force_slope)}
# samples the estimate must stay within 10 um of the seat to count as landed
_LANDED_SAMPLES = 3
_LANDED_GAP = 1.0e-5
# an estimate this close to the seat (m) and this slow (m/s) for this many
# samples hovers: the linear loop holds it off the seat against a force it does
# not model (seen: -4 N of gas force on a valve that touched its seat and left)
_HOVER_GAP, _HOVER_SPEED, _HOVER_SAMPLES = 0.3e-3, 0.05, 10
# ... and is pulled in by a voltage rising from the last one by
# U0 (exp(t / tau) - 1): slowly first, the full supply after about 2 ms.  Hovering
# microns short, the flux is a little too low: the full supply at once (as
# before) landed such a creep at 0.2-0.3 m/s (gas force of 18 N, 21 um off the
# seat), this ramp at 0.07 m/s; it lifted the opening events below 0.1 m/s of
# the gas-force ramp cases from 68 to 76 of 80 (no noise) and from 52 to 63 (noise)
_HOVER_U0, _HOVER_TAU = 1.9, 0.38e-3
# an estimate that touched the seat and moves away within this gap (m) is
# pulled back (seen: a closing valve pulled off its seat with too little flux,
# the opening gas force then pulling it further)
_RECAPTURE_GAP = 0.5e-3
# coil current, in seat-equilibrium currents, from which a landed armature is held
# open loop (the hold voltage's steady state is 1.22 of it on hoffmann2003)
_HOLD_MARGIN = 1.1
# samples after the planned landing at which the event counts as landed anyway
_LANDED_MARGIN = 10


def desired_trajectory(y_fb, v_fb, y_seat, t, beyond=0.0):
    """Eq. (9): ``Y_d(t)`` at ``t`` seconds after the switch (lower seat at ``-y_seat``).

    With ``beyond`` > 0 the exponential aims that far past the seat, so a loop
    that tracks it makes contact (with about ``|V_fb| beyond / gap``) instead of
    creeping towards the seat for ever; ``beyond = 0`` is Eq. (9) as printed.
    """
    end = -y_seat - beyond
    gap = y_fb - end
    if gap <= 0.0 or v_fb >= 0.0:
        return end
    return max(end + gap * math.exp(v_fb / gap * t), end)


class LQRObserverController(EventController):
    """Seed 000 inner loop: preset voltage, then LQR + Tustin observer.

    Parameters
    ----------
    model, sample_time, supply_voltage
        See :class:`emv_controller.base.EventController`.
    y_fb : float
        Switch position (m, wire coordinate of the opening event), seed 000:
        -3.70 mm for its 4.0 mm seat; for other seats the same 0.3 mm gap.
    q, r : float
        LQR weights ``Q = q I``, ``r`` (seed 000: 1, 1).
    observer_factor : float
        Observer poles = this times the closed-loop poles (seed 000: 4).
    u_pre : float, optional
        Preset voltage when no feedforward is given; default the equilibrium
        voltage at the contact point, which presets the flux towards Phi^0.
    beyond : float
        The default desired trajectory (Eq. (9)) aims this far past the seat
        (m), so that tracking it lands; the paper counts contact at a 10 um gap.
    recatch_gap : float
        A landed armature whose estimate moves this far off the seat (m) is
        caught again by the feedback; raise it above the position noise.
    turn_switch : bool
        Also switch to the feedback when the estimate turns back past
        mid-stroke before reaching ``y_fb`` (not in the paper: there such an
        event is lost; from a held seat on peterson2006 the armature turned
        2 um short of -3.70 mm and swung on for ever).  Eq. (9) then steps
        the reference to the seat (``V_fb >= 0``).
    estimator : str
        ``'luenberger'`` (seed 000's position-only observer) or a name of
        :data:`emv_controller.estimators.ESTIMATORS`.
    compiled : bool
        Run the ``ekf`` estimator as numba kernels (ExtendedKalman's
        ``compiled``); the control logic stays Python.  Only with ``ekf``.
    command_delay : int
        Samples (0 or 1) after which the hardware applies a command: 1 where a
        PWM takes a new duty only at its next period, so the command chosen
        from sample k acts over [k+1, k+2].  The estimator is then driven by
        the voltage actually applied and the feedback acts on its prediction
        for the sample the command starts in (a one-sample predictor, as
        for computation delay in digital control; the designs lose their
        soft landing at one sample of each delay, docs/realtime.md).  Only
        with an estimator.
    measurement_delay : int
        Samples (0 or 1) by which a reading is older than its sample: 1 where
        the ADC shows the state of the sample before (the fake device's age is
        1.1 samples).  The estimator then corrects the state of that sample
        with it and propagates under the voltages applied since, to this
        sample (committed) and on over the command delay (a look-ahead that
        leaves the filter where it is).  Only with an estimator.
    """

    name = 'lqr'
    takes_estimator = has_kernels = takes_command_delay = True
    reference = 'Hoffmann, Peterson, Stefanopoulou, IEEE TCST 11(2), 2003, Sec. IV-V'

    def __init__(self, model, sample_time, supply_voltage, y_fb=None, q=1.0, r=1.0,
                 observer_factor=4.0, u_pre=None, beyond=10.0e-6, recatch_gap=5.0e-5,
                 turn_switch=True, estimator='luenberger', estimator_options=None,
                 compiled=False, command_delay=0, measurement_delay=0):
        super().__init__(model, sample_time, supply_voltage)
        estimator_options = dict(LANDING_ESTIMATOR if estimator_options is None
                                 else estimator_options)
        if estimator != 'luenberger' and estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator '{estimator}'; allowed: luenberger, "
                             f"{', '.join(sorted(ESTIMATORS))}")
        if compiled:
            if estimator != 'ekf':
                raise ValueError(f"compiled=True: lqr has compiled kernels with the ekf "
                                 f"estimator only, not '{estimator}'")
            estimator_options['compiled'] = True
        self.estimator = None if estimator == 'luenberger' else make_estimator(
            estimator, model, sample_time, **estimator_options)
        for name, delay in (('command_delay', command_delay),
                            ('measurement_delay', measurement_delay)):
            if delay not in (0, 1):
                raise ValueError(f'{name} must be 0 or 1 samples, got {delay!r}')
            if delay and self.estimator is None:
                raise ValueError(f"{name}=1 needs an estimator (ekf, kalman): the paper's "
                                 "observer takes the measured position as an input every "
                                 "sample")
        self.command_delay = int(command_delay)
        self.measurement_delay = int(measurement_delay)
        lin = linearise_at_contact(model)
        self.lin = lin
        # hot-path floats: each attribute chain costs ~0.1 us of the 10 us budget
        self._y0, self._c0, self._y_seat = lin.y0, lin.c0, model.y_seat
        self.y_switch = -model.y_seat + 0.3e-3 if y_fb is None else float(y_fb)
        k, _, cl_poles = control.lqr(lin.A, lin.B, q * np.eye(3), r)
        self.K = np.asarray(k)
        self.closed_loop_poles = np.asarray(cl_poles)
        self.observer_poles = observer_factor * self.closed_loop_poles
        self.L = control.place(lin.A.T, lin.C.T, self.observer_poles).T
        # unity DC gain from the reference position to y (reference input scaling)
        acl = lin.A - lin.B @ self.K
        self.N = float(-1.0 / (lin.C @ np.linalg.solve(acl, lin.B))[0, 0])
        observer = control.ss(lin.A - self.L @ lin.C, np.hstack([lin.B, self.L]),
                              np.eye(3), np.zeros((3, 2)))
        self.observer = control.sample_system(observer, sample_time, method='tustin')
        self._ad = float_rows(self.observer.A)
        self._bd = float_rows(self.observer.B)
        self._cd = float_rows(self.observer.C)
        self._dd = float_rows(self.observer.D)
        kvec = tuple(float(x) for x in self.K.ravel())
        self._k = kvec
        # algebraic loop of the Tustin feedthrough: u = c - K (Cd z + Dd_u u + Dd_y y)
        self._kdu = sum(kvec[i] * self._dd[i][0] for i in range(3))
        self._kdy = sum(kvec[i] * self._dd[i][1] for i in range(3))
        self._kc = tuple(sum(kvec[i] * self._cd[i][j] for i in range(3)) for j in range(3))
        self.beyond = float(beyond)
        self.recatch_gap = float(recatch_gap)
        self.turn_switch = bool(turn_switch)
        self.u_eq = lin.u0
        self.preset_voltage = lin.u0 if u_pre is None else float(u_pre)
        self.u_hold = hold_voltage(model)
        self.i_eq = lin.u0 / model.coil_resistance()
        #: a :class:`~emv_controller.force_steps.ForceSteps` of the event's direction
        #: (set by the event runner), or None
        self.force_steps = None
        #: the estimator tracks a force: the runner may feed its steps forward
        self.force_feedforward = 'force' in getattr(self.estimator, 'augment', ())
        # the observer's state at each release: the armature rests on the upper
        # seat, the lower coil is unenergised (with zero inputs x_hat = Cd z)
        x0 = (model.y_seat - lin.y0, 0.0, -lin.c0)
        self._z_seated = tuple(float(v) for v in np.linalg.solve(np.array(self._cd),
                                                                 np.array(x0)))
        self.start()

    def start(self, feedforward=None):
        """Reset observer and phase for an event released at k = 0."""
        super().start(feedforward)
        self._z = self._z_seated
        if self.estimator is not None:    # held by the upper coil, as between events
            self.estimator.reset(self.model.seated_state(1, self.u_hold))
        self._near = 0
        self._hover = 0
        self._touched = False
        self._holding = False
        self._planned_landing = 0
        # (held as between events: the upper coil at its hold voltage)
        delays = self.command_delay + self.measurement_delay
        self._last_u = (0.0, self.u_hold) if delays else (0.0, 0.0)
        #: the voltages applied from the sample the last reading shows up to the
        #: one the next command starts in (the last ``delays`` commands)
        self._applied = deque([self._last_u] * delays, maxlen=delays)
        self._ramp_from = None      # the hover pull-in's first voltage
        if self.force_steps is not None:
            self.force_steps.begin()

    def _preset(self, k):
        ff = self.feedforward
        if ff is not None and len(ff.u_pre):
            u = float(ff.u_pre[min(k, len(ff.u_pre) - 1)])
        else:
            u = self.preset_voltage
        return u if self.force_steps is None else u + self.force_steps.offset

    def _reference(self, j, y_d):
        """The feedforward's reference ``j`` samples after the switch, else ``y_d``."""
        ff = self.feedforward
        if ff is not None and len(ff.y_r):
            return float(ff.y_r[min(j, len(ff.y_r) - 1)])
        return y_d

    def y_desired(self, j):
        """Eq. (9) ``j`` samples after the switch (the lower seat before it)."""
        return desired_trajectory(self.y_fb, self.v_fb, self._y_seat,
                                  j * self.sample_time, self.beyond)

    def _pull_in(self, x_hat):
        """True when the estimate says the linear loop lets the armature get away
        near the seat: it hovers short of it (a force the loop does not know), or
        it touched and is being pulled off (the flux came up short); the full
        supply then pulls it in.  Never for the paper's observer."""
        if self.estimator is None:
            return False
        gap = x_hat[0] + self._y0 + self._y_seat
        return self._hover >= _HOVER_SAMPLES or (self._touched and x_hat[1] > 0.0
                                                 and gap < _RECAPTURE_GAP)

    def _pull_in_voltage(self, x_hat):
        """Full supply for an armature being pulled off; from a hover the ramp
        of ``_HOVER_U0``, ``_HOVER_TAU`` on the voltage it hovered at."""
        if self._touched and x_hat[1] > 0.0:
            return self.supply
        if self._ramp_from is None:
            self._ramp_from, self._ramp_n = self._last_u[0], 0
        self._ramp_n += 1
        t = self._ramp_n * self.sample_time
        return min(self.supply, self._ramp_from + _HOVER_U0 * math.expm1(t / _HOVER_TAU))

    def _observe(self, s):
        """State estimate (deviations from the contact point) before this
        sample's voltage is chosen."""
        if self.estimator is not None:
            e = self.estimator.correct_state(s)
            if self.measurement_delay:   # the reading shows the sample before: on to this one
                self.estimator.predict(*self._applied[0])
                e = self.estimator.predicted_state()
            return [e[0] - self._y0, e[1], e[2] - self._c0]
        z, dd, y_dev = self._z, self._dd, s.y - self._y0
        self._cz = [sum(self._cd[i][j] * z[j] for j in range(3)) for i in range(3)]
        return [self._cz[i] + dd[i][1] * y_dev for i in range(3)]

    def _ahead(self, x_hat):
        """The state the next command starts from: with a command delay the
        estimator is propagated here, under the voltage the hardware applies
        until then (the last command), and its prediction returned."""
        if not self.command_delay:
            return x_hat
        if self.measurement_delay:
            e = self.estimator.ahead((self._applied[-1],))
        else:
            self.estimator.predict(*self._last_u)
            e = self.estimator.predicted_state()
        return [e[0] - self._y0, e[1], e[2] - self._c0]

    def _feedback(self, y_r, x_hat, s):
        """LQR voltage deviation for the reference ``y_r`` (m)."""
        r = self.N * (y_r - self._y0)
        if self.estimator is not None:
            return r - sum(map(mul, self._k, x_hat))
        # Tustin feedthrough: u = c - K (Cd z + Dd_u u + Dd_y y), solved for u
        c = r - sum(self._kc[j] * self._z[j] for j in range(3)) \
            - self._kdy * (s.y - self._y0)
        return c / (1.0 + self._kdu)

    def _advance(self, x_hat, u_l, u_u, s):
        """Feed the applied voltages to the observer; the estimate after them."""
        u_dev = u_l - self.u_eq
        if self.estimator is not None:
            if not (self.command_delay or self.measurement_delay):   # (else done above)
                self.estimator.predict(u_l, u_u)
            return x_hat
        z, dd, y_dev = self._z, self._dd, s.y - self._y0
        x_hat = [self._cz[i] + dd[i][0] * u_dev + dd[i][1] * y_dev for i in range(3)]
        self._z = tuple(sum(self._ad[i][j] * z[j] for j in range(3))
                        + self._bd[i][0] * u_dev + self._bd[i][1] * y_dev for i in range(3))
        return x_hat

    def update(self, s):
        """One sample: estimate, switch logic, voltages ``(u_l, u_u)``."""
        x_hat = self._observe(s)
        x_next = self._ahead(x_hat)
        delay = self.command_delay
        if self.phase in ('release', 'preset'):
            self.phase = 'preset'
            y_hat = x_hat[0] + self._y0
            if y_hat <= self.y_switch or (self.turn_switch and y_hat < 0.0 and x_hat[1] >= 0.0):
                self.phase = 'feedback'
                self.switch_index = s.k
                self.y_fb = y_hat
                self.v_fb = x_hat[1]
            elif self.force_steps is not None and not self.force_steps.checked and \
                    y_hat <= Y_CHECK:
                # the force estimate only here: with compiled kernels reading the
                # Estimate builds it, a few microseconds a sample
                self.force_steps.check(self.estimator.estimate.force)
        y_r = y_d = math.nan
        if self.phase == 'landed' and not self._holding:
            # keep the feedback on until the coil carries the seat-equilibrium
            # current: an open-loop hold voltage with the flux still short lets
            # the spring pull the armature off again; with a margin, as the
            # seat-equilibrium current itself leaves a touch at the noise's mercy
            self._holding = s.i_l >= _HOLD_MARGIN * self.i_eq
        if self.phase == 'feedback' and self._pull_in(x_hat):
            u_l = self._pull_in_voltage(x_hat)
        elif self.phase == 'feedback':
            j = s.k - self.switch_index
            y_d = self.y_desired(j)
            y_r = self._reference(j + delay, self.y_desired(j + delay) if delay else y_d)
            u_l = self.clip(self.u_eq + self._feedback(y_r, x_next, s))
        elif self.phase == 'landed' and not self._holding and self.estimator is not None:
            # on the seat by the estimator (or microns short of it), the flux still
            # short of holding it: the full supply raises it fastest (a touch at the
            # seat-equilibrium flux is pulled off by the spring within a sample or two)
            u_l = self.supply
        elif self.phase == 'landed' and not self._holding:
            # landed by the plan only (a noisy estimate): press on past the seat
            j = s.k - self.switch_index
            y_d = self.y_desired(j)
            u_l = self.clip(self.u_eq + self._feedback(-self._y_seat - self.beyond, x_next, s))
        elif self.phase == 'landed':
            u_l = self.u_hold
        else:
            u_l = self.clip(self._preset(s.k + delay))
        u_u = self.release_voltage(s)
        x_hat = self._advance(x_hat, u_l, u_u, s)
        y_hat = x_hat[0] + self._y0
        gap = y_hat + self._y_seat
        if self.phase == 'feedback':
            self._near = self._near + 1 if gap < _LANDED_GAP else 0
            hovering = self.estimator is not None and gap < _HOVER_GAP and \
                abs(x_hat[1]) < _HOVER_SPEED
            self._hover = self._hover + 1 if hovering else 0
            if not hovering:
                self._ramp_from = None
            self._touched = self._touched or gap < _LANDED_GAP
            # with a noisy sensor the observer's estimate never rests within 10 um:
            # then the plan's own landing time (plus a margin) says landed (an
            # estimator's estimate rests on the seat)
            planned = self.estimator is None and y_d <= -self._y_seat and \
                s.k - self.switch_index >= self._planned_landing + _LANDED_MARGIN
            if self._near >= _LANDED_SAMPLES or planned:
                self.phase = 'landed'
        if self.phase == 'feedback' and y_d > -self._y_seat:
            self._planned_landing = s.k - self.switch_index + 1
        elif self.phase == 'landed' and gap > self.recatch_gap:
            # it turned back before the seat held it: catch it again
            self.phase, self._holding, self._near = 'feedback', False, 0
        self.signals = {'y_hat': y_hat, 'v_hat': x_hat[1], 'c_hat': x_hat[2] + self._c0,
                        'y_d': y_d, 'y_r': y_r}
        self._last_u = (u_l, u_u)
        self._applied.append(self._last_u)
        return u_l, u_u

    def skip(self, samples):
        """Propagate the estimator over ``samples`` skipped slots with the last
        voltages held.  The paper's observer takes the measured position as an
        input every sample and is not propagated."""
        if self.estimator is not None:
            for _ in range(samples):
                self.estimator.predict(*(self._applied[0] if self._applied else self._last_u))
                self._applied.append(self._last_u)

    def closed_loop(self):
        """Discrete linearised feedback loop from ``y_r`` to ``y`` (deviations).

        The plant is the contact-point linearisation under a zero-order hold,
        the controller the Tustin observer with the LQR gain; assembled by hand
        because the Tustin feedthrough closes an algebraic loop through ``u``
        that python-control's ``feedback`` would need as a separate system.
        With an ``estimator`` the loop is the ZOH plant under the LQR state
        feedback (the estimate taken as exact: certainty equivalence).
        """
        lin, ts = self.lin, self.sample_time
        plant = control.sample_system(control.ss(lin.A, lin.B, lin.C, 0), ts, method='zoh')
        ap, bp, cp = plant.A, plant.B, plant.C
        if self.estimator is not None:
            return control.ss(ap - bp @ self.K, bp * self.N, cp, 0, ts)
        ad, bd, cd, dd = (np.asarray(m) for m in (self.observer.A, self.observer.B,
                                                  self.observer.C, self.observer.D))
        k = self.K
        g = 1.0 / (1.0 + (k @ dd[:, :1]).item())
        kdy = (k @ dd[:, 1:]).item()
        # u = g (N r - K Cd z - kdy y)
        u_x = -g * kdy * cp
        u_z = -g * (k @ cd)
        u_r = g * self.N
        a = np.block([[ap + bp @ u_x, bp @ u_z],
                      [bd[:, 1:] @ cp + bd[:, :1] @ u_x, ad + bd[:, :1] @ u_z]])
        b = np.vstack([bp * u_r, bd[:, :1] * u_r])
        c = np.hstack([cp, np.zeros((1, 3))])
        return control.ss(a, b, c, 0, ts)
