"""Numba-compiled sample of the plant: ``Simulator(..., compiled=True)``.

Hand-written because no library does compiled fixed-step RK4 for these
models: the kernel must reproduce :mod:`emv_plant.simulator`'s substeps and
seat checks bit for bit, which no ODE library's solver does (and
``solve_ivp`` costs about a millisecond per call).

What is compiled: one whole sample, i.e. the substep count from the model's
stiffness rate, the RK4 substeps of the free-flight or the seated equations
(with the gas force), and the seat events inside them as
``Simulator._advance`` handles them: a seated armature pulled away, an
impact (restitution, rebounds), each instant found by the simulator's
bisection (``simulator.event_time``) on the restarted RK4 step.  :func:`_sample`
reports whether it did the sample; otherwise (a substep overflows, the
substep count exceeds the cap or the rate outgrows the substep at the end,
an event the Python path would refuse, more than ``_MAX_CONTACTS`` impacts)
the simulator redoes the sample from its start in Python exactly as without
kernels (Radau for the stiff ones).  A seat event in Python took 280-430 us
of a 50-100 us sample in the fake device.  All models of
:data:`emv_plant.models.MODELS` are covered: ``hoffmann2003`` (and
``_printed``), ``peterson2006`` and ``chung2007`` with and without
``eddy_currents`` (its stiff samples, e.g. a saturated coil on the seat, are
always Python's Radau).

Equality: each ``_*_rhs`` and ``_chung_rate`` below repeats its model's
``derivatives`` / ``stiffness_rate``, and :func:`_event_time` the
simulator's ``event_time``, with the same operations in the same order
(``min`` / ``max`` spelled out with Python's NaN semantics).  numba
compiles without fast-math (IEEE rounding, no fused multiply-add) and calls
the same libm ``exp``, so a compiled sample equals the Python one to the bit;
tests/test_plant_kernels.py holds whole valve events equal.  The model's
parameters are read every sample, as the Python path does
(:class:`emv_plant.plant.Plant` warms the coil by setting its resistance).
"""

import math

import numpy as np
from numba import njit, types

from emv_plant.models import Chung2007, Hoffmann2003, Hoffmann2003Printed, Peterson2006
from emv_plant.models.chung2007 import MAX_EXPONENT

__all__ = ['SampleKernel']

# mirrors of emv_plant.simulator's constants (numba's cache does not notice a change
# in another module's globals; tests/test_plant_kernels.py holds them equal)
_MAX_SUBSTEPS = 32
_RK4_STABLE = 2.5
_MAX_EVENTS = 1000
_XTOL = 1e-16
_RTOL = 4.0 * 2.220446049250313e-16 + 1e-18
_MAX_HALVINGS = 200

_HOFFMANN, _PETERSON, _CHUNG = 0, 1, 2


def _hoffmann_parameters(m):
    return m.y_seat, m.l_f, m.dl_f, m.y_f, m.force_divisor, m.mass, m.stiffness, m.damping, \
        m.resistance


def _peterson_parameters(m):
    return m.y_seat, m.k_a, m.k_s, m.b, m.mass, m.r, m.k_b


def _chung_parameters(m):
    return m.y_seat, m.lambda_s, m.c1, m.c2, m.c3, m.k_s, m.b, m.r_c, m.mass, m.l_0, m.r_e, \
        m.l_e


#: model class -> (kernel model id, its parameters; y_seat first; the kernel's
#: vector appends 1 / fastest_time_constant)
_MODELS = {Hoffmann2003: (_HOFFMANN, _hoffmann_parameters),
           Hoffmann2003Printed: (_HOFFMANN, _hoffmann_parameters),
           Peterson2006: (_PETERSON, _peterson_parameters),
           Chung2007: (_CHUNG, _chung_parameters)}


