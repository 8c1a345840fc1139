"""Sampled simulation of an actuator model with seat contact and gas force.

The simulator advances one sample period per :meth:`Simulator.step` under a
zero-order hold of the two coil voltages.  Inside a sample it takes fixed
classical Runge-Kutta (RK4) substeps in plain floats.  It is written by hand
rather than with ``scipy.integrate.solve_ivp`` because the plant steps once
per 0.1 ms sample on the testbench's hot path: ``solve_ivp`` costs about a
millisecond per call, a hand-unrolled RK4 step some microseconds.  The test
suite checks it against ``solve_ivp`` (DOP853, rtol 1e-12).

Seat contact (both seats): when a substep carries the armature past a seat,
the crossing instant is found inside that substep by bisection on the
RK4 solution restarted from the substep's beginning (so the impact time and
velocity have the integrator's accuracy, never a sample's rounding).  The
impact is plastic by default (``restitution`` = 0); with ``restitution`` e > 0
the armature rebounds with ``-e v`` until the rebound is slower than
``min_bounce_velocity``.  A seated armature keeps ``y``, ``v = 0`` while its
fluxes evolve, and leaves at the instant (again found by root finding) its
acceleration points away from the seat, i.e. when the magnetic force drops
below the spring (and gas) force.

Gas force (seed 000 Sec. VII): during an opening flight (from leaving the
upper seat until the armature is next seated) a force ``F_v`` acts on the
valve, ``gas_force_peak`` at the upper seat falling linearly to zero at the
lower seat.  Positive opposes opening.
"""

import math
from collections import namedtuple

from scipy.integrate import solve_ivp

from emv_common.schema import PLANT_TRUTH

__all__ = ['Contact', 'Simulator', 'event_time', 'rk4_step']

#: one impact on a seat: time (s), velocity (m/s, signed), seat (+1 upper, -1 lower)
Contact = namedtuple('Contact', 't v seat')

# RK4 is stable for h * rate < 2.78; 0.1 keeps the impact time within ~3e-8
# relative of a tight reference at 0.1 ms samples (tests/test_integration.py)
_DEFAULT_RATE_STEP = 0.1
_MAX_SUBSTEPS = 32
_RK4_STABLE = 2.5
# seat events (impacts, departures) one substep may hold before it is an error
_MAX_EVENTS = 1000
# tolerance of an event instant inside a substep (s, and relative: brentq's minimum)
_XTOL = 1e-16
_RTOL = 4.0 * 2.220446049250313e-16 + 1e-18
# halvings of an event's bracket before it is given up (the width reaches the
# tolerance within about 40 from a 0.1 ms substep)
_MAX_HALVINGS = 200


class _TooStiff(ArithmeticError):
    """An explicit step overflowed: the sample is redone implicitly."""


def rk4_step(f, s, h):
    """One classical Runge-Kutta step of ``ds/dt = f(s)`` from ``s`` over ``h``."""
    k1 = f(s)
    h2 = 0.5 * h
    k2 = f([a + h2 * b for a, b in zip(s, k1)])
    k3 = f([a + h2 * b for a, b in zip(s, k2)])
    k4 = f([a + h * b for a, b in zip(s, k3)])
    h6 = h / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]


def event_time(value, lo, hi):
    """The instant in ``[lo, hi]`` where ``value(t)`` changes sign, by bisection
    to a bracket narrower than ``_XTOL + _RTOL * |t|``: the end with the
    smaller value.  Raises ``FloatingPointError`` when the ends do not bracket
    a sign change or a value is not finite.

    Hand-written, not scipy's ``brentq``: the compiled plant
    (:mod:`emv_plant.kernels`) repeats it step for step, which numba cannot do
    with scipy, so that both paths agree to the bit.  Bisection because it is
    the simplest that meets the tolerance (about 40 values per event from a
    0.1 ms substep).
    """
    f_lo, f_hi = value(lo), value(hi)
    if not (math.isfinite(f_lo) and math.isfinite(f_hi)) or f_lo * f_hi > 0.0:
        raise FloatingPointError(f'a seat event in [{lo}, {hi}] s of a substep has no '
                                 f'finite sign change ({f_lo}, {f_hi})')
    if f_lo == 0.0:
        return lo
    if f_hi == 0.0:
        return hi
    for _ in range(_MAX_HALVINGS):
        if hi - lo < _XTOL + _RTOL * max(abs(lo), abs(hi)):
            return lo if abs(f_lo) < abs(f_hi) else hi
        mid = lo + 0.5 * (hi - lo)
        f_mid = value(mid)
        if not math.isfinite(f_mid):
            raise FloatingPointError(f'a seat event function is {f_mid} at {mid} s')
        if f_mid == 0.0:
            return mid
        if (f_mid < 0.0) == (f_lo < 0.0):
            lo, f_lo = mid, f_mid
        else:
            hi, f_hi = mid, f_mid
    raise FloatingPointError(f'a seat event did not converge in [{lo}, {hi}] s')


