"""Seed 001's flat output and its end-control trajectory (Chung, Koch, Lynch
2007, Secs. III-IV), the design half of :mod:`emv_controller.flatness`.

* :class:`FlatMap`: the flat output ``y = x`` (Eq. (7)), its state map
  Eq. (8c) with scipy's Lambert W (branch -1) and the input map Eq. (11);
* :func:`design_trajectory`: the quartic B-spline (order 5, 6 evenly spaced
  simple knots, Eq. (25)) of the feasibility problem of Sec. IV,
  constraints (15)-(24), solved by SLSQP as the least-peak-voltage problem;
* :func:`preset_onset`: the open-loop preset the paper assumes but does not
  design, by shooting on the model.

Catch frame ``x = -y`` throughout (the lower coil at ``x = +y_seat`` plays
the paper's coil 1).
"""

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import BSpline
from scipy.optimize import brentq, minimize
from scipy.special import lambertw

__all__ = ['DURATION', 'FlatMap', 'FlatTrajectory', 'design_trajectory', 'preset_onset']

# Sec. IV: spline order (quartic), number of knots
_ORDER, _KNOTS = 5, 6
#: Sec. IV: end-control duration (s), the default of every EndControl core
DURATION = 1.84e-3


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

    voltage = _VoltageBound(flat, rows, f_rows, margin, v_max)

    hess = rows[3].T @ rows[3]
    kkt = np.block([[hess, e_mat.T], [e_mat, np.zeros((5, 5))]])
    th0 = np.linalg.solve(kkt, np.r_[np.zeros(n), e_rhs])[:n]
    p0 = np.r_[th0, 1.05 * np.abs(voltage.coordinates(th0)[2]).max()]
    unit = np.r_[np.zeros(n), 1.0]
    res = minimize(lambda p: p[n], p0, jac=lambda p: unit, method='SLSQP',
                   options={'maxiter': 300, 'ftol': 1e-10},
                   constraints=[{'type': 'eq', 'fun': lambda p: e_mat @ p[:n] - e_rhs,
                                 'jac': lambda p: np.c_[e_mat, np.zeros(5)]},
                                {'type': 'ineq', 'fun': lambda p: lin_mat @ p[:n] - lin_rhs,
                                 'jac': lambda p: np.c_[lin_mat, np.zeros(len(lin_rhs))]},
                                {'type': 'ineq', 'fun': voltage, 'jac': voltage.jac}])
    th, peak = res.x[:n], res.x[n]
    if (np.abs(e_mat @ th - e_rhs).max() > 1e-8 or (lin_mat @ th - lin_rhs).min() < -1e-7
            or voltage(res.x).min() < -1e-7 or peak > v_max):
        raise ValueError(f'seed 001 feasibility problem (15)-(24) infeasible: peak '
                         f'{peak:.2f} V for |v| <= {v_max} V ({res.message})')
    spline = BSpline(knots * duration, th * 1e-3, k - 1)
    return FlatTrajectory(spline, duration, flat, res)


class _VoltageBound:
    """Sec. IV's nonlinear constraints on ``p = (theta, peak)``: the force stays
    below the saturated one (Eq. (8d), by ``margin``) and ``|v| <= peak`` by
    Eq. (11) on the grid (``rows``: d^nu x / dt^nu per spline coefficient);
    the value scaled to O(1) and its Jacobian, for SLSQP."""

    def __init__(self, flat, rows, f_rows, margin, v_max):
        self.map, self.rows, self.f_rows = flat, rows, f_rows
        self.margin, self.v_max, self.n = margin, v_max, rows[0].shape[1]

    def coordinates(self, th):
        """The flat coordinates, the force limit and Eq. (11)'s voltage on the grid."""
        flat, z = self.map, [r @ th for r in self.rows]
        f_req = flat.m * z[2] - flat.a(z[0], z[1])
        lim = (1.0 - self.margin) * flat.force_limit(z[0])
        # outside the Lambert-W domain (only while iterating) a mid-domain force stands in
        bad = (f_req <= 0.0) | (f_req >= lim)
        z[2] = np.where(bad, (0.5 * lim + flat.a(z[0], z[1])) / flat.m, z[2])
        return z, lim, flat.voltage(*z)

    def __call__(self, p):
        n, flat = self.n, self.map
        z, lim, v = self.coordinates(p[:n])
        f_req = flat.m * (self.rows[2] @ p[:n]) - flat.a(z[0], z[1])
        return np.concatenate([(lim - f_req) * 1e-2, (p[n] - v) / self.v_max,
                               (p[n] + v) / self.v_max])

    def jac(self, p):
        """Chain rule through the four flat coordinates (central differences of Eq. (11))."""
        n, flat, rows = self.n, self.map, self.rows
        z, _, v = self.coordinates(p[:n])
        n_check = len(z[0])
        dv = np.zeros((n_check, n))
        for nu, h in enumerate((1e-9, 1e-6, 1e-3, 1.0)):
            zp, zm = list(z), list(z)
            zp[nu], zm[nu] = z[nu] + h, z[nu] - h
            dv += ((flat.voltage(*zp) - flat.voltage(*zm)) / (2.0 * h))[:, None] * rows[nu]
        x = z[0]
        dlim = (1.0 - self.margin) * (flat.force_limit(x + 1e-9)
                                      - flat.force_limit(x - 1e-9)) / 2e-9
        one = np.ones((n_check, 1)) / self.v_max
        return np.vstack([np.c_[(dlim[:, None] * rows[0] - self.f_rows * 1e2) * 1e-2,
                                np.zeros((n_check, 1))],
                          np.c_[-dv / self.v_max, one], np.c_[dv / self.v_max, one]])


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
