"""Compiled (numba) per-sample kernels of the controllers' estimators.

Hand-written numba kernels rather than numpy: a 10 kHz loop leaves 10 us per
sample for a whole ``update``, and the EKF of :mod:`emv_controller.ekf` costs
about 130 us per sample in CPython (its 5x5 covariance, RK4 prediction and
forward-difference Jacobians); numpy on 4-6 element states is slower still.

The kernels mirror the pure-Python reference function by function, in the same
operation order (the same names: ``_rk4`` = emv_plant's ``rk4_step``,
``_taylor2``, ``_matmul``, ``_predict_covariance``, ``_scalar_update`` of
ekf.py and estimation.py), so that a compiled core gives the reference's
voltages to rounding (tests/test_controller_kernels.py holds them to 1e-12 on
whole events).  The reference stays CPython list code: run uncompiled
(``NUMBA_DISABLE_JIT=1``) these kernels give the same voltages at twice its
time (measured: 284 against 147 us per lqr+ekf sample).  Python's ``min`` /
``max`` are kept exactly (``_max``, ``_min``: which argument wins with a NaN).

The models' equations are here too (the models stay plain Python), for the
models with kernels (:data:`KINDS`); their parameters come from the model
object (:func:`model_params`), so scaled plants work.  Imported only when a
core is built with ``compiled=True``: the public kernels carry explicit
signatures, so they are compiled (or loaded from numba's cache) at import,
never inside a sample.
"""

import math

import numpy as np

try:
    from numba import njit
except ImportError as error:   # pragma: no cover - numba is in requirements.txt
    raise ImportError('compiled=True needs numba (requirements.txt pins numba==0.68.1); '
                      'without it use compiled=False') from error

from emv_plant.models.hoffmann2003 import Hoffmann2003, Hoffmann2003Printed
from emv_plant.models.peterson2006 import Peterson2006

__all__ = ['KINDS', 'acceleration', 'ekf_correct', 'ekf_params', 'ekf_predict',
           'flux_from_current', 'model_params']

HOFFMANN, PETERSON = 0, 1
#: model class -> kernel kind (exact classes: a subclass may change the equations)
KINDS = {Hoffmann2003: HOFFMANN, Hoffmann2003Printed: HOFFMANN, Peterson2006: PETERSON}

# forward-difference steps of ekf.py: position (m), velocity (m/s), coil (relative)
_DY, _DV, _DC = 1.0e-9, 1.0e-4, 1.0e-7

# layout of the EKF parameter vector (ekf_params); the model's follow at _MODEL
(_N, _I_FORCE, _I_RHO, _N_SUB, _T, _COIL_SCALE, _R, _POS_OPEN, _POS_CLOSED, _CURRENT,
 _FLUX, _USE_FLUX, _P_VOLTAGE, _P_RES_NOISE, _P_FORCE, _P_FORCE_RATE, _P_FORCE_SLOPE,
 _P_RES_RATE, _UNSEAT, _UNSEATED_V2, _KIND, _MODEL) = range(22)


def model_params(model):
    """``(kind, parameters)`` of ``model`` for the model kernels; ValueError for
    a model without kernels.  Parameters start with ``y_seat``, ``mass``."""
    kind = KINDS.get(type(model))
    if kind is None:
        raise ValueError(f"{model.name}: no compiled kernels (models with them: "
                         f"{', '.join(sorted(cls.name for cls in KINDS))}); use compiled=False")
    if kind == HOFFMANN:
        names = ('y_seat', 'mass', 'damping', 'stiffness', 'resistance', 'l_f', 'dl_f', 'y_f',
                 'force_divisor')
    else:
        names = ('y_seat', 'mass', 'k_s', 'b', 'r', 'k_a', 'k_b')
    return kind, np.array([float(getattr(model, a)) for a in names])


# -- the models ------------------------------------------------------------------

