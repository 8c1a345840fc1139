"""Numba-compiled sample of the plant: ``Simulator(..., compiled=True)``.

Hand-written because no library does compiled fixed-step RK4 for these
models: the kernel must reproduce :mod:`emv_plant.simulator`'s substeps and
seat checks bit for bit, which no ODE library's solver does (and
``solve_ivp`` costs about a millisecond per call).

What is compiled: one whole sample in the common case, i.e. the substep
count from the model's stiffness rate, the RK4 substeps of the free-flight or
the seated equations (with the gas force), and the checks the Python path
makes after each substep.  :func:`_sample` reports whether that sample holds
no event; otherwise (the armature reaches a seat, a seated armature is pulled
away, a substep overflows, the substep count exceeds the cap or the rate
outgrows the substep at the end) the simulator discards it and redoes the
sample from its start in Python exactly as without kernels (root finding,
restitution, Radau).  All models of :data:`emv_plant.models.MODELS` are
covered: ``hoffmann2003`` (and ``_printed``), ``peterson2006`` and
``chung2007`` with and without ``eddy_currents`` (its stiff samples, e.g. a
saturated coil on the seat, are always Python's Radau).

Equality: each ``_*_rhs`` and ``_chung_rate`` below repeats its model's
``derivatives`` / ``stiffness_rate`` with the same operations in the same
order (``min`` / ``max`` spelled out with Python's NaN semantics).  numba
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

# mirrors of emv_plant.simulator's constants (it imports this module, not vice versa)
_MAX_SUBSTEPS = 32
_RK4_STABLE = 2.5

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


_SIGNATURES = [types.int64(types.int64, types.float64[::1], types.UniTuple(types.float64, n), types.float64[::1],
                           types.float64, types.float64, types.boolean, types.float64,
                           types.int64, types.float64, types.float64)
               for n in (4, 6)]


@njit(_SIGNATURES, cache=True)
def _sample(model, p, state, out, u_l, u_u, opening, gas_peak, seat, sample_time,
            rate_step):
    """Simulator.step's explicit path for a sample without seat events.

    Writes the end state into ``out`` and returns the substeps taken, or 0
    if the sample must be done by the Python path (``out`` is then garbage).
    """
    n = len(state)
    s = out
    for j in range(n):
        s[j] = state[j]
    x = sample_time * _rate(model, p, s) / rate_step
    if not x <= _MAX_SUBSTEPS:       # also NaN / inf: Python handles (or raises)
        return 0
    n_sub = max(math.ceil(x), 1)
    h = sample_time / n_sub
    y_seat = p[0]
    w = np.empty((5, n))
    for _ in range(n_sub):
        _rk4_substep(model, p, s, u_l, u_u, opening, gas_peak, seat != 0, h, w)
        for j in range(n):
            if not math.isfinite(s[j]):
                return 0
        if seat != 0:
            _derivatives(model, p, s, u_l, u_u, opening, gas_peak, False, w[0])
            if not -seat * w[0][1] <= 0.0:   # pulled away from the seat
                return 0
        elif s[0] >= y_seat or s[0] <= -y_seat:
            return 0
    if not _rate(model, p, s) * h < _RK4_STABLE:
        return 0
    return n_sub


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
        # warm-up (loads the signatures' machine code, any later call is a sample's)
        _sample(self._id, self._p, tuple(model.seated_state(1, 0.0)), self._out, 0.0, 0.0,
                False, 0.0, 1, 1.0e-4, 0.1)

    def _parameters(self, model):
        return self._spec(model) + (1.0 / model.fastest_time_constant,)

    def step(self, sim, u_l, u_u):
        """Advance ``sim`` one sample if the sample holds no seat event.

        Returns the substeps taken, with ``sim.state`` updated; 0 leaves
        ``sim`` untouched for the Python path.
        """
        params = self._parameters(sim.model)
        if params != self._params:
            self._params = params
            self._p[:] = params
        n_sub = _sample(self._id, self._p, tuple(sim.state), self._out, u_l, u_u, sim.opening,
                        sim.gas_force_peak, sim.seat, sim.sample_time, sim.rate_step)
        if n_sub:
            sim.state = self._out.tolist()
        return n_sub
