"""The event skeleton of the seed 001 cores (Chung, Koch, Lynch 2007, Sec. III-V):
release, open-loop preset, end-control switch and landing, with the Kalman
position / velocity filter and EWMA acceleration of Sec. V.

:class:`EndControl` is the base of :class:`emv_controller.flatness.FlatnessController`
(the flatness-based end-control) and :class:`emv_controller.pi_current.PICurrentController`
(the paper's PI baseline); each supplies its own :meth:`EndControl.feedback`.
"""

import math
from collections import namedtuple

import control

from emv_controller.base import EventController, float_rows, hold_voltage, landed
from emv_controller.closed_loop import simulate_event
from emv_controller.flat_trajectory import FlatMap, design_trajectory, preset_onset

__all__ = ['EndControl', 'Plan', 'VelocityFilter']

# samples the estimate must stay within 10 um of the seat, at rest, to count as landed
_LANDED_SAMPLES = 3
_SEATED_SPEED = 5.0e-3
# held-seat plan: onsets tried before the paper's, as fractions of the stroke
_HELD_ONSETS = (0.04, 0.08, 0.12, 0.16)
# an event simulated for a plan reaches the end-control start within this (s)
_PLAN_HORIZON = 0.02

#: a preset onset ``x_on`` (catch frame, m) and the trajectory it leads to;
#: ``v_sel``: the speed (m/s) the armature passes ``x_sel`` with on the way
Plan = namedtuple('Plan', 'v_sel x_on trajectory')


class VelocityFilter:
    """Constant-gain Kalman filter of position and velocity (Sec. V), plus EWMA acceleration.

    Model: the armature's mass-spring-damper of Eq. (4) driven by the
    magnetic force of Eq. (3) from the measured currents (extrapolated to
    mid-sample, as it ramps within a sample) plus an unknown force ``d``, a
    random walk that absorbs model errors (eddy currents, gas force), zero-order
    hold (``control.sample_system``).  Noise assumptions: ``d`` steps by
    ``force_noise`` (N, sigma) per sample, the position sensor has white noise
    ``position_noise`` (m, sigma).  ``control.dlqe`` gives the stationary
    prediction covariance; the filtered gain ``P C^T (C P C^T + R)^-1`` is
    used, so the estimate has no sample delay.  A prediction beyond
    ``x_stop`` (the catching seat) is stopped there.  ``acc`` is the EWMA
    (weight ``alpha``) of the velocity differences (Sec. V).
    """

    def __init__(self, model, sample_time, position_noise, force_noise, alpha, x_stop=math.inf):
        m, ks, b = model.mass, model.k_s, model.b
        self.x_stop = float(x_stop)
        a = [[0.0, 1.0, 0.0], [-ks / m, -b / m, 1.0 / m], [0.0, 0.0, 0.0]]
        plant = control.ss(a, [[0.0], [1.0 / m], [0.0]], [[1.0, 0.0, 0.0]], 0)
        d = control.sample_system(plant, sample_time, method='zoh')
        _, p, _ = control.dlqe(d.A, [[0.0], [0.0], [1.0]], d.C, force_noise ** 2,
                               position_noise ** 2)
        gain = p @ d.C.T / (d.C @ p @ d.C.T + position_noise ** 2)
        self.ad = float_rows(d.A)
        self.bd = tuple(float(v) for v in d.B[:, 0])
        self.gain = tuple(float(v) for v in gain[:, 0])
        self.alpha, self.ts = float(alpha), float(sample_time)
        self.reset(0.0)

    def reset(self, x, v=0.0):
        """At ``x`` with velocity ``v`` (default at rest), no force."""
        self.pred = (float(x), float(v), 0.0)
        self.x, self.v, self.d, self.acc, self._f = float(x), float(v), 0.0, 0.0, 0.0

    def update(self, x_meas, force):
        """Filter ``x_meas`` with ``force`` (N) the magnetic force at this sample;
        returns ``(x, v, d)``."""
        g = self.gain
        innov = x_meas - self.pred[0]
        z = [self.pred[i] + g[i] * innov for i in range(3)]
        self.acc += self.alpha * ((z[1] - self.v) / self.ts - self.acc)
        self.x, self.v, self.d = z
        f_mid = 1.5 * force - 0.5 * self._f
        self._f = force
        ad, bd = self.ad, self.bd
        self.pred = tuple(ad[i][0] * z[0] + ad[i][1] * z[1] + ad[i][2] * z[2] + bd[i] * f_mid
                          for i in range(3))
        if self.pred[0] > self.x_stop:           # the seat stops the armature (plastic)
            self.pred = (self.x_stop, 0.0, self.pred[2])
        return z[0], z[1], z[2]