@njit(cache=True)
def _geometry(kind, mp, y):
    """The gap terms of position ``y`` that the model's equations share, each
    as the model computes it: hoffmann2003 the inductances L(gap) and
    exp(-gap / Y_f) of both coils; peterson2006 ``k_b + gap`` as its
    derivatives and as its currents sum it.  Reused where only the coil
    states change (the Jacobians' columns)."""
    ys = mp[0]
    if kind == HOFFMANN:
        l_f, dl_f, y_f = mp[5], mp[6], mp[7]
        e_l = math.exp(-(y + ys) / y_f)
        e_u = math.exp(-(ys - y) / y_f)
        return (l_f - dl_f * (1.0 - e_l), l_f - dl_f * (1.0 - e_u), e_l, e_u)
    k_b = mp[6]
    return (k_b + ys + y, k_b + ys - y, k_b + (y + ys), k_b + (ys - y))


@njit(cache=True)
def _derivatives(kind, mp, geo, s, u_l, u_u, f_ext):
    """``model.derivatives`` of a 4-state flux model (hoffmann2003 Eqs. (4)-(7),
    peterson2006 seed 003 Sec. III) with ``geo = _geometry(kind, mp, s[0])``."""
    y, v, c_l, c_u = s
    if kind == HOFFMANN:
        m, damping, stiffness, r, dl_f, y_f, div = mp[1], mp[2], mp[3], mp[4], mp[6], mp[7], mp[8]
        den_l, den_u, e_l, e_u = geo
        k = dl_f / (2.0 * y_f * div)
        f_l = -k * c_l * c_l * e_l / (den_l * den_l)
        f_u = k * c_u * c_u * e_u / (den_u * den_u)
        dv = (-stiffness * y - damping * v + f_l + f_u + f_ext) / m
        return (v, dv, u_l - r * c_l / den_l, u_u - r * c_u / den_u)
    m, k_s, b, r, k_a = mp[1], mp[2], mp[3], mp[4], mp[5]
    f_mag = (c_u * c_u - c_l * c_l) / (2.0 * k_a)
    dv = (f_mag - k_s * y - b * v + f_ext) / m
    c = r / k_a
    return (v, dv, u_l - c * c_l * geo[0], u_u - c * c_u * geo[1])


@njit(cache=True)
def _currents(kind, mp, geo, s):
    """``model.currents``: hoffmann2003 I = Phi / L(gap), peterson2006 seed 002 Eq. (8)."""
    if kind == HOFFMANN:
        return s[2] / geo[0], s[3] / geo[1]
    return s[2] * geo[2] / mp[5], s[3] * geo[3] / mp[5]


@njit('float64(int64, float64[::1], float64, float64, float64, float64)', cache=True)
def acceleration(kind, mp, y, v, c_l, c_u):
    """``model.acceleration`` of state ``(y, v, c_l, c_u)`` without voltages or force."""
    return _derivatives(kind, mp, _geometry(kind, mp, y), (y, v, c_l, c_u), 0.0, 0.0, 0.0)[1]


@njit('float64(int64, float64[::1], float64, float64)', cache=True)
def flux_from_current(kind, mp, i, gap):
    """``model.flux_from_current``: hoffmann2003 Phi = L(gap) I, peterson2006
    seed 002 Eq. (19)."""
    if kind == HOFFMANN:
        l_f, dl_f, y_f = mp[5], mp[6], mp[7]
        return (l_f - dl_f * (1.0 - math.exp(-gap / y_f))) * i
    k_a, k_b = mp[5], mp[6]
    lam = (2.0 * k_a * (0.5 * k_a * i * i / (k_b + gap) ** 2)) ** 0.5
    return lam if i >= 0.0 else -lam


# -- Python's min / max, NaN included ----------------------------------------------------

@njit(cache=True)
def _max(a, b):
    return b if b > a else a


@njit(cache=True)
def _min(a, b):
    return b if b < a else a


# -- EKF prediction (ekf.py ExtendedKalman.predict) ------------------------------------------

