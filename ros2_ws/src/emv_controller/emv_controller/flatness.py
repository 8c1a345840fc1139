"""Seed 001: flatness-based voltage end-control (Chung, Koch, Lynch 2007, Sec. III-V).

Design (at start-up, from the model's parameters):

* the flat output ``y = x`` (Eq. (7)), its state map Eq. (8c) with scipy's
  Lambert W (branch -1) and the input map Eq. (11);
* the desired trajectory: quartic B-spline (order 5, 6 evenly spaced simple
  knots on ``[t0, tf]``, Eq. (25)) from the feasibility problem of Sec. IV,
  constraints (15)-(24) with ``|v| <= supply`` via Eq. (11), solved by SLSQP
  as the least-peak-voltage problem (:func:`design_trajectory`);
* the error dynamics Eq. (12) with Sec. V's gains, sampled by pole matching
  (the paper's rig ran at 50 kHz: at 10 kHz its poles are scaled with the
  sample rate, see :class:`FlatnessController`);
* a constant-gain Kalman position/velocity filter and the EWMA acceleration
  of Sec. V (:class:`VelocityFilter`);
* the open-loop preset the paper assumes but does not design: the supply on
  the catching coil from an onset found by shooting on the model, so that
  the coil carries ``i_c(t0)`` = 8.9 A (Eq. (23)) at the start position.

Coordinates: a core runs the opening event (wire ``y``); the paper's closing
equations hold in the catch frame ``x = -y`` (the lower coil at
``x = +y_seat`` plays the paper's coil 1).  Applies to the models with the
flux law of Eq. (1), i.e. ``chung2007`` (its eddy branch, Eqs. (26)-(28), is
ignored by the design as in the paper); the other models have other force
laws, for which Eqs. (8c) and (11) do not hold (ValueError).
"""

import math
from collections import namedtuple

import control
import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import BSpline
from scipy.optimize import brentq, minimize
from scipy.special import lambertw

from emv_controller.base import EventController, float_rows, hold_voltage, landed
from emv_controller.closed_loop import simulate_event

__all__ = ['DURATION', 'EndControl', 'FlatMap', 'FlatTrajectory', 'FlatnessController',
           'PAPER_GAINS', 'Plan', 'VelocityFilter', 'design_trajectory', 'preset_onset']

#: Sec. V error-dynamics gains (k0 1/s^3, k1 1/s^2, k2 1/s)
PAPER_GAINS = (8.0e12, 1.02248e9, 6.0e4)
# Sec. IV: spline order (quartic), number of knots
_ORDER, _KNOTS = 5, 6
#: Sec. IV: end-control duration (s), the default of every EndControl core
DURATION = 1.84e-3
# samples the estimate must stay within 10 um of the seat, at rest, to count as landed
_LANDED_SAMPLES = 3
_SEATED_SPEED = 5.0e-3
# Sec. VI: the paper's rig samples at 50 kHz
_PAPER_SAMPLE_TIME = 2.0e-5
# held-seat plan: onsets tried before the paper's, as fractions of the stroke
_HELD_ONSETS = (0.04, 0.08, 0.12, 0.16)
# an event simulated for a plan reaches the end-control start within this (s)
_PLAN_HORIZON = 0.02

#: a preset onset ``x_on`` (catch frame, m) and the trajectory it leads to;
#: ``v_sel``: the speed (m/s) the armature passes ``x_sel`` with on the way
Plan = namedtuple('Plan', 'v_sel x_on trajectory')


