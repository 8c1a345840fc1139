"""Seed 002: position + flux state feedback with a reduced-order velocity observer.

Peterson, Stefanopoulou, Freudenberg, "Current versus flux in the control of
electromechanical valve actuators" (seed 002), Sec. II and V, run inside the
valve event of Hoffmann et al. (seed 000) Sec. IV-V: preset voltage on the
catching coil, feedback from the switch gap on, hold on the seat.

Design, at start-up, from the model:

* Linearisation at the contact point (seed 002's z_eq = 0, wire y = -y_seat)
  in x = (z - z_eq, lambda_l - lambda_eq, v), u = V_l - V_eq (A_lambda,
  B_lambda of Sec. II): :func:`emv_controller.linearise.linearise_at_contact`
  with the coil state mapped to the flux linkage.
* Zero-order-hold discretisation.  The power stage holds each command for
  one sample (CONTRACT.md), so the ZOH model is the exact sampled plant; the
  state feedback is placed on it (control.place) at z = exp(p T) for the
  paper's p = -784, -786, -4000 rad/s, so the sampled loop has exactly those
  poles.  Tustin emulation (seed 000 Sec. V) of a -4000 rad/s pole at
  T = 0.1 ms (p T = -0.4) would misplace it and ignore the hold's delay.
* Reduced-order observer of v from (z, lambda) (Sec. V, Bay's method), output
  injection from a Kalman design with identity covariances (control.lqe).
  Its pole is the paper's -1000 rad/s only in the units of Sec. IV-C
  (mm, mVs): -sqrt((b/m)^2 + 1e6) = -1000.4 rad/s; in SI units it would be
  about -b/m.  The sampled observer keeps the Kalman injection direction with
  its error pole at exp(p_obs T), and predicts with the model's nonlinear
  acceleration (like seed 003 Sec. VII's observer), so the estimate stays
  right in the preset flight, far from the linearisation point.
* Default preset: a constant voltage from release, calibrated on the nominal
  event (this controller on its own model, no noise, no gas force) for the
  softest landing that holds.  A fixed rule such as a fraction of the supply
  does not land: with the dominant poles at the mechanical natural frequency
  the loop barely changes the armature's energy within an event (after the
  switch it mostly saturates while the flux rises to lambda_eq), so the
  preset sets the landing to within a volt (seed 000 learns it by ILC).

Models: peterson2006 (the paper's actuator) and hoffmann2003 (seed 000's:
its force also depends on the gap, which the numerical linearisation covers)
with the default 0.3 mm switch gap; chung2007 with a switch gap of about
2 mm (its 42 V cannot raise the contact flux from a 0.3 mm switch before the
armature arrives, so it touches and is pushed off again).
hoffmann2003_printed: not applicable, V_eq = 235.7 V exceeds its 200 V
supply (the controller refuses it).
"""

import math
from collections import namedtuple
from functools import partial

import control
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

from emv_controller.base import (LANDED_GAP, EventController, Sample, hold_flux, hold_voltage,
                                 landed)
from emv_controller.linearise import linearise_at_contact
from emv_plant.simulator import rk4_step

__all__ = ['FluxLinearisation', 'OBSERVER_SCALE', 'PAPER_POLES', 'PositionFluxController',
           'contact_linearisation']

#: seed 002 Sec. V closed-loop poles (rad/s)
PAPER_POLES = (-784.0, -786.0, -4000.0)
#: seed 002 Sec. IV-C units, position in mm and flux in mVs (velocity stays m/s):
#: the identity covariances of the Sec. V Kalman design are meant in these
OBSERVER_SCALE = 1.0e3
# substep rule of emv_plant's Simulator (h times the model's rate <= 0.1)
_RATE_STEP = 0.1
_MAX_SUBSTEPS = 32
#: time (s) from landing over which the seat's flux is ramped to the hold flux
#: of hold_voltage; the hold voltage alone gets there only with the seated
#: coil's own time constant (k_a / (r k_b) = 0.12 s on peterson2006), so the
#: flux at the next release, and the energy the release costs, would depend
#: on the dwell
HOLD_RAMP = 1.0e-3