class EndControl(EventController):
    """Event skeleton shared by the seed 001 cores (opening direction, catch frame ``x = -y``).

    Release (``release_voltage``: minus the supply on the upper coil while it
    carries current, then 0; the paper simply switches it off), open-loop
    preset on the catching coil (``Feedforward.u_pre``, else ``u_on`` once the
    position estimate passes the plan's ``x_on``; phase 'release' while it
    is off), switch to :meth:`feedback` when the position estimate reaches
    the planned start ``x0`` (the trajectory clock starts at the
    interpolated crossing) and follow the plan's trajectory, landed
    when the estimate rests within 10 um of the seat for 3 samples; then the
    coil current is steered to that of ``hold_voltage(model)`` (which it then
    applies), so a coil below the holding current does not release the
    seated armature and a 42 V step does not saturate it.

    ``Feedforward.y_r[j]`` (wire frame, from the switch on) replaces the
    reference position: its difference to ``y_d`` offsets the position term
    of the feedback only (the derivatives stay the spline's); that offset is
    the input of ``closed_loop()``.  Subclasses call :meth:`_design` and
    implement :meth:`feedback`.

    Plans (:class:`Plan`, designed at start-up): the paper's, for an armature
    released at zero flux (onset ``t_on`` from :func:`preset_onset`, at the
    position ``x_on`` it finds the armature then, trajectory from ``v0`` and
    Eq. (23)'s ``i0``), and, with ``held_plan``, one for a release from the
    seat held at ``hold_voltage(model)`` (the bench's normal start, which the
    paper does not treat).  Demagnetising the holding coil costs the armature
    energy (about 10 % at mid-stroke on chung2007): with the paper's onset it
    reaches ``x0`` too slow for any trajectory within the supply, and the
    PI stalled short of the seat.  The held plan's onset is the one, of the
    paper's and a few earlier ones, whose trajectory, designed from the
    arrival simulated on the model
    (:func:`emv_controller.closed_loop.simulate_event`), needs the least peak
    voltage (the design's own criterion, Sec. IV).  The plan is
    chosen each event just before the position estimate passes ``x_sel``
    (mid-stroke, or the earliest onset if that is before it): the one whose
    simulated speed there is nearest the estimate.
    """

    #: 'model' (Eq. (4) with the filter's disturbance) or 'ewma' (Sec. V)
    acceleration = 'model'

    def _design(self, start_gap, v0, i0, duration, v_land_max, u_pre, position_noise,
                force_noise, alpha, held_plan):
        self.flat = FlatMap(self.model)
        self.x0 = self.model.y_seat - float(start_gap)
        self.u_on = self.supply if u_pre is None else float(u_pre)
        self.t_on, self.x_on, v_arrive = preset_onset(self.model, self.x0, float(i0), self.u_on,
                                                      None if u_pre is None else 0.0)
        self.v0 = v_arrive if v0 is None else float(v0)
        self.trajectory = design_trajectory(self.flat, self.x0, self.v0, float(i0),
                                            float(duration), float(v_land_max), self.supply)
        self.filter = VelocityFilter(self.model, self.sample_time, position_noise, force_noise,
                                     alpha, x_stop=self.model.y_seat)
        self.u_hold = hold_voltage(self.model)
        self.i_hold = self.u_hold / self.model.coil_resistance()
        self.duration, self.v_land_max = float(duration), float(v_land_max)
        self._held = bool(held_plan) and u_pre is None   # a constant preset has no onset

    def _make_plans(self):
        """The event plans; subclasses call it once their design is complete."""
        onsets = [self.x_on]
        if self._held:
            span = self.x_on + self.model.y_seat
            onsets += [self.x_on - f * span for f in _HELD_ONSETS]
        self.x_sel = min(0.0, min(onsets))
        # v_sel matters only where there is a choice
        v_sel = self._arrival(False, self.x_on)[0] if self._held else math.nan
        self.plans = (Plan(v_sel, self.x_on, self.trajectory),)
        if self._held:
            held = self._held_plan(onsets)
            if held is None:
                raise ValueError(f'{self.model.name}: no preset onset from a held seat gives a '
                                 f'trajectory within {self.supply} V (held_plan=False to go '
                                 f'without)')
            self.plans += (held,)

    def _arrival(self, held, x_on):
        """``(v_sel, v, i_c)``: speed at ``x_sel`` and the state at ``x0`` (catch
        frame) of an event from zero flux or a held seat with the onset at
        ``x_on``, sampled as the node runs it, on the design model."""
        plans = getattr(self, 'plans', ())
        self.plans = (Plan(math.nan, x_on, self.trajectory),)
        try:
            run = simulate_event(self, self.model, sample_time=self.sample_time,
                                 supply_voltage=self.supply, held=held,
                                 samples=math.ceil(_PLAN_HORIZON / self.sample_time),
                                 stop=lambda core: core.phase not in ('release', 'preset'))
        finally:
            self.plans = plans
        rows = run.trace

        def crossing(x, key):
            for a, b in zip(rows, rows[1:]):
                if -b['y'] >= x > -a['y']:
                    f = (x + a['y']) / (a['y'] - b['y'])
                    return (1.0 - f) * a[key] + f * b[key]
            raise ValueError(f'{self.model.name}: an event from '
                             f'{"a held seat" if held else "zero flux"} with the preset at '
                             f'{x_on * 1e3:.2f} mm never reaches the end-control start')
        return -crossing(self.x_sel, 'v'), -crossing(self.x0, 'v'), crossing(self.x0, 'i_l')

    def _held_plan(self, onsets):
        """The :class:`Plan` for a held seat: least peak voltage over ``onsets``."""
        best = None
        for x_on in onsets:
            v_sel, v0, i0 = self._arrival(True, x_on)
            try:
                trajectory = design_trajectory(self.flat, self.x0, v0, i0, self.duration,
                                               self.v_land_max, self.supply)
            except ValueError:
                continue
            peak = trajectory.result.x[-1]      # the SLSQP's last variable: the peak |v|
            if best is None or peak < best[0]:
                best = (peak, Plan(v_sel, x_on, trajectory))
        return best and best[1]

    def start(self, feedforward=None):
        """Reset for an event released at k = 0."""
        super().start(feedforward)
        self.filter.reset(-self.model.y_seat)
        self._tau0 = 0.0
        self._near = 0
        self.plan, self._chosen = self.plans[0], False

    def _preset(self, k, x, v):
        ff = self.feedforward
        if ff is not None and len(ff.u_pre):
            return float(ff.u_pre[min(k, len(ff.u_pre) - 1)])
        x_on = self.plan.x_on
        # the planned onset as a position, not a time: from a held seat the
        # armature leaves later and slower than from zero flux (a time onset
        # then pulls in early: the PI hit at 1.2 m/s); the crossing falls
        # inside a sample, which gets the duty cycle
        if x >= x_on:
            return self.u_on
        if v <= 0.0:
            return 0.0
        return self.u_on * min(max(1.0 - (x_on - x) / (v * self.sample_time), 0.0), 1.0)

    def _offset(self, j, y_d):
        """Catch-frame offset ``x_r - x_d`` of ``Feedforward.y_r[j]`` (wire frame)."""
        ff = self.feedforward
        if ff is not None and len(ff.y_r):
            return y_d - float(ff.y_r[min(j, len(ff.y_r) - 1)])
        return 0.0

    def _estimate(self, s):
        """Catch-frame estimates ``(x, v, a, i_c)``: Kalman position/velocity,
        acceleration from Eq. (4) with the estimated disturbance (or the EWMA)."""
        model = self.model
        x_meas, i_c, i_r = -s.y, s.i_l, s.i_u
        x_clip = min(max(x_meas, -model.y_seat), model.y_seat)
        force = self.flat.force_float(x_clip, i_c) - model.force(i_r, model.y_seat + x_clip)
        x, v, dist = self.filter.update(x_meas, force)
        if self.acceleration == 'model':
            acc = (force + dist - self.flat.k_s * x - self.flat.b * v) / self.flat.m
        else:
            acc = self.filter.acc
        return x, v, acc, i_c

    def feedback(self, tau, x, v, acc, i_c, xd, off):
        """Catching-coil voltage in the end-control phase (``xd`` = (x_d, v_d, a_d, j_d))."""
        raise NotImplementedError

    def update(self, s):
        """One sample: estimate, switch logic, voltages ``(u_l, u_u)``."""
        x, v, acc, i_c = self._estimate(s)
        # chosen at the sample before the armature passes x_sel, as an onset
        # there starts inside the sample (the duty of _preset)
        if not self._chosen and x + v * self.sample_time >= self.x_sel:
            self.plan, self._chosen = min(self.plans, key=lambda p: abs(p.v_sel - v)), True
        if self.phase in ('release', 'preset'):
            u_pre = self._preset(s.k, x, v)
            self.phase = 'preset' if u_pre else 'release'
            if x >= self.x0:
                self.phase = 'feedback'
                self.switch_index = s.k
                self.y_fb, self.v_fb = -x, -v
                # the trajectory clock starts where the armature crossed x0
                self._tau0 = min(max((x - self.x0) / v, 0.0), self.sample_time) if v > 0 else 0.0
        tau = y_d = y_r = i_d = math.nan
        if self.phase == 'feedback':
            j = s.k - self.switch_index
            tau = self._tau0 + j * self.sample_time
            ref = self.plan.trajectory.at(tau)
            y_d = -ref[0]
            off = self._offset(j, y_d)
            y_r = -(ref[0] + off)
            i_d = self.plan.trajectory.current(tau)
            u_l = self.clip(self.feedback(tau, x, v, acc, i_c, ref, off))
            seated = landed(-x, self.model.y_seat) and abs(v) < _SEATED_SPEED
            self._near = self._near + 1 if seated else 0
            if self._near >= _LANDED_SAMPLES:
                self.phase = 'landed'
        elif self.phase == 'landed':
            u_l = self.clip(self._hold(x, i_c))
        else:
            u_l = self.clip(u_pre)
        self.signals = {'y_hat': -x, 'v_hat': -v, 'a_hat': -acc, 'y_d': y_d, 'y_r': y_r,
                        'i_d': i_d, 'i_c': i_c, 'tau': tau, **self.extra_signals()}
        return u_l, self.release_voltage(s)

    def extra_signals(self):
        """Core-specific per-sample signals (name -> float)."""
        return {}

    def _hold(self, x, i_c):
        """Landed: halve the current's distance to the holding current each sample
        (a flux step of Eq. (5)); at the holding current this is ``hold_voltage``."""
        model, gap = self.model, max(self.model.y_seat - x, 0.0)
        target = i_c + 0.5 * (self.i_hold - i_c)
        return ((model.flux_from_current(target, gap) - model.flux_from_current(i_c, gap))
                / self.sample_time + model.coil_resistance() * 0.5 * (i_c + target))