class FlatMap:
    """Eqs. (1)-(3), (8), (10)-(11) of the catching coil in the catch frame ``x``.

    Vectorised (numpy) for the design; :meth:`feedback_voltage` is the
    plain-float per-sample form.  The model's air-core inductance ``l_0`` (flux
    ``lambda + l_0 i``) leaves the force and Eq. (8c) unchanged and adds
    ``l_0 di/dt`` to Eq. (11); ``l_0 = 0`` is Eq. (11) exactly.
    """

    def __init__(self, model):
        names = ('lambda_s', 'c1', 'c2', 'c3', 'k_s', 'b', 'r_c')
        if not all(hasattr(model, n) for n in names):
            raise ValueError(f'{model.name}: the flatness design needs the flux law of seed 001 '
                             f'Eq. (1) ({", ".join(names)})')
        self.ls, self.c1, self.c2, self.c3 = model.lambda_s, model.c1, model.c2, model.c3
        self.k_s, self.b, self.r, self.m = model.k_s, model.b, model.r_c, model.mass
        self.l_0 = float(getattr(model, 'l_0', 0.0))
        self.y_seat = model.y_seat

    def f(self, x):
        """f of Eq. (1)."""
        return 2.0 * self.c1 / (self.c2 - x) + self.c3

    def fp(self, x):
        """f'(x) = 2 C_1 / (C_2 - x)^2."""
        return 2.0 * self.c1 / (self.c2 - x) ** 2

    def a(self, x, xd):
        """Eq. (4): spring and friction force A(x, xd) = -(k_s x + B xd)."""
        return -(self.k_s * x + self.b * xd)

    def force(self, x, i):
        """Eq. (3)."""
        f, a = self.f(x), i * self.f(x)
        return self.ls * self.fp(x) / f ** 2 * (1.0 - (1.0 + a) * np.exp(-a))

    def force_limit(self, x):
        """Saturated force ``lambda_s f' / f^2`` (g = 0 in Eq. (8d))."""
        return self.ls * self.fp(x) / self.f(x) ** 2

    def g(self, x, xd, xdd):
        """Eq. (8d)."""
        return 1.0 - self.f(x) ** 2 * (self.m * xdd - self.a(x, xd)) / (self.ls * self.fp(x))

    def current(self, x, xd, xdd):
        """Eq. (8c): ``i_c = -(W_-1(-g/e) + 1) / f`` (NaN outside 0 < g <= 1)."""
        z = -np.asarray(self.g(x, xd, xdd), dtype=float) / math.e
        w = lambertw(np.clip(z, -1.0 / math.e, -1e-300), -1).real
        return np.where((z >= -1.0 / math.e) & (z < 0.0), -(w + 1.0) / self.f(x), np.nan)

    def voltage(self, x, xd, xdd, x3, i=None):
        """Eq. (11) (plus ``l_0 di/dt``); ``i`` defaults to Eq. (8c)."""
        i = self.current(x, xd, xdd) if i is None else i
        f, fp, e = self.f(x), self.fp(x), np.exp(-i * self.f(x))
        fdot_x = 2.0 * xd * self.force(x, i) * (1.0 / (self.c2 - x) - fp / f)
        adot = -(self.k_s * xd + self.b * xdd)
        num = self.m * x3 - adot - fdot_x
        return f / (i * fp) * num + self.r * i + self.l_0 * (num - self.ls * fp ** 2 * i * i * e
                                                             * xd / f) / (self.ls * fp * i * e)

    def feedback_voltage(self, x, xd, xdd, x3, i):
        """Eq. (11)/(14) in plain floats: voltage that makes ``x''' = x3`` at (x, xd, xdd, i)."""
        d = self.c2 - x
        f = 2.0 * self.c1 / d + self.c3
        fp = 2.0 * self.c1 / (d * d)
        a = i * f
        e = math.exp(-a)
        force = self.ls * fp / (f * f) * (1.0 - (1.0 + a) * e)
        num = self.m * x3 + self.k_s * xd + self.b * xdd - 2.0 * xd * force * (1.0 / d - fp / f)
        v = f / (i * fp) * num + self.r * i
        if self.l_0:
            v += self.l_0 * (num - self.ls * fp * fp * i * i * e * xd / f) / (self.ls * fp * i * e)
        return v

    def force_float(self, x, i):
        """Eq. (3) in plain floats."""
        d = self.c2 - x
        f = 2.0 * self.c1 / d + self.c3
        a = abs(i) * f
        return self.ls * 2.0 * self.c1 / (d * d) / (f * f) * (1.0 - (1.0 + a) * math.exp(-a))