def _sample_kernel(model):
    """The compiled sample of ``model`` (numba is imported only when asked for)."""
    try:
        from emv_plant.kernels import SampleKernel
    except ImportError as e:
        raise ImportError(f'Simulator(compiled=True) needs numba (requirements.txt): {e}') from e
    return SampleKernel(model)


class Simulator:
    """One actuator, stepped sample by sample.

    Parameters
    ----------
    model : ActuatorModel
    sample_time : float
        Sample period (s) of the zero-order hold.
    initial_state : {'closed', 'open'}
        Seat the armature rests on at t = 0 (upper = closed).
    initial_hold_voltage : float
        The held coil starts at this voltage's steady-state flux; 0 means
        released at t = 0 (the seed papers' idealisation).
    gas_force_peak : float
        Peak gas force (N, signed), see module docstring.
    restitution : float
        Coefficient of restitution at the seats, in [0, 1).
    rate_step : float
        Substep h is chosen so that h times the model's fastest local rate is
        at most this (RK4 is stable below 2.78).
    compiled : bool
        Step samples (seat events included, stiff ones not) by the numba
        kernel of :mod:`emv_plant.kernels` (equal results, several times
        faster; needs numba, compiled or loaded from its cache here).  Off by
        default.
    """

    def __init__(self, model, sample_time=1.0e-4, initial_state='closed',
                 initial_hold_voltage=0.0, gas_force_peak=0.0, restitution=0.0,
                 min_bounce_velocity=1.0e-3, rate_step=_DEFAULT_RATE_STEP, compiled=False):
        if not sample_time > 0.0:
            raise ValueError(f'sample_time must be > 0 s, got {sample_time}')
        if initial_state not in ('closed', 'open'):
            raise ValueError(f"initial_state must be 'closed' or 'open', got {initial_state!r}")
        if not 0.0 <= restitution < 1.0:
            raise ValueError(f'restitution must be in [0, 1), got {restitution}')
        self.model = model
        self.sample_time = float(sample_time)
        self.restitution = float(restitution)
        self.min_bounce_velocity = float(min_bounce_velocity)
        self.rate_step = float(rate_step)
        self.gas_force_peak = float(gas_force_peak)
        self.seat = 1 if initial_state == 'closed' else -1
        self.state = model.seated_state(self.seat, float(initial_hold_voltage))
        self.opening = False
        self.n = 0
        self.t = 0.0
        self.substeps_taken = 0
        #: samples that needed the stiff (Radau) integrator
        self.stiff_samples = 0
        self._u = (0.0, 0.0)
        self._kernel = _sample_kernel(model) if compiled else None

    # -- forces ---------------------------------------------------------------

    def gas_force(self, y):
        """Gas force (N) on the valve at position ``y`` in the current phase."""
        if not self.opening:
            return 0.0
        ys = self.model.y_seat
        return self.gas_force_peak * (y + ys) / (2.0 * ys)

    def _free_rhs(self, s):
        u_l, u_u = self._u
        return self.model.derivatives(s, u_l, u_u, self.gas_force(s[0]))

    def _seated_rhs(self, s):
        d = self._free_rhs(s)
        return (0.0, 0.0) + tuple(d[2:])

    def _pull_away(self, s):
        """Acceleration of a seated armature, positive when it points off the seat."""
        return -self.seat * self._free_rhs(s)[1]

    # -- stepping -------------------------------------------------------------

    def substeps(self):
        """Number of RK4 substeps the coming sample needs (may exceed the cap)."""
        rate = self.model.stiffness_rate(self.state)
        return max(math.ceil(self.sample_time * rate / self.rate_step), 1)

    def step(self, u_l, u_u):
        """Advance one sample with coil voltages ``u_l``, ``u_u`` held.

        Returns the list of :class:`Contact` impacts inside the sample.
        """
        self._u = (float(u_l), float(u_u))
        if self._kernel is not None:
            n_sub, impacts = self._kernel.step(self, *self._u)
            if n_sub:
                self.substeps_taken += n_sub
                self._finish_sample()
                return [Contact(*c) for c in impacts] if impacts else []
        t0 = self.n * self.sample_time
        n_sub = self.substeps()
        contacts = []
        if n_sub <= _MAX_SUBSTEPS:
            saved = (self.state, self.seat, self.opening)
            h = self.sample_time / n_sub
            try:
                for k in range(n_sub):
                    self._advance(t0 + k * h, h, contacts, self._rk4_segment)
                # the rate can grow inside the sample (a coil saturating on the seat)
                stable = self.model.stiffness_rate(self.state) * h < _RK4_STABLE
            except _TooStiff:
                stable = False
            if stable:
                self.substeps_taken += n_sub
                self._finish_sample()
                return contacts
            self.state, self.seat, self.opening = saved
            contacts = []
        self._advance(t0, self.sample_time, contacts, self._stiff_segment)
        self.stiff_samples += 1
        self._finish_sample()
        return contacts

    def _finish_sample(self):
        self.n += 1
        self.t = self.n * self.sample_time

    @staticmethod
    def _rk4_segment(rhs, s0, h):
        """Explicit segment: end state and interpolant (a restarted RK4 step)."""
        s1 = rk4_step(rhs, s0, h)
        if not all(map(math.isfinite, s1)):
            raise _TooStiff
        return s1, lambda tau: rk4_step(rhs, s0, tau)

    def _stiff_segment(self, rhs, s0, h):
        """Stiff segment by scipy's Radau IIA (L-stable) with its dense output.

        Used where the model's local rate (a saturated coil of ``chung2007``, or
        its back-EMF rate just before an impact) would need more than the
        substep cap of explicit steps.  It stops at a seat: beyond it the free
        equations are not the armature's (the gap and f(x) turn singular).
        """
        ys = self.model.y_seat

        def seat(t, s):
            return (s[0] - ys) * (s[0] + ys)
        seat.terminal = True
        sol = solve_ivp(lambda t, s: rhs(s), (0.0, h), s0, method='Radau', rtol=1e-10,
                        atol=1e-14, dense_output=True, events=seat if s0[1] else None)
        if not sol.success:
            raise FloatingPointError(f'stiff integration failed: {sol.message}')
        t_end = sol.t[-1]
        s1 = sol.y[:, -1].tolist()
        if t_end >= h:
            return s1, lambda tau: sol.sol(tau).tolist()
        # reached a seat at t_end: past it, continue the position linearly through
        # the seat so the caller's root finding lands on t_end
        s1[0] = ys if s1[0] > 0.0 else -ys

        def at(tau):
            if tau < t_end:
                return sol.sol(tau).tolist()
            s = list(s1)
            s[0] += s1[1] * (tau - t_end)
            return s
        return at(h), at

    def _advance(self, t, h, contacts, segment):
        """Advance ``h`` from time ``t``, handling seat events inside."""
        for _ in range(_MAX_EVENTS):
            if h <= 0.0:
                return
            s0 = self.state
            if self.seat:
                s1, at = segment(self._seated_rhs, s0, h)
                if self._pull_away(s1) <= 0.0:
                    self.state = s1
                    return
                tau = 0.0
                if self._pull_away(s0) <= 0.0:
                    tau = event_time(lambda x: self._pull_away(at(x)), 0.0, h)
                    s0 = at(tau)
                self.state = list(s0)
                if self.seat > 0:
                    self.opening = True
                self.seat = 0
            else:
                s1, at = segment(self._free_rhs, s0, h)
                ys = self.model.y_seat
                side = 1 if s1[0] >= ys else (-1 if s1[0] <= -ys else 0)
                if not side:
                    self.state = s1
                    return
                lo = 0.0
                if s0[0] == side * ys and s0[1] == 0.0:
                    # left the seat at rest at the start of this substep and is back
                    # on it by its end: a hop shorter than a substep, so it stays
                    self.seat = side
                    self.opening = False
                    self.state = segment(self._seated_rhs, s0, h)[0]
                    return
                if s0[0] == side * ys:
                    # rebounded off this seat and back within the substep:
                    # the impact follows the apex (where v changes sign)
                    lo = event_time(lambda x: at(x)[1], 0.0, h)
                tau = event_time(lambda x: at(x)[0] - side * ys, lo, h)
                s = at(tau)
                contacts.append(Contact(t + tau, s[1], side))
                s[0] = side * ys
                v_out = -self.restitution * s[1]
                if abs(v_out) > self.min_bounce_velocity:
                    s[1] = v_out
                else:
                    s[1] = 0.0
                    self.seat = side
                    self.opening = False
                self.state = s
            t += tau
            h -= tau
        raise FloatingPointError(f'more than {_MAX_EVENTS} seat events in one substep at '
                                 f't = {t} s: the contact logic is not progressing')

    # -- outputs --------------------------------------------------------------

    def currents(self):
        """True coil currents ``(i_l, i_u)`` (A)."""
        return self.model.currents(self.state)

    def truth(self):
        """The true state as a :data:`~emv_common.schema.PLANT_TRUTH` row."""
        s = self.state
        phi_l, phi_u = self.model.fluxes(s)
        return PLANT_TRUTH.row(n=self.n, t=self.t, y=s[0], v=s[1], phi_l=phi_l, phi_u=phi_u,
                               f_gas=self.gas_force(s[0]), seat=float(self.seat))