@njit(cache=True)
def _hoffmann_rhs(p, s, u_l, u_u, f_ext, out):
    """Hoffmann2003.derivatives."""
    y_seat, l_f, dl_f, y_f, force_divisor, mass, stiffness, damping, resistance = (
        p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8])
    y, v, phi_l, phi_u = s[0], s[1], s[2], s[3]
    g_l = y + y_seat
    g_u = y_seat - y
    e_l = math.exp(-g_l / y_f)
    e_u = math.exp(-g_u / y_f)
    den_l = l_f - dl_f * (1.0 - e_l)
    den_u = l_f - dl_f * (1.0 - e_u)
    k = dl_f / (2.0 * y_f * force_divisor)
    f_l = -k * phi_l * phi_l * e_l / (den_l * den_l)
    f_u = k * phi_u * phi_u * e_u / (den_u * den_u)
    m = mass
    out[0] = v
    out[1] = (-stiffness * y - damping * v + f_l + f_u + f_ext) / m
    out[2] = u_l - resistance * phi_l / den_l
    out[3] = u_u - resistance * phi_u / den_u


@njit(cache=True)
def _peterson_rhs(p, s, u_l, u_u, f_ext, out):
    """Peterson2006.derivatives."""
    y_seat, ka, k_s, b, mass, r, k_b = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    y, v, lam_l, lam_u = s[0], s[1], s[2], s[3]
    f_mag = (lam_u * lam_u - lam_l * lam_l) / (2.0 * ka)
    c = r / ka
    out[0] = v
    out[1] = (f_mag - k_s * y - b * v + f_ext) / mass
    out[2] = u_l - c * lam_l * (k_b + y_seat + y)
    out[3] = u_u - c * lam_u * (k_b + y_seat - y)


@njit(cache=True)
def _chung_coil(p, i, gap, gap_rate, e_volts):
    """Chung2007._coil without the flux: (force, di/dt)."""
    y_seat, lambda_s, c1, c2, c3, l_0 = p[0], p[1], p[2], p[3], p[4], p[9]
    d = gap + c2 - y_seat
    f = 2.0 * c1 / d + c3
    df_dgap = -2.0 * c1 / (d * d)
    a = abs(i) * f
    unsat = math.exp(-(MAX_EXPONENT if MAX_EXPONENT < a else a))
    sat = lambda_s * unsat
    force = lambda_s * (-df_dgap) / (f * f) * (1.0 - (1.0 + a) * unsat)
    di = (e_volts - sat * i * df_dgap * gap_rate) / (sat * f + l_0)
    return force, di


@njit(cache=True)
def _chung_rhs(p, s, u_l, u_u, f_ext, out):
    """Chung2007.derivatives; eddy currents when the state has six components."""
    y_seat, k_s, b, r_c, mass, r_e, l_e = p[0], p[5], p[6], p[7], p[8], p[10], p[11]
    eddy = len(s) == 6
    y, v, i_l, i_u = s[0], s[1], s[2], s[3]
    if eddy:
        ie_l, ie_u = s[4], s[5]
    else:
        ie_l = ie_u = 0.0
    e_l = u_l - r_c * (i_l + ie_l)
    e_u = u_u - r_c * (i_u + ie_u)
    f_l, di_l = _chung_coil(p, i_l, y_seat + y, v, e_l)
    f_u, di_u = _chung_coil(p, i_u, y_seat - y, -v, e_u)
    out[0] = v
    out[1] = (f_u - f_l - k_s * y - b * v + f_ext) / mass
    out[2] = di_l
    out[3] = di_u
    if eddy:
        out[4] = (e_l - r_e * ie_l) / l_e
        out[5] = (e_u - r_e * ie_u) / l_e


@njit(cache=True)
def _chung_rate(p, s):
    """Chung2007.stiffness_rate."""
    y_seat, lambda_s, c1, c2, c3, r_c, l_0 = p[0], p[1], p[2], p[3], p[4], p[7], p[9]
    rate = p[-1]
    v = abs(s[1])
    for k in range(2):
        i = s[2 + k]
        gap = s[0] + y_seat if k == 0 else y_seat - s[0]
        d = gap + c2 - y_seat
        f = 2.0 * c1 / d + c3
        a = abs(i) * f
        unsat = math.exp(-(MAX_EXPONENT if MAX_EXPONENT < a else a))
        r = r_c / (lambda_s * f * unsat + l_0) + v * 2.0 * c1 / (d * d * f)
        rate = r if r > rate else rate
    return rate