class FlatTrajectory:
    """Desired catch-frame trajectory ``x_d(t)``, ``t`` from the end-control start.

    ``spline`` is the B-spline of Eq. (25); per sample it is evaluated from
    its quartic pieces (Taylor coefficients at the knots) in plain floats.
    Beyond ``duration`` the reference continues linearly at the landing
    velocity (zero acceleration), so it never stops short of the seat.
    ``current(t)`` is Eq. (8c) along it (0 A where no force is needed).
    """

    def __init__(self, spline, duration, flat, result=None):
        self.spline, self.duration, self.result = spline, float(duration), result
        # each knot interval is one quartic: Taylor coefficients at its left knot
        self._breaks = tuple(float(b) for b in np.unique(spline.t))
        deg = spline.k
        self._pieces = []
        for b in self._breaks[:-1]:
            c = [float(spline(b, nu)) / math.factorial(nu) for nu in range(deg, -1, -1)]
            derivs = []
            for _ in range(4):
                derivs.append(tuple(c))
                n = len(c) - 1
                c = [c[k] * (n - k) for k in range(n)]
            self._pieces.append(tuple(derivs))
        self._h = (self._breaks[-1] - self._breaks[0]) / (len(self._breaks) - 1)
        self.end = tuple(float(spline(duration, nu)) for nu in range(3))
        t = np.linspace(0.0, duration, 401)
        i_d = np.nan_to_num(flat.current(*(spline(t, nu) for nu in range(3))), nan=0.0)
        self._i_table = tuple(float(v) for v in i_d)

    def at(self, t):
        """``(x_d, xd_d, xdd_d, x3_d)`` at ``t`` s after the start (floats)."""
        if t >= self.duration:
            x, v, _ = self.end
            return x + v * (t - self.duration), v, 0.0, 0.0
        t = max(t, 0.0)
        j = min(int((t - self._breaks[0]) / self._h), len(self._pieces) - 1)
        dt = t - self._breaks[j]
        out = []
        for c in self._pieces[j]:
            acc = 0.0
            for ck in c:
                acc = acc * dt + ck
            out.append(acc)
        return tuple(out)

    def current(self, t):
        """Open-loop coil current along ``x_d``, Eq. (8c) (table, linear interpolation)."""
        tab = self._i_table
        u = min(max(t, 0.0), self.duration) / self.duration * (len(tab) - 1)
        j = min(int(u), len(tab) - 2)
        return tab[j] + (u - j) * (tab[j + 1] - tab[j])