def ekf_params(ekf):
    """The parameter vector of the EKF kernels for an ``ExtendedKalman``."""
    kind, mp = model_params(ekf.model)   # models of 4 states (y, v, both fluxes)
    from emv_controller.ekf import UNSEATED_V, UNSEAT
    m, noise, pn = ekf.model, ekf.noise, ekf.process
    s = m.seated_state(1, 0.0)   # substeps as ekf.py's predict: a constant rate for these models
    n_sub = min(max(math.ceil(ekf.sample_time * m.stiffness_rate(s) / ekf.rate_step), 1),
                ekf.max_substeps)
    head = [ekf.n, -1 if ekf._i_force is None else ekf._i_force,
            -1 if ekf._i_rho is None else ekf._i_rho, n_sub, ekf.sample_time,
            ekf._coil_scale, ekf.resistance, noise.position_open, noise.position_closed,
            noise.current, noise.flux, float(noise.use_flux), pn.voltage, pn.resistance_noise,
            pn.force, pn.force_rate, pn.force_slope, pn.resistance_rate, UNSEAT,
            UNSEATED_V ** 2, kind]
    assert len(head) == _MODEL
    return np.concatenate([np.array(head, dtype=float), mp])


@njit(cache=True)
def _geo(ep, y):
    return _geometry(int(ep[_KIND]), ep[_MODEL:], y)


@njit(cache=True)
def _rhs_at(ep, geo, s, u, seated):
    """ekf.py ``_rhs`` with ``u = (u_l, u_u, force, rho)`` and ``geo`` of
    ``s[0]``; ``seated``: position and velocity held (ekf.py's ``seated``)."""
    u_l, u_u, d, rho = u
    kind, mp = int(ep[_KIND]), ep[_MODEL:]
    if rho:
        i_l, i_u = _currents(kind, mp, geo, s)
        u_l -= rho * ep[_R] * i_l
        u_u -= rho * ep[_R] * i_u
    f = _derivatives(kind, mp, geo, s, u_l, u_u, d)
    if seated:
        return (0.0, 0.0, f[2], f[3])
    return f


@njit(cache=True)
def _rhs(ep, s, u, seated):
    return _rhs_at(ep, _geo(ep, s[0]), s, u, seated)


@njit(cache=True)
def _step(s, h, k):
    return (s[0] + h * k[0], s[1] + h * k[1], s[2] + h * k[2], s[3] + h * k[3])


@njit(cache=True)
def _lerp(a, b, w):
    return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]),
            a[2] + w * (b[2] - a[2]), a[3] + w * (b[3] - a[3]))