#: A (3x3), B (3x1) of seed 002's x_lambda; equilibrium flux (Vs) and voltage
#: (V) at the contact point; the model-state linearisation they come from
FluxLinearisation = namedtuple('FluxLinearisation', 'A B lam_eq u_eq lin')


def contact_linearisation(model):
    """Seed 002 Sec. II linearisation at the contact point (z_eq = 0) in flux
    coordinates x = (z - z_eq, lambda_l - lambda_eq, v), u = V_l - V_eq.

    :func:`~emv_controller.linearise.linearise_at_contact` works in the
    model's state (y, v, coil); the coil state is mapped to ``model.fluxes``
    by the Jacobian of that change of coordinates, so models with a current
    state (chung2007) come out in flux coordinates too.
    """
    lin = linearise_at_contact(model)

    def lam(j, h):
        s = list(lin.state)
        s[j] += h
        return model.fluxes(s)[0]
    steps = (1e-9, 1e-5, 1e-6 * max(abs(lin.c0), 1e-3))
    dlam = [(lam(j, h) - lam(j, -h)) / (2.0 * h) for j, h in enumerate(steps)]
    t = np.array([[1.0, 0.0, 0.0], dlam, [0.0, 1.0, 0.0]])   # x = t (y, v, coil)
    return FluxLinearisation(t @ lin.A @ np.linalg.inv(t), t @ lin.B,
                             model.fluxes(lin.state)[0], lin.u0, lin)