def design_trajectory(flat, x0, v0, i0, duration=DURATION, v_land_max=0.1, v_max=42.0,
                      n_check=101, margin=0.01):
    """Solve the feasibility problem of Sec. IV for a :class:`FlatTrajectory`.

    Parameters
    ----------
    flat : FlatMap
    x0, v0, i0 : float
        Start position (m, catch frame), velocity (m/s) and coil current (A):
        Eqs. (15), (17), (23); Eq. (20) follows from them.
    duration : float
        ``t_f - t0`` (s).
    v_land_max : float
        Eq. (18) bound (m/s).
    v_max : float
        Eq. (24) voltage bound (V).
    n_check : int
        Grid on which Eqs. (19), (22), (24) are imposed (Sec. IV: discretised).
    margin : float
        Relative distance kept from the saturated force (g = 0 in Eq. (8d)),
        where Eq. (8c) ceases to exist.

    The paper states no objective.  The problem is solved as: least peak
    ``|v|`` (Eq. (11)) subject to (15)-(23), by SLSQP from the least-jerk
    spline of the equality constraints; it is feasible iff that peak is
    within ``v_max``, and its solution leaves the feedback the largest
    voltage margin (with 42 V this actuator keeps only a few volts).
    Raises ValueError when infeasible.
    """
    k = _ORDER
    knots = np.r_[[0.0] * (k - 1), np.linspace(0.0, 1.0, _KNOTS), [1.0] * (k - 1)]
    n = len(knots) - k
    basis = BSpline(knots, np.eye(n), k - 1)
    tau = np.linspace(0.0, 1.0, n_check)
    # rows: d^nu x / dt^nu per coefficient (coefficients in mm, time normalised)
    rows = [basis.derivative(nu)(tau) * 1e-3 / duration ** nu if nu else basis(tau) * 1e-3
            for nu in range(4)]
    a0 = (flat.force(x0, i0) + flat.a(x0, v0)) / flat.m                        # Eq. (20)
    # Eqs. (15), (16), (17), (20), (21), scaled to O(1)
    e_mat = np.vstack([rows[0][0] * 1e3, rows[0][-1] * 1e3, rows[1][0],
                       rows[2][0] * 1e-3, rows[2][-1] * 1e-3])
    e_rhs = np.array([x0 * 1e3, flat.y_seat * 1e3, v0, a0 * 1e-3, 0.0])
    # Eq. (18), Eq. (19) (interior), Eq. (22) as m xdd - A > 0 (N / 100): linear in theta
    f_rows = (flat.m * rows[2] + flat.k_s * rows[0] + flat.b * rows[1]) * 1e-2
    lin_mat = np.vstack([-rows[1][-1:], rows[1][1:-1], f_rows])
    lin_rhs = np.r_[-v_land_max, np.zeros(n_check - 2 + n_check)]

    def flat_voltage(th):
        z = [r @ th for r in rows]
        f_req = flat.m * z[2] - flat.a(z[0], z[1])
        lim = (1.0 - margin) * flat.force_limit(z[0])
        # outside the Lambert-W domain (only while iterating) a mid-domain force stands in
        bad = (f_req <= 0.0) | (f_req >= lim)
        z[2] = np.where(bad, (0.5 * lim + flat.a(z[0], z[1])) / flat.m, z[2])
        return z, lim, flat.voltage(*z)

    def nonlin(p):
        z, lim, v = flat_voltage(p[:n])
        f_req = flat.m * (rows[2] @ p[:n]) - flat.a(z[0], z[1])
        return np.concatenate([(lim - f_req) * 1e-2, (p[n] - v) / v_max, (p[n] + v) / v_max])

    def nonlin_jac(p):
        # chain rule through the four flat coordinates (central differences of Eq. (11))
        z, _, v = flat_voltage(p[:n])
        dv = np.zeros((n_check, n))
        for nu, h in enumerate((1e-9, 1e-6, 1e-3, 1.0)):
            zp, zm = list(z), list(z)
            zp[nu], zm[nu] = z[nu] + h, z[nu] - h
            dv += ((flat.voltage(*zp) - flat.voltage(*zm)) / (2.0 * h))[:, None] * rows[nu]
        x = z[0]
        dlim = (1.0 - margin) * (flat.force_limit(x + 1e-9) - flat.force_limit(x - 1e-9)) / 2e-9
        one = np.ones((n_check, 1)) / v_max
        return np.vstack([np.c_[(dlim[:, None] * rows[0] - f_rows * 1e2) * 1e-2,
                                np.zeros((n_check, 1))],
                          np.c_[-dv / v_max, one], np.c_[dv / v_max, one]])

    hess = rows[3].T @ rows[3]
    kkt = np.block([[hess, e_mat.T], [e_mat, np.zeros((5, 5))]])
    th0 = np.linalg.solve(kkt, np.r_[np.zeros(n), e_rhs])[:n]
    p0 = np.r_[th0, 1.05 * np.abs(flat_voltage(th0)[2]).max()]
    unit = np.r_[np.zeros(n), 1.0]
    res = minimize(lambda p: p[n], p0, jac=lambda p: unit, method='SLSQP',
                   options={'maxiter': 300, 'ftol': 1e-10},
                   constraints=[{'type': 'eq', 'fun': lambda p: e_mat @ p[:n] - e_rhs,
                                 'jac': lambda p: np.c_[e_mat, np.zeros(5)]},
                                {'type': 'ineq', 'fun': lambda p: lin_mat @ p[:n] - lin_rhs,
                                 'jac': lambda p: np.c_[lin_mat, np.zeros(len(lin_rhs))]},
                                {'type': 'ineq', 'fun': nonlin, 'jac': nonlin_jac}])
    th, peak = res.x[:n], res.x[n]
    if (np.abs(e_mat @ th - e_rhs).max() > 1e-8 or (lin_mat @ th - lin_rhs).min() < -1e-7
            or nonlin(res.x).min() < -1e-7 or peak > v_max):
        raise ValueError(f'seed 001 feasibility problem (15)-(24) infeasible: peak '
                         f'{peak:.2f} V for |v| <= {v_max} V ({res.message})')
    spline = BSpline(knots * duration, th * 1e-3, k - 1)
    return FlatTrajectory(spline, duration, flat, res)