@njit(cache=True)
def _rhs(model, p, s, u_l, u_u, f_ext, out):
    if model == _HOFFMANN:
        _hoffmann_rhs(p, s, u_l, u_u, f_ext, out)
    elif model == _PETERSON:
        _peterson_rhs(p, s, u_l, u_u, f_ext, out)
    else:
        _chung_rhs(p, s, u_l, u_u, f_ext, out)


@njit(cache=True)
def _rate(model, p, s):
    """ActuatorModel.stiffness_rate: 1 / fastest_time_constant unless the model
    overrides it."""
    if model == _CHUNG:
        return _chung_rate(p, s)
    return p[-1]


@njit(cache=True)
def _derivatives(model, p, s, u_l, u_u, opening, gas_peak, seated, out):
    """Simulator._free_rhs (``seated``: _seated_rhs) into ``out``."""
    y_seat = p[0]
    f_ext = gas_peak * (s[0] + y_seat) / (2.0 * y_seat) if opening else 0.0
    _rhs(model, p, s, u_l, u_u, f_ext, out)
    if seated:
        out[0] = 0.0
        out[1] = 0.0


@njit(cache=True)
def _rk4_substep(model, p, s, u_l, u_u, opening, gas_peak, seated, h, w):
    """simulator.rk4_step of the free or seated equations, in place on ``s``
    (``w``: 5 scratch rows)."""
    k1, k2, k3, k4, x = w[0], w[1], w[2], w[3], w[4]
    n = len(s)
    h2 = 0.5 * h
    _derivatives(model, p, s, u_l, u_u, opening, gas_peak, seated, k1)
    for j in range(n):
        x[j] = s[j] + h2 * k1[j]
    _derivatives(model, p, x, u_l, u_u, opening, gas_peak, seated, k2)
    for j in range(n):
        x[j] = s[j] + h2 * k2[j]
    _derivatives(model, p, x, u_l, u_u, opening, gas_peak, seated, k3)
    for j in range(n):
        x[j] = s[j] + h * k3[j]
    _derivatives(model, p, x, u_l, u_u, opening, gas_peak, seated, k4)
    h6 = h / 6.0
    for j in range(n):
        s[j] = s[j] + h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])


# seat events: the event functions the root finder solves, and the most
# impacts one compiled sample records (more go to the Python path)
_DEPARTURE, _APEX, _CROSSING = 0, 1, 2
_MAX_CONTACTS = 16


@njit(cache=True)
def _finite(s):
    for v in s:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def _restarted(model, p, s0, u_l, u_u, opening, gas_peak, seated, tau, w, x):
    """The substep's interpolant (simulator.rk4_step from ``s0`` over ``tau``) into ``x``."""
    for j in range(len(s0)):
        x[j] = s0[j]
    _rk4_substep(model, p, x, u_l, u_u, opening, gas_peak, seated, tau, w)


@njit(cache=True)
def _event_value(tau, mode, model, p, s0, u_l, u_u, opening, gas_peak, seat, side, w, x):
    """At ``tau`` into the substep from ``s0``: the pull away from seat ``seat``
    (Simulator._pull_away), the velocity (the apex of a rebound) or the
    distance past seat ``side``."""
    _restarted(model, p, s0, u_l, u_u, opening, gas_peak, mode == _DEPARTURE, tau, w, x)
    if mode == _DEPARTURE:
        _derivatives(model, p, x, u_l, u_u, opening, gas_peak, False, w[0])
        return -seat * w[0][1]
    if mode == _APEX:
        return x[1]
    return x[0] - side * p[0]