class PositionFluxController(EventController):
    """Seed 002 Sec. V compensator in a seed 000 valve event (opening direction).

    Phases: ``release`` (armature still on the upper seat), ``preset`` (lower
    coil at ``u_pre[k]`` or the default preset), ``feedback`` (from the gap
    ``switch_gap``, or earlier if the armature turns back short of it),
    ``landed`` (base.landed of the filtered position: the lower flux is
    stepped just above lambda_eq, then ramped to the steady flux of
    base.hold_voltage within ``HOLD_RAMP``).  In every phase but ``landed`` a holding
    flux of the upper coil is driven to zero (at ``release_voltage`` at most)
    and never reversed.

    Parameters
    ----------
    model, sample_time, supply_voltage
        As :class:`~emv_controller.base.EventController`.
    poles : three floats
        Continuous closed-loop poles (rad/s); default the paper's.
    switch_gap : float
        Gap to the lower seat (m) at which the feedback takes over (seed 000
        Sec. IV: Y_fb = -3.70 mm, a 0.3 mm gap).
    preset_voltage : float or None
        Constant lower-coil voltage (V) from release when the feedforward has
        no ``u_pre``; None: calibrated (:meth:`calibrate_preset`).
    travel_time : float or None
        Calibrate the preset for this nominal travel (s) instead of the
        softest landing.
    release_voltage : float or None
        Most negative upper-coil voltage (V) that empties a holding flux;
        None: minus the supply.
    approach_velocity : (float, float)
        Contact velocities (m/s) the default desired trajectory may imply.
    observer_scale : float
        Units of the observer's Kalman design (1e3: Sec. IV-C's; 1: SI).
    position_filter : float
        Gain (0, 1] per sample of the filtered position y_hat that decides
        the switch and the landing (seed 000 Sec. V switches on the filtered
        position): the model-based prediction from (y_hat, v_hat) corrected
        by this fraction of the measurement residual; 1: no filtering.
    compiled : bool
        Evaluate the model in :meth:`update` (acceleration, Eq. (19) flux) with
        the numba kernels of :mod:`emv_controller.kernels` (loaded here); the
        design and the preset calibration always run the model's own Python.

    Attributes
    ----------
    linearisation : FluxLinearisation
    k_d, n_ref : sampled state feedback (1x3) and reference gain (unit DC gain)
    poles_d : eigenvalues of the sampled loop
    l_c, observer_pole : continuous Kalman injection (1x2) and its pole (rad/s)
    l_d, observer_pole_d : sampled injection and error pole
    signals : ``y_hat`` (m), ``v_hat`` (m/s), ``lambda_l`` (Vs, measured or
        seed 002 Eq. (19)), ``y_d`` and ``y_r`` (m, desired and reference
        position; NaN before the switch)
    """

    name = 'posflux'
    has_kernels = True
    reference = ('Peterson, Stefanopoulou, Freudenberg (seed 002), Sec. II, V; event scheme '
                 'of Hoffmann, Peterson, Stefanopoulou, IEEE TCST 11(2), 2003, Sec. IV, V')

    def __init__(self, model, sample_time, supply_voltage, poles=PAPER_POLES,
                 switch_gap=0.3e-3, preset_voltage=None, travel_time=None,
                 release_voltage=None, approach_velocity=(0.02, 0.1),
                 observer_scale=OBSERVER_SCALE, position_filter=0.1, compiled=False):
        super().__init__(model, sample_time, supply_voltage)
        if compiled:   # a model without kernels fails before the design
            from emv_controller import kernels
            kernel_model = kernels.model_params(model)
        if len(poles) != 3 or not all(p < 0.0 for p in poles):
            raise ValueError(f'poles must be three negative reals (rad/s), got {poles}')
        if not 0.0 < switch_gap < 2.0 * model.y_seat:
            raise ValueError(f'switch_gap must be in (0, {2.0 * model.y_seat}) m, '
                             f'got {switch_gap}')
        vc_min, vc_max = approach_velocity
        if not 0.0 < vc_min <= vc_max:
            raise ValueError(f'approach_velocity must be 0 < min <= max, got {approach_velocity}')
        self.linearisation = fl = contact_linearisation(model)
        self.lam_eq, self.u_eq = fl.lam_eq, fl.u_eq
        self.u_hold = hold_voltage(model)
        if self.u_hold > self.supply:
            raise ValueError(f'{model.name}: holding the seat needs {self.u_hold:.1f} V '
                             f'(V_eq = {self.u_eq:.1f} V), more than the {self.supply} V supply')
        T = self.sample_time
        a, b, c = fl.A, fl.B, np.array([[1.0, 0.0, 0.0]])
        sysd = control.sample_system(control.ss(a, b, c, 0.0), T, method='zoh')
        self.a_d, self.b_d = ad, bd = np.asarray(sysd.A), np.asarray(sysd.B)
        self.poles = tuple(float(p) for p in poles)
        self.k_d = control.place(ad, bd, [math.exp(p * T) for p in self.poles])
        acl = ad - bd @ self.k_d
        self.poles_d = np.linalg.eigvals(acl)
        self.n_ref = 1.0 / (c @ np.linalg.solve(np.eye(3) - acl, bd)).item()
        # reduced-order observer: v from (z, lambda), Kalman gain in Sec. IV-C units
        a12 = a[:2, 2:]
        scale = np.diag([observer_scale, observer_scale])
        l_s, _, _ = control.lqe(a[2:, 2:], np.eye(1), scale @ a12, np.eye(1), np.eye(2))
        self.l_c = np.asarray(l_s) @ scale
        self.observer_pole = (a[2, 2] - self.l_c @ a12).item()
        alpha = (ad[2, 2] - math.exp(self.observer_pole * T)) / (self.l_c @ ad[:2, 2:]).item()
        self.l_d = alpha * self.l_c
        self.observer_pole_d = (ad[2, 2] - self.l_d @ ad[:2, 2:]).item()
        # hot-path floats
        self._k = tuple(float(x) for x in self.k_d[0])
        self._l = tuple(float(x) for x in self.l_d[0])
        self._ad_lam = tuple(float(x) for x in ad[1])
        self._bd_lam = float(bd[1, 0])
        self._n_extra = len(model.state_names) - 4
        self._flux_state = model.state_names[2] == 'phi_l'
        self.y_seat = model.y_seat
        self.switch_gap = float(switch_gap)
        if not 0.0 < position_filter <= 1.0:
            raise ValueError(f'position_filter must be in (0, 1], got {position_filter}')
        self.position_filter = float(position_filter)
        self.vc_min, self.vc_max = float(vc_min), float(vc_max)
        self.release_voltage = -self.supply if release_voltage is None else float(release_voltage)
        self.lam_hold = hold_flux(model, self.u_hold)
        # landed: a flux just above lambda_eq holds the seat without pulling a
        # falsely detected (noisy) landing in hard; the ramp to lam_hold does the rest
        self.lam_seat = self.lam_eq + 0.02 * (self.lam_hold - self.lam_eq)
        self.travel_time = None if travel_time is None else float(travel_time)
        self.preset_voltage = 0.0 if preset_voltage is None else float(preset_voltage)
        if preset_voltage is None:
            self.preset_voltage = self.calibrate_preset()
        if compiled:
            self._acceleration = partial(kernels.acceleration, *kernel_model)
            self._flux_from_current = partial(kernels.flux_from_current, *kernel_model)
        self.start()

    # -- design --------------------------------------------------------------

    def closed_loop(self):
        """Linearised sampled loop from y_r - y_eq to y - y_eq (m), dt = sample_time.

        x[k+1] = (A_d - B_d K) x[k] + B_d N r[k], y = x_1 (x as seed 002's
        x_lambda): the reference of the switch sample moves y from the next
        sample on.  The observer error is not excited by the reference.
        """
        acl = self.a_d - self.b_d @ self.k_d
        return control.ss(acl, self.b_d * self.n_ref, [[1.0, 0.0, 0.0]], [[0.0]],
                          self.sample_time)

    def natural_frequency(self):
        """omega_n (rad/s) of the unpowered armature at mid-travel, from the model."""
        m, h = self.model, 1e-6
        a = [m.acceleration(self._full(y, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0) for y in (h, -h)]
        return math.sqrt((a[1] - a[0]) / (2.0 * h))

    def calibrate_preset(self, samples=120):
        """Default constant preset (V) from the nominal event.

        With ``travel_time``: the preset whose nominal event lands after it
        (travel falls monotonically with the preset; scipy brentq).  Else the
        softest landing (scipy minimize_scalar, bounded) between the presets
        for a travel of 1.3 and 1.0 mechanical half periods pi / omega_n.  A
        landing whose flux cannot hold the seat (the armature touches and is
        pushed off) counts its pull-off acceleration as a velocity, 1 m/s for
        the whole spring force on the seat.
        """
        if self.travel_time is not None:
            return self._preset_for(self.travel_time, samples)
        t_half = math.pi / self.natural_frequency()
        lo = self._preset_for(1.3 * t_half, samples)
        hi = self._preset_for(t_half, samples)
        a_spring = self._pull_off(0.0)

        def cost(u):
            self.preset_voltage = u
            _, v, coil = self.nominal_event(samples)
            return 1.0e3 if v is None else abs(v) + max(self._pull_off(coil), 0.0) / a_spring
        return float(minimize_scalar(cost, bounds=(lo, hi), method='bounded',
                                     options={'xatol': 1e-3}).x)

    def _preset_for(self, travel, samples):
        """Constant preset (V) whose nominal event lands after ``travel`` (s)."""
        def miss(u):
            self.preset_voltage = u
            t = self.nominal_event(samples)[0]
            return (samples * self.sample_time if t is None else t) - travel
        if miss(self.supply) >= 0.0:
            return self.supply
        if miss(0.0) <= 0.0:
            return 0.0
        return brentq(miss, 0.0, self.supply, xtol=1e-3)

    def _pull_off(self, coil):
        """Acceleration (m/s^2) of the armature at rest on the lower seat with
        lower coil state ``coil``, positive away from the seat."""
        return self.model.acceleration(self._full(-self.y_seat, 0.0, coil, 0.0), 0.0, 0.0, 0.0)

    def nominal_event(self, samples=120, feedforward=None):
        """``(travel, v, coil)``: time from release to the first impact (s), its
        velocity (m/s) and the lower coil state then, for one event of this
        controller on its own model (exact sensors, no gas force); all None if
        it does not land within ``samples``.

        Steps the model as emv_plant's Simulator does (RK4 substeps under a
        zero-order hold; scipy's Radau where the coil is stiff), up to the
        impact only, so no seat logic is needed.
        """
        m, T, ys = self.model, self.sample_time, self.model.y_seat
        s = m.seated_state(1, 0.0)
        self.start(feedforward)
        for k in range(samples):
            i_l, i_u = m.currents(s)
            phi_l, phi_u = m.fluxes(s)
            u_l, u_u = self.update(Sample(k, k * T, s[0], i_l, i_u, phi_l, phi_u))

            def f(x):
                return m.derivatives(x, u_l, u_u, 0.0)
            n = max(1, math.ceil(T * m.stiffness_rate(s) / _RATE_STEP))
            if n > _MAX_SUBSTEPS:
                def hit(t, x):
                    return x[0] + ys
                hit.terminal = True
                sol = solve_ivp(lambda t, x: f(x), (0.0, T), s, method='Radau', events=hit,
                                rtol=1e-8, atol=1e-12)
                if sol.t_events[0].size:
                    x = sol.y_events[0][0]
                    return k * T + sol.t_events[0][0], x[1], x[2]
                s = sol.y[:, -1].tolist()
                continue
            h = T / n
            for j in range(n):
                s1 = rk4_step(f, s, h)
                if s1[0] <= -ys:
                    w = (s[0] + ys) / (s[0] - s1[0])
                    return (k * T + (j + w) * h, s[1] + w * (s1[1] - s[1]),
                            s[2] + w * (s1[2] - s[2]))
                s = s1
        return None, None, None

    # -- the event -------------------------------------------------------------

    def start(self, feedforward=None):
        """Reset for a new event released at k = 0; ``feedforward`` as in base."""
        super().start(feedforward)
        self._u_pre = tuple(feedforward.u_pre) if feedforward and len(feedforward.u_pre) else ()
        self._y_r = tuple(feedforward.y_r) if feedforward and len(feedforward.y_r) else ()
        self._prev = None
        self._skipped = 0
        self._aim, self._rho, self._gain = -self.y_seat, 0.0, 0.0

    def skip(self, samples):
        """``samples`` slots skipped: the next prediction spans them (the
        kinematics over the whole interval, the flux model sample by sample)."""
        self._skipped += samples

    def desired_at(self, j):
        """Desired position (m) ``j`` samples after the switch (see :meth:`_plan`)."""
        return self._aim + self._gain * self._rho ** j

    def reference_at(self, j):
        """Reference (m) ``j`` samples after the switch: the feedforward's
        ``y_r[j]`` (the last one holds), else the desired position."""
        if self._y_r:
            return self._y_r[min(j, len(self._y_r) - 1)]
        return self.desired_at(j)

    def _plan(self, a_fb):
        """Seed 000 Eq. (9), y_d = aim + (y_fb - aim) exp(v_fb t / (y_fb - aim)).

        Seed 000 aims at the seat, which Eq. (9) reaches only asymptotically.
        Here the aim lies ``delta`` beyond it, chosen so that y_d also
        continues the armature's acceleration a_fb (y_d'' = v_fb^2 /
        (y_fb - aim)), clipped so that the contact velocity this implies,
        |v_fb| delta / (y_fb - aim), lies within ``approach_velocity``.
        """
        gap = self.y_fb + self.y_seat
        v = max(-self.v_fb, 2.0 * self.vc_max)
        lo = self.vc_min * gap / (v - self.vc_min)
        hi = self.vc_max * gap / (v - self.vc_max)
        delta = min(max(v * v / a_fb - gap, lo), hi) if a_fb > 0.0 else hi
        self._aim = -self.y_seat - delta
        self._rho = math.exp(-self.sample_time * v / (gap + delta))
        self._gain = self.y_fb - self._aim

    def update(self, sample):
        """Voltages ``(u_l, u_u)`` (V) for one sample, in plain floats."""
        m, T, ys = self.model, self.sample_time, self.y_seat
        y, k = sample.y, sample.k
        yc = min(max(y, -ys), ys)
        g_l, g_u = yc + ys, ys - yc
        # seed 002 Eq. (19): flux from current and position without a flux sensor
        lam, lam_u = sample.phi_l, sample.phi_u
        if not math.isfinite(lam):
            lam = self._flux_from_current(sample.i_l, g_l)
        if not math.isfinite(lam_u):
            lam_u = self._flux_from_current(sample.i_u, g_u)
        if self._flux_state:
            cl, cu = lam, lam_u
        else:
            cl, cu = m.coil_state(sample.i_l, g_l), m.coil_state(sample.i_u, g_u)
        # observer: nonlinear one-step prediction, reduced-order correction
        if self._prev is None:
            v_hat, y_hat = 0.0, y
        else:
            y0, v0, a0, dz0, dl0, du0, yh0 = self._prev
            h = T * (1 + self._skipped)        # since the last sample (skipped slots)
            a1 = self._acceleration(y, v0 + h * a0, cl, cu)
            v_pred = v0 + 0.5 * h * (a0 + a1)
            y_pred = y0 + h * v0 + h * h * (2.0 * a0 + a1) / 6.0
            ad = self._ad_lam
            for _ in range(self._skipped):     # the flux over the skipped slots, v held
                dl0 = ad[0] * dz0 + ad[1] * dl0 + ad[2] * v0 + self._bd_lam * du0
                dz0 += T * v0
            lam_pred = self.lam_eq + ad[0] * dz0 + ad[1] * dl0 + ad[2] * v0 + self._bd_lam * du0
            v_hat = v_pred + self._l[0] * (y - y_pred) + self._l[1] * (lam - lam_pred)
            yh_pred = yh0 + h * v0 + h * h * (2.0 * a0 + a1) / 6.0
            self._skipped = 0
            y_hat = yh_pred + self.position_filter * (y - yh_pred)
        dz, dl = y + ys, lam - self.lam_eq
        u_u, y_d, y_r = 0.0, math.nan, math.nan
        if self.phase != 'landed' and landed(y_hat, ys):
            self.phase = 'landed'
            self._landed_at = k
        if self.phase == 'landed':
            v_hat = 0.0
            # step the flux just above lambda_eq (below it the spring would push
            # the seated armature off again), then ramp it to the hold flux
            ramp = min((k - self._landed_at) * T / HOLD_RAMP, 1.0)
            u_l = self.u_hold + max(self.lam_seat + ramp * (self.lam_hold - self.lam_seat)
                                    - lam, 0.0) / T
        else:
            if self.phase != 'feedback' and (y_hat + ys <= self.switch_gap
                                             or (y_hat < 0.0 < v_hat and k > 0)):
                self.phase = 'feedback'
                self.switch_index = k
                self.y_fb, self.v_fb = y_hat, v_hat
                self._plan(self._acceleration(y, v_hat, cl, cu))
            if self.phase == 'feedback':
                j = k - self.switch_index
                y_d, y_r = self.desired_at(j), self.reference_at(j)
                kk = self._k
                u_l = self.u_eq + self.n_ref * (y_r + ys) - kk[0] * dz - kk[1] * dl - kk[2] * v_hat
                u_l = max(u_l, -max(lam, 0.0) / T)   # may empty the flux, never reverse it
            else:
                if self.phase == 'release' and y_hat < ys - LANDED_GAP:
                    self.phase = 'preset'
                pre = self._u_pre
                u_l = pre[min(k, len(pre) - 1)] if pre else self.preset_voltage
            if lam_u > 0.05 * self.lam_eq:
                u_u = max(self.release_voltage, -lam_u / T)
        u_l, u_u = self.clip(u_l), self.clip(u_u)
        a_now = self._acceleration(y, v_hat, cl, cu)
        self._prev = (y, v_hat, a_now, dz, dl, u_l - self.u_eq, y_hat)
        self.signals = {'y_hat': y_hat, 'v_hat': v_hat, 'lambda_l': lam, 'y_d': y_d, 'y_r': y_r}
        return u_l, u_u

    def _full(self, y, v, coil_l, coil_u):
        return [y, v, coil_l, coil_u] + [0.0] * self._n_extra

    def _acceleration(self, y, v, coil_l, coil_u):
        """The model's acceleration (m/s^2) without voltages or force."""
        return self.model.acceleration(self._full(y, v, coil_l, coil_u), 0.0, 0.0, 0.0)

    def _flux_from_current(self, i, gap):
        return self.model.flux_from_current(i, gap)