def preset_onset(model, x0, i0, voltage, t_on=None):
    """Onset of ``voltage`` on the catching coil so that it carries ``i0`` when
    the armature reaches ``x0`` (catch frame): ``(t_on, x_on, v0)``, the onset
    in s after the release, the armature's position then (catch frame, m) and
    its speed (m/s) at ``x0``.

    Shooting on ``model.derivatives`` (upper coil off, released from rest at
    the upper seat) with ``solve_ivp`` and ``brentq``; onset 0 when even an
    onset at the release does not reach ``i0``.  A given ``t_on`` is kept
    (only the speed is computed).
    """
    y_sw = -x0
    s_rel = [model.y_seat, 0.0] + [0.0] * (len(model.state_names) - 2)

    def cross(t, s):
        return s[0] - y_sw
    cross.terminal = True
    free = solve_ivp(lambda t, s: model.derivatives(s, 0.0, 0.0, 0.0), (0.0, 0.02), s_rel,
                     events=cross, dense_output=True, rtol=1e-9, atol=1e-12)
    if not free.t_events[0].size:
        raise ValueError(f'{model.name}: free flight never reaches the end-control start')
    t_free = float(free.t_events[0][0])

    def arrival(t_on):
        sol = solve_ivp(lambda t, s: model.derivatives(s, voltage, 0.0, 0.0),
                        (t_on, t_on + 0.02), free.sol(t_on), events=cross,
                        rtol=1e-9, atol=1e-12, max_step=2e-5)
        if not sol.t_events[0].size:
            raise ValueError(f'{model.name}: the preset pulls the armature back')
        s = sol.y_events[0][0]
        return model.currents(s)[0] - i0, -float(s[1])
    if t_on is None:
        t_on = 0.0
        if arrival(0.0)[0] > 0.0:
            t_on = brentq(lambda t: arrival(t)[0], 0.0, t_free * (1.0 - 1e-6), xtol=1e-9)
    t_on = float(t_on)
    return t_on, -float(free.sol(t_on)[0]), arrival(t_on)[1]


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