@njit(cache=True)
def _rk4(ep, s, h, u, seated):
    """emv_plant.simulator.rk4_step; on a seat the position stays (its rate is
    0), so the gap terms of the first stage serve all four."""
    geo = _geo(ep, s[0])
    k1 = _rhs_at(ep, geo, s, u, seated)
    h2 = 0.5 * h
    s2 = _step(s, h2, k1)
    k2 = _rhs_at(ep, geo if seated else _geo(ep, s2[0]), s2, u, seated)
    s3 = _step(s, h2, k2)
    k3 = _rhs_at(ep, geo if seated else _geo(ep, s3[0]), s3, u, seated)
    s4 = _step(s, h, k3)
    k4 = _rhs_at(ep, geo if seated else _geo(ep, s4[0]), s4, u, seated)
    h6 = h / 6.0
    return (s[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            s[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            s[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            s[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]))


@njit(cache=True)
def _integrate(ep, s, h, n_sub, u, seated):
    for _ in range(n_sub):
        s = _rk4(ep, s, h, u, seated)
    return s


@njit(cache=True)
def _seated_sample(ep, seat, s, t, n_sub, u):
    """ekf.py ``_seated_sample``; returns the state and the seat after it."""
    s1 = _integrate(ep, s, t / n_sub, n_sub, u, True)
    pull1 = -seat * _rhs(ep, s1, u, False)[1]
    if pull1 <= 0.0:
        return s1, seat
    pull0 = -seat * _rhs(ep, s, u, False)[1]
    w = 0.0 if pull0 >= 0.0 else pull0 / (pull0 - pull1)
    rest = (1.0 - w) * t
    return _integrate(ep, _lerp(s, s1, w), rest / n_sub, n_sub, u, False), 0


@njit(cache=True)
def _free_sample(ep, s, h, n_sub, u):
    """ekf.py ``_free_sample`` up to a seat crossed inside a substep; returns
    the state, the seat and the time left for :func:`_seated_sample` (in one
    substep).  Split from it so that the kernel holds one copy of the seated
    sample (it halves the compile time)."""
    ys = ep[_MODEL]
    for k in range(n_sub):
        s1 = _rk4(ep, s, h, u, False)
        side = 1 if s1[0] >= ys else -1 if s1[0] <= -ys else 0
        if side:
            w = (side * ys - s[0]) / (s1[0] - s[0]) if s1[0] != s[0] else 0.0
            hit = _lerp(s, s1, w)
            return (side * ys, 0.0, hit[2], hit[3]), side, (n_sub - k - w) * h
        s = s1
    return s, 0, 0.0


@njit(cache=True)
def _bump(s, j, h):
    """``s`` with ``h`` added to component ``j``."""
    return (s[0] + h if j == 0 else s[0], s[1] + h if j == 1 else s[1],
            s[2] + h if j == 2 else s[2], s[3] + h if j == 3 else s[3])


@njit(cache=True)
def _taylor2(jac, h):
    """ekf.py ``_taylor2``: I + J h + (J h)^2 / 2, the square in the mechanical rows."""
    n = jac.shape[0]
    f = jac * h
    for i in range(n):
        f[i, i] += 1.0
    half = 0.5 * h * h
    for c in range(n):
        acc = 0.0
        for k in range(n):
            acc += jac[1, k] * jac[k, c]
        f[0, c] = f[0, c] + half * jac[1, c]
        f[1, c] = f[1, c] + half * acc
    return f


@njit(cache=True)
def _matmul(a, b):
    """ekf.py ``_matmul``: A B, rows of A that are zero stay zero."""
    n, m = a.shape[0], b.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        if not np.any(a[i] != 0.0):
            continue
        for c in range(m):
            acc = 0.0
            for k in range(b.shape[0]):
                acc += a[i, k] * b[k, c]
            out[i, c] = acc
    return out


@njit(cache=True)
def _predict_covariance(f, p, q):
    """estimation.py ``predict_covariance``: F P F' + Q, ``p`` symmetric."""
    n = f.shape[0]
    fp = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += f[i, k] * p[j, k]
            fp[i, j] = acc
    out = q.copy()
    for i in range(n):
        for j in range(i, n):
            acc = 0.0
            for k in range(n):
                acc += fp[i, k] * f[j, k]
            v = acc + out[i, j]
            out[i, j] = v
            out[j, i] = v
    return out


@njit(cache=True)
def _add_outer(q, g):
    """Q += g g' over the nonzero entries of ``g`` (ekf.py's ``nz`` loop)."""
    n = g.shape[0]
    for i in range(n):
        if g[i] != 0.0:
            for j in range(n):
                if g[j] != 0.0:
                    q[i, j] += g[i] * g[j]


@njit(cache=True)
def _transition(ep, s, u, h, n_sub, seated):
    """ekf.py ``_transition``: discrete transition F and process noise Q."""
    n, i_force, i_rho = int(ep[_N]), int(ep[_I_FORCE]), int(ep[_I_RHO])
    geo = _geo(ep, s[0])
    f0 = _rhs_at(ep, geo, s, u, False)
    jac = np.zeros((n, n))
    for j in range(4):
        step = _DY if j == 0 else _DV if j == 1 else _DC * _max(abs(s[j]), ep[_COIL_SCALE])
        sj = _bump(s, j, step)
        fj = _rhs_at(ep, _geo(ep, sj[0]) if j == 0 else geo, sj, u, False)
        for i in range(4):
            jac[i, j] = (fj[i] - f0[i]) / step
    du = _rhs_at(ep, geo, s, (u[0] + 1.0, u[1] + 1.0, u[2], u[3]), False)
    lower, upper = np.zeros(n), np.zeros(n)
    lower[2], upper[3] = du[2] - f0[2], du[3] - f0[3]
    inv_m = 1.0 / ep[_MODEL + 1]
    i_l, i_u = _currents(int(ep[_KIND]), ep[_MODEL:], geo, s)
    if i_force >= 0:
        jac[1, i_force] = inv_m
    if i_rho >= 0:
        r = ep[_R]
        for i in range(4):
            jac[i, i_rho] = -r * (i_l * lower[i] + i_u * upper[i])
    if seated:
        jac[0, :] = 0.0
        jac[1, :] = 0.0
    f1 = _taylor2(jac, h)
    f = f1
    for _ in range(n_sub - 1):
        f = _matmul(f1, f)
    t = ep[_T]
    rel = ep[_P_RES_NOISE] * ep[_R]
    half = 0.5 * t * t
    q = np.zeros((n, n))
    g = np.zeros(n)
    g[0], g[1] = half * ep[_P_FORCE] * inv_m, t * ep[_P_FORCE] * inv_m
    _add_outer(q, g)
    for c in range(2):
        col, cur = (lower, i_l) if c == 0 else (upper, i_u)
        sigma = math.hypot(ep[_P_VOLTAGE], rel * cur)
        for i in range(n):
            g[i] = t * sigma * col[i]
        acc = 0.0
        for k in range(n):
            acc += jac[1, k] * col[k]
        g[1] = half * sigma * acc
        _add_outer(q, g)
    if i_force >= 0:
        rate = math.hypot(ep[_P_FORCE_RATE], ep[_P_FORCE_SLOPE] * s[1])
        q[i_force, i_force] += (rate * t) ** 2
    if i_rho >= 0:
        q[i_rho, i_rho] += (ep[_P_RES_RATE] * t) ** 2
    return f, q


@njit(cache=True)
def _pin(p):
    """ekf.py ``_pin``: position and velocity exactly known, uncorrelated."""
    p[0, :] = 0.0
    p[1, :] = 0.0
    p[:, 0] = 0.0
    p[:, 1] = 0.0


@njit('int64(float64[::1], float64[:, ::1], int64, float64, float64, float64[::1])', cache=True)
def ekf_predict(x, p, seat, u_l, u_u, ep):
    """ExtendedKalman.predict on state ``x`` and covariance ``p`` (in place);
    returns the seat after the sample."""
    i_force, i_rho = int(ep[_I_FORCE]), int(ep[_I_RHO])
    u = (u_l, u_u, x[i_force] if i_force >= 0 else 0.0, x[i_rho] if i_rho >= 0 else 0.0)
    s = (x[0], x[1], x[2], x[3])
    t, n_sub = ep[_T], int(ep[_N_SUB])
    h = t / n_sub
    was_seated = seat
    s1, t_seat, n_seat = s, t, n_sub
    if not seat:
        s1, seat, t_seat = _free_sample(ep, s, h, n_sub, u)
        n_seat = 1
    if seat:
        s1, seat = _seated_sample(ep, seat, s1, t_seat, n_seat, u)
    f, q = _transition(ep, s, u, h, n_sub, was_seated != 0 and seat != 0)
    p[:, :] = _predict_covariance(f, p, q)
    x[0], x[1], x[2], x[3] = s1
    if seat:
        _pin(p)
    return seat


# -- EKF correction (ExtendedKalman.correct) ---------------------------------------------

@njit(cache=True)
def _outputs(ep, geo, s):
    """ekf.py ``_outputs``: predicted ``(i_l, i_u, phi_l, phi_u)`` (flux-state
    models), ``geo`` of ``s[0]``."""
    i_l, i_u = _currents(int(ep[_KIND]), ep[_MODEL:], geo, s)
    if not ep[_USE_FLUX]:
        return (i_l, i_u, 0.0, 0.0)
    return (i_l, i_u, s[2], s[3])


@njit(cache=True)
def _position_sigma(ep, y):
    """estimation.py ``position_sigma``."""
    ys = ep[_MODEL]
    w = _min(_max((y + ys) / (2.0 * ys), 0.0), 1.0)
    return ep[_POS_OPEN] + w * (ep[_POS_CLOSED] - ep[_POS_OPEN])


@njit(cache=True)
def _scalar_update(x, p, hj, hv, nnz, innovation, r, ph):
    """estimation.py ``scalar_update`` in place, the row's nonzero entries
    ``hv[:nnz]`` at columns ``hj[:nnz]``; ``ph`` scratch of the state's size."""
    n = x.shape[0]
    for i in range(n):
        ph[i] = p[i, hj[0]] * hv[0]
    for c in range(1, nnz):
        for i in range(n):
            ph[i] = ph[i] + p[i, hj[c]] * hv[c]
    s = 0.0
    for c in range(nnz):
        s += ph[hj[c]] * hv[c]
    s = s + r
    for i in range(n):
        ki = ph[i] / s
        x[i] = x[i] + ki * innovation
        for j in range(n):
            p[i, j] = p[i, j] - ki * ph[j]


@njit(cache=True)
def _left_seat(ep, x, p, seat, y, i, out0):
    """ekf.py ``_left_seat`` (``i``: the held coil's current reading)."""
    k = 0 if seat < 0 else 1
    off_current = math.isfinite(i) and i - out0[k] > ep[_UNSEAT] * ep[_CURRENT]
    sig = _position_sigma(ep, x[0])
    off_position = math.isfinite(y) and abs(y - x[0]) > ep[_UNSEAT] * sig
    if not (off_current or off_position):
        return False
    p[0, 0], p[1, 1] = sig * sig, ep[_UNSEATED_V2]
    return True


@njit(cache=True)
def _clip_to_stroke(x, p, seat, ys):
    """ekf.py ``_clip_to_stroke``; returns the seat."""
    if seat or -ys < x[0] < ys:
        return seat
    side = 1 if x[0] > 0.0 else -1
    x[0] = side * ys
    if x[1] * side >= 0.0:
        x[1] = 0.0
        seat = side
        _pin(p)
    return seat


@njit('int64(float64[::1], float64[:, ::1], float64[::1], float64[:, ::1], int64, '
      'float64, float64, float64, float64, float64, float64[::1])', cache=True)
def ekf_correct(x, p, x_out, p_out, seat, y, i_l, i_u, phi_l, phi_u, ep):
    """ExtendedKalman.correct on state ``x`` and covariance ``p`` (in place) by
    the readings of one sample, copied to ``x_out``, ``p_out``; returns the seat."""
    s = (x[0], x[1], x[2], x[3])
    geo = _geo(ep, s[0])
    out0 = _outputs(ep, geo, s)
    # measurement Jacobian, columns of every model state but the velocity
    jac = np.zeros((4, 4))
    for j in (0, 2, 3):
        h = _DY if j == 0 else _DC * _max(abs(s[j]), ep[_COIL_SCALE])
        sj = _bump(s, j, h)
        oj = _outputs(ep, _geo(ep, sj[0]) if j == 0 else geo, sj)
        for k in range(4):
            jac[k, j] = (oj[k] - out0[k]) / h
    r_i, r_f = ep[_CURRENT] * ep[_CURRENT], ep[_FLUX] * ep[_FLUX]
    z = (i_l, i_u, phi_l, phi_u)
    if seat and _left_seat(ep, x, p, seat, y, i_l if seat < 0 else i_u, out0):
        seat = 0
    x0 = x.copy()
    hj, hv, ph = np.empty(3, np.int64), np.empty(3), np.empty(x.shape[0])
    if not seat and math.isfinite(y):
        sig = _position_sigma(ep, x[0])
        hj[0], hv[0] = 0, 1.0
        _scalar_update(x, p, hj, hv, 1, y - x[0], sig * sig, ph)
    for k in range(4 if ep[_USE_FLUX] else 2):
        if not math.isfinite(z[k]):
            continue
        nnz = 0
        acc = 0.0
        for j in (0, 2, 3):
            if jac[k, j] != 0.0:
                hj[nnz], hv[nnz] = j, jac[k, j]
                acc += jac[k, j] * (x[j] - x0[j])
                nnz += 1
        _scalar_update(x, p, hj, hv, nnz, z[k] - out0[k] - acc, r_i if k < 2 else r_f, ph)
    seat = _clip_to_stroke(x, p, seat, ep[_MODEL])
    x_out[:] = x
    p_out[:, :] = p
    return seat