@njit(cache=True)
def _event_time(mode, model, p, s0, u_l, u_u, opening, gas_peak, seat, side, lo, hi, w, x):
    """simulator.event_time of :func:`_event_value`, the same steps.  A mirror,
    not that function compiled: a compiled function passed as an argument
    whose body calls other compiled functions keeps numba from caching the
    caller (numba/numba#6972), and this kernel must load from the cache."""
    f_lo = _event_value(lo, mode, model, p, s0, u_l, u_u, opening, gas_peak, seat, side, w, x)
    f_hi = _event_value(hi, mode, model, p, s0, u_l, u_u, opening, gas_peak, seat, side, w, x)
    if not (math.isfinite(f_lo) and math.isfinite(f_hi)) or f_lo * f_hi > 0.0:
        return math.nan
    if f_lo == 0.0:
        return lo
    if f_hi == 0.0:
        return hi
    for _ in range(_MAX_HALVINGS):
        if hi - lo < _XTOL + _RTOL * max(abs(lo), abs(hi)):
            return lo if abs(f_lo) < abs(f_hi) else hi
        mid = lo + 0.5 * (hi - lo)
        f_mid = _event_value(mid, mode, model, p, s0, u_l, u_u, opening, gas_peak, seat, side,
                             w, x)
        if not math.isfinite(f_mid):
            return math.nan
        if f_mid == 0.0:
            return mid
        if (f_mid < 0.0) == (f_lo < 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi, f_hi = mid, f_mid
    return math.nan


@njit(cache=True)
def _substep(model, p, s, u_l, u_u, gas_peak, t, h, flags, contacts, restitution,
             min_bounce, w, s0, x):
    """Simulator._advance with RK4 segments: advance ``s`` over ``h`` from time
    ``t`` through the seat events inside.  ``flags`` holds seat, opening and
    the impacts recorded in ``contacts``.  False: Python must redo the sample
    (a step overflowed, an event it would refuse, too many impacts)."""
    n = len(s)
    y_seat = p[0]
    for _ in range(_MAX_EVENTS):
        if h <= 0.0:
            return True
        seat, opening = flags[0], flags[1] != 0
        for j in range(n):
            s0[j] = s[j]
        _rk4_substep(model, p, s, u_l, u_u, opening, gas_peak, seat != 0, h, w)
        if not _finite(s):
            return False
        if seat != 0:
            _derivatives(model, p, s, u_l, u_u, opening, gas_peak, False, w[0])
            if -seat * w[0][1] <= 0.0:
                return True
            tau = 0.0
            _derivatives(model, p, s0, u_l, u_u, opening, gas_peak, False, w[0])
            if -seat * w[0][1] <= 0.0:
                tau = _event_time(_DEPARTURE, model, p, s0, u_l, u_u, opening, gas_peak, seat,
                                  0, 0.0, h, w, x)
                if not math.isfinite(tau):
                    return False
                _restarted(model, p, s0, u_l, u_u, opening, gas_peak, True, tau, w, s)
            else:
                for j in range(n):
                    s[j] = s0[j]
            if seat > 0:
                flags[1] = 1
            flags[0] = 0
        else:
            side = 1 if s[0] >= y_seat else (-1 if s[0] <= -y_seat else 0)
            if side == 0:
                return True
            if s0[0] == side * y_seat and s0[1] == 0.0:
                # a hop shorter than a substep: it stays (as the Python path)
                flags[0], flags[1] = side, 0
                _restarted(model, p, s0, u_l, u_u, False, gas_peak, True, h, w, s)
                return _finite(s)
            lo = 0.0
            if s0[0] == side * y_seat:      # rebounded: the impact follows the apex
                lo = _event_time(_APEX, model, p, s0, u_l, u_u, opening, gas_peak, 0, side,
                                 0.0, h, w, x)
                if not math.isfinite(lo):
                    return False
            tau = _event_time(_CROSSING, model, p, s0, u_l, u_u, opening, gas_peak, 0, side,
                              lo, h, w, x)
            if not math.isfinite(tau) or flags[2] == _MAX_CONTACTS:
                return False
            _restarted(model, p, s0, u_l, u_u, opening, gas_peak, False, tau, w, s)
            k = flags[2]
            contacts[k, 0], contacts[k, 1], contacts[k, 2] = t + tau, s[1], side
            flags[2] = k + 1
            s[0] = side * y_seat
            v_out = -restitution * s[1]
            if abs(v_out) > min_bounce:
                s[1] = v_out
            else:
                s[1] = 0.0
                flags[0], flags[1] = side, 0
        t += tau
        h -= tau
    return False


_SIGNATURES = [types.UniTuple(types.int64, 4)(
    types.int64, types.float64[::1], types.UniTuple(types.float64, n), types.float64[::1],
    types.float64, types.float64, types.boolean, types.float64, types.int64, types.float64,
    types.float64, types.float64, types.float64, types.float64, types.float64[:, ::1])
    for n in (4, 6)]


@njit(_SIGNATURES, cache=True)
def _sample(model, p, state, out, u_l, u_u, opening, gas_peak, seat, t0, sample_time,
            rate_step, restitution, min_bounce, contacts):
    """Simulator.step's explicit path, seat events included.

    Writes the end state into ``out`` and the impacts into ``contacts``;
    returns ``(substeps taken, seat, opening, impacts)`` after the sample, or
    0 substeps if the sample must be done by the Python path (a stiff sample
    for Radau, or one it would raise on; ``out`` is then garbage).
    """
    n = len(state)
    s = out
    for j in range(n):
        s[j] = state[j]
    x = sample_time * _rate(model, p, s) / rate_step
    if not x <= _MAX_SUBSTEPS:       # also NaN / inf: Python handles (or raises)
        return 0, seat, 0, 0
    n_sub = max(math.ceil(x), 1)
    h = sample_time / n_sub
    flags = np.empty(3, dtype=np.int64)       # seat, opening, impacts
    flags[0], flags[1], flags[2] = seat, opening, 0
    w = np.empty((5, n))
    s0, xs = np.empty(n), np.empty(n)
    for k in range(n_sub):
        if not _substep(model, p, s, u_l, u_u, gas_peak, t0 + k * h, h, flags, contacts,
                        restitution, min_bounce, w, s0, xs):
            return 0, seat, 0, 0
    if not _rate(model, p, s) * h < _RK4_STABLE:
        return 0, seat, 0, 0
    return n_sub, flags[0], flags[1], flags[2]


class SampleKernel:
    """The compiled sample for one simulator's model (raises ``ValueError`` for
    a model class without a kernel)."""

    def __init__(self, model):
        try:
            self._id, self._spec = _MODELS[type(model)]
        except KeyError:
            raise ValueError(f'no compiled kernel for {type(model).__name__}; '
                             f"allowed: {', '.join(c.__name__ for c in _MODELS)}") from None
        self._params = self._parameters(model)
        self._p = np.array(self._params, dtype=np.float64)
        self._out = np.empty(len(model.state_names))
        self._contacts = np.empty((_MAX_CONTACTS, 3))    # t, v, seat of each impact
        # warm-up (loads the signatures' machine code, any later call is a sample's)
        _sample(self._id, self._p, tuple(model.seated_state(1, 0.0)), self._out, 0.0, 0.0,
                False, 0.0, 1, 0.0, 1.0e-4, 0.1, 0.0, 1.0e-3, self._contacts)

    def _parameters(self, model):
        return self._spec(model) + (1.0 / model.fastest_time_constant,)

    def step(self, sim, u_l, u_u):
        """Advance ``sim`` one sample unless it needs the Python path (see the
        module docstring).

        Returns ``(substeps taken, impacts as (t, v, seat) tuples)`` with
        ``sim``'s state, seat and opening updated; 0 substeps leave ``sim``
        untouched for the Python path.
        """
        params = self._parameters(sim.model)
        if params != self._params:
            self._params = params
            self._p[:] = params
        n_sub, seat, opening, impacts = _sample(
            self._id, self._p, tuple(sim.state), self._out, u_l, u_u, sim.opening,
            sim.gas_force_peak, sim.seat, sim.n * sim.sample_time, sim.sample_time,
            sim.rate_step, sim.restitution, sim.min_bounce_velocity, self._contacts)
        if not n_sub:
            return 0, ()
        sim.state = self._out.tolist()
        sim.seat, sim.opening = seat, opening != 0
        if not impacts:
            return n_sub, ()
        return n_sub, [(t, v, int(side)) for t, v, side in self._contacts[:impacts].tolist()]