class FlatnessController(EndControl):
    """Seed 001 end-control: preset pulse, then the flatness-based voltage Eq. (14).

    Parameters
    ----------
    model, sample_time, supply_voltage
        See :class:`emv_controller.base.EventController`.
    start_gap : float
        End-control start, distance from the catching seat (m); Eq. (15):
        x = 2.55 mm of the [-4, 4] mm range, i.e. 1.45 mm.
    v0 : float, optional
        Eq. (17); default the speed the preset delivers there (shooting on the
        model, :func:`preset_onset`): the paper's 2.59 m/s is below the free
        flight's 2.60 m/s on this model, and the design only tolerates an
        inconsistent start when the feedback has voltage to spare.
    i0 : float
        Eq. (23): 8.9 A.
    duration, v_land_max : float
        ``t_f - t0`` = 1.84 ms (Sec. IV), Eq. (18): 0.1 m/s.
    gains : tuple
        ``(k0, k1, k2)`` of Eq. (12), default Sec. V's.
    pole_scale : float, optional
        Eq. (12)'s poles are multiplied by it; default ``min(1, 2e-5 / T)``:
        the paper's poles per sample of its 50 kHz rig (at 10 kHz the paper's
        own poles do not land, see tests).
    sampled : {'matched', 'direct'}
        'direct' applies the continuous gains at the samples (the paper's
        implementation; refused where that sampled loop is unstable);
        'matched' places the zero-order-hold Brunovsky loop (Appendix I,
        Eq. (30)) poles at ``exp(p T)``.
    acceleration : {'model', 'ewma'}
        ``xdd`` in Eq. (14): Eq. (4) with the measured current and the
        filter's disturbance force, or the EWMA of Sec. V.
    position_noise, force_noise, alpha : float
        Kalman filter assumptions and EWMA weight, see :class:`VelocityFilter`.
    u_pre : float, optional
        Constant preset voltage from the release; default the supply from the
        onset of :func:`preset_onset` (the paper's +42 V pull-in, Sec. VII).
        On ``chung2007`` a constant 8.9 A preset arrives at 2.77 m/s, for
        which (15)-(24) are infeasible (ValueError).
    i_min : float
        Floor (A) on the current in Eq. (14)'s ``1 / i_c`` (Sec. III's singularity).
    held_plan : bool
        Also plan an event from a held seat (see :class:`EndControl`).  Off
        by default: Eq. (14)'s feedback absorbs the slower arrival of a held
        start with the paper's plan (landing 0.078 m/s, 0.087 m/s with the
        held plan: README), where the PI baseline needs the held plan.

    ``signals``: ``y_hat``, ``v_hat``, ``a_hat`` (estimates, wire frame),
    ``y_d``, ``y_r`` (reference, offset reference, wire frame), ``i_d``
    (open-loop current, Eq. (8c)), ``i_c`` (measured), ``tau`` (trajectory time, s).
    """

    name = 'flatness'
    reference = 'Chung, Koch, Lynch, IEEE TCST 15(2), 2007, Sec. III-V'

    def __init__(self, model, sample_time, supply_voltage, start_gap=1.45e-3, v0=None, i0=8.9,
                 duration=DURATION, v_land_max=0.1, gains=PAPER_GAINS, pole_scale=None,
                 sampled='matched', acceleration='model', position_noise=3.0e-5,
                 force_noise=20.0, alpha=0.8, u_pre=None, i_min=0.5, held_plan=False):
        super().__init__(model, sample_time, supply_voltage)
        if sampled not in ('matched', 'direct') or acceleration not in ('model', 'ewma'):
            raise ValueError(f'sampled must be matched/direct, acceleration model/ewma; '
                             f'got {sampled!r}, {acceleration!r}')
        self.acceleration = acceleration
        self.i_min = float(i_min)
        self._design(start_gap, v0, i0, duration, v_land_max, u_pre, position_noise,
                     force_noise, alpha, held_plan)
        scale = min(1.0, _PAPER_SAMPLE_TIME / self.sample_time) if pole_scale is None \
            else float(pole_scale)
        k0, k1, k2 = (float(k) for k in gains)
        self.gains = (k0 * scale ** 3, k1 * scale ** 2, k2 * scale)
        self.poles = np.roots([1.0, self.gains[2], self.gains[1], self.gains[0]])
        brunovsky = control.ss(np.diag([1.0, 1.0], 1), [[0.0], [0.0], [1.0]], np.eye(3), 0)
        self._zoh = control.sample_system(brunovsky, self.sample_time, method='zoh')
        if sampled == 'matched':
            k = control.place(self._zoh.A, self._zoh.B, np.exp(self.poles * self.sample_time))
            self.k = tuple(float(v) for v in np.ravel(k))
        else:
            self.k = self.gains
        if max(abs(np.linalg.eigvals(self.closed_loop().A))) >= 1.0:
            raise ValueError(f'gains {self.gains} give an unstable sampled loop at '
                             f'T = {self.sample_time} s; use sampled="matched" or a shorter T')
        self._make_plans()
        self.start()

    def closed_loop(self):
        """Discrete error loop of Eq. (12) at the sample time (zero-order hold).

        State ``(x~, xd~, xdd~)``; input the reference offset ``y_r - y_d``,
        output the position deviation ``y - y_d`` (the same map in the wire
        and the catch frame).
        """
        a, b = self._zoh.A, self._zoh.B
        return control.ss(a - b @ np.array([self.k]), b * self.k[0], [[1.0, 0.0, 0.0]], 0,
                          self.sample_time)

    def feedback(self, tau, x, v, acc, i_c, ref, off):
        """Eqs. (13)-(14) at the estimates, the measured current and the reference."""
        xd, vd, ad, jd = ref
        k0, k1, k2 = self.k
        x3 = jd - k2 * (acc - ad) - k1 * (v - vd) - k0 * (x - xd - off)          # Eq. (13)
        return self.flat.feedback_voltage(min(x, self.model.y_seat), v, acc, x3,
                                          max(i_c, self.i_min))                  # Eq. (14)
