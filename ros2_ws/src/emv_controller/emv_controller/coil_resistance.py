"""Each coil's resistance, measured while it holds a seat between events.

A coil holding the armature on its seat sees a known gap (zero).  Over a
hold, Faraday's law ``u = R i + dphi/dt`` integrates to

    R = (integral(u dt) - phi_end + phi_start) / integral(i dt)

(the voltage held from each sample to the next, the current's integral by
the trapezoid rule; a skipped slot is a longer step).  The ends are the
averages of the first and last :data:`ENDS` samples, the integrals taken
between their mean times.  The flux comes from the flux sensor where the
rig has one, else from the design's seated flux of the current
(``flux_from_current`` at zero gap, the only use of the design's
inductance).  A hold's variance follows from the noise of its own readings
(second differences, so a settling current does not count as noise); a hold
less precise than :data:`PRECISION` or outside :data:`PLAUSIBLE` is
rejected.

Each coil keeps a scalar Kalman estimate over its holds with a random walk of
:data:`DRIFT` of the design resistance per hold.  The correction's wander
from event to event acts on the learner like voltage noise, so the walk is
slower than issue 17's warm-up (+10 % over a 200-cycle run, 0.1 % per hold
of each coil), which the estimate then follows with a lag.  Measured with
seed 000's sensors (0.01 A of current noise) on 49-sample holds at 10 kHz: on
hoffmann2003 (2.6 A held, 1.2 ms time constant on the seat) one hold gives R
to 0.06 %, the first hold of a coil carries the estimate, and the warm-up
is followed 0.18 % behind (scatter 0.03 %); on peterson2006 (0.32 A held,
125 ms) one hold gives 0.5 % and the warm-up is followed 1.2 % behind
(scatter 0.1 %).

What it is for: :class:`emv_controller.valve_event.ValveEventRunner` adds
``(R_hat - R) i`` to every voltage, so that a hot or cold coil follows the
design's electrical dynamics.  The scalar filter is written by hand (a few
lines; filterpy's KalmanFilter would add matrices around two numbers).
"""

import bisect
import math
from collections import deque

__all__ = ['DRIFT', 'ENDS', 'HeldCoils', 'corrected']

#: samples averaged at each end of a hold
ENDS = 5
#: random walk of a coil's resistance per hold, relative to the design's: with
#: 0.1 % (the warm-up's rate) lqr + ILC under noise and the opposing gas-force
#: ramp (case 4) opened 63.3 of 80 soft on average over noise seeds 0-5, with
#: 0.03 % 69.2, without the correction 66.3
DRIFT = 0.0003
#: holds shorter than this many samples (after ``settle``) give no estimate
MIN_SAMPLES = 3 * ENDS
#: a hold whose estimate lies outside this band around the design (relative)
#: is not a coil holding a seat, and one whose standard deviation exceeds
#: ``PRECISION`` of the design resistance says too little: both are rejected
PLAUSIBLE = (0.5, 2.0)
PRECISION = 0.02


class HeldCoils:
    """Resistance estimates of the lower (0) and upper (1) coil from their holds.

    Parameters
    ----------
    model : ActuatorModel
        The design model: its resistance is the prior, its ``flux_from_current``
        at zero gap the seated flux.
    sample_time : float
        Seconds between samples (and the voltage's hold).
    settle : int
        Samples skipped at the start of a hold (a voltage still in flight).
    """

    def __init__(self, model, sample_time, settle=2):
        self.model = model
        self.sample_time = float(sample_time)
        self.settle = int(settle)
        self.design = model.coil_resistance()
        #: per coil: the estimate (Ohm) and its variance; the design's until a hold
        self.resistance = [self.design, self.design]
        self.variance = [math.inf, math.inf]
        #: holds that gave an estimate, and holds rejected (implausible or imprecise)
        self.holds = 0
        self.rejected = 0
        self._coil = None

    @property
    def holding(self):
        """A hold is being observed."""
        return self._coil is not None

    def begin(self, coil):
        """A hold of ``coil`` (0 lower, 1 upper) starts."""
        self._coil, self._hold = coil, _Hold(self.settle, self.sample_time)

    def observe(self, n, u, i, phi):
        """Sample ``n`` of the held coil: the voltage applied from it until the
        next sample (V), its current (A) and flux (Vs; NaN without a flux
        sensor).  A sample without a current ends the hold's record (its
        integral needs every sample); skipped slots are a gap in ``n``."""
        if self._coil is None:
            return
        if not math.isfinite(i):
            self.abort()
            return
        self._hold.add(float(n), float(u), float(i), float(phi))

    def abort(self):
        """The hold ends without an estimate (the seat became unknown)."""
        self._coil = None

    def end(self):
        """The hold ends: fold its estimate in; returns it (Ohm) or None.

        It runs in the real-time loop's release sample: the hold's integrals
        and noise were accumulated sample by sample (:class:`_Hold`), so only
        its ends are left (numpy over a 600-sample hold took 200-300 us there)."""
        coil, self._coil = self._coil, None
        h = self._hold if coil is not None else None
        if h is None or h.count < MIN_SAMPLES or not h.charge > 0.0:
            return None
        head, tail = h.head, list(h.tail)
        noise = h.noise2()
        if h.flux_sensor:
            phi_a, phi_b = ([r[4] for r in rows] for rows in (head, tail))
            flux_noise2 = h.flux_noise2()
        else:       # the seated flux of the current, at the ends
            flux = self.model.flux_from_current
            phi_a, phi_b = ([flux(r[3], 0.0) for r in rows] for rows in (head, tail))
            # the seated flux's slope over the hold's currents turns their noise into flux
            lo, hi = h.i_min, h.i_max
            inductance = (flux(hi, 0.0) - flux(lo, 0.0)) / (hi - lo) if hi > lo else 0.0
            flux_noise2 = inductance * inductance * noise
        # between the mean times of the first and the last ENDS samples, where
        # their averages stand (the ends' noise averaged down)
        ta = sum(r[0] for r in head) / ENDS
        tb = sum(r[0] for r in tail) / ENDS
        q = _interp(tb, tail, 2) - _interp(ta, head, 2)
        r = (_interp(tb, tail, 1) - _interp(ta, head, 1)
             - sum(phi_b) / ENDS + sum(phi_a) / ENDS) / q
        # the current's noise through the charge, both ends' through the flux
        var = (r * r * noise * h.sum_dt2 + 2.0 * flux_noise2 / ENDS) / (q * q)
        if not (PLAUSIBLE[0] <= r / self.design <= PLAUSIBLE[1]
                and math.sqrt(var) <= PRECISION * self.design):
            self.rejected += 1
            return None
        prior = self.variance[coil] + (DRIFT * self.design) ** 2
        gain = 1.0 if math.isinf(prior) else prior / (prior + var)
        self.resistance[coil] += gain * (r - self.resistance[coil])
        self.variance[coil] = var if math.isinf(prior) else prior * var / (prior + var)
        self.holds += 1
        return r


class _Hold:
    """One hold's record, accumulated a sample at a time in O(1): the voltage's
    and the current's integrals (from the first sample after ``settle``), the
    sums of squared second differences of current and flux, and the first and
    last :data:`ENDS` samples as ``(t, volts, charge, i, phi)`` (t from the
    first sample, in seconds)."""

    def __init__(self, settle, sample_time):
        self.skip = settle
        self.sample_time = sample_time
        self._n0 = None
        self.count = 0
        self.head, self.tail = [], deque(maxlen=ENDS)
        self.volts = self.charge = self.sum_dt2 = 0.0
        self.i_min, self.i_max = math.inf, -math.inf
        self.flux_sensor = True
        self._last = None                 # (t, u, i) of the last sample
        self._d2 = [0.0, 0, None, None]   # current: sum of squares, count, last two
        self._f2 = [0.0, 0, None, None]   # flux the same

    def add(self, n, u, i, phi):
        if self.skip:
            self.skip -= 1
            return
        if self._n0 is None:
            self._n0 = n
        t = (n - self._n0) * self.sample_time
        if self._last is not None:
            t0, u0, i0 = self._last
            dt = t - t0
            self.sum_dt2 += dt * dt
            self.volts += u0 * dt
            self.charge += 0.5 * (i + i0) * dt
        self._last = (t, u, i)
        self.count += 1
        self.i_min, self.i_max = min(self.i_min, i), max(self.i_max, i)
        _second_difference(self._d2, i)
        if self.flux_sensor and math.isfinite(phi):
            _second_difference(self._f2, phi)
        else:
            self.flux_sensor = False
        row = (t, self.volts, self.charge, i, phi)
        if len(self.head) < ENDS:
            self.head.append(row)
        self.tail.append(row)

    def noise2(self):
        return _white(self._d2)

    def flux_noise2(self):
        return _white(self._f2)


def corrected(u, i, dr, supply):
    """``u + dr i`` within plus/minus ``supply``: with ``dr`` a coil's measured
    resistance less the design's, the coil follows the design's dynamics.  A
    coil switched off (``u`` 0) or without a current reading is left alone."""
    if not u or not math.isfinite(i):
        return u
    return min(max(u + dr * i, -supply), supply)


def _second_difference(acc, x):
    """Fold ``x`` into ``acc`` = [sum of squared second differences, their
    count, the value before the last, the last]."""
    if acc[2] is not None:
        d = x - 2.0 * acc[3] + acc[2]
        acc[0] += d * d
        acc[1] += 1
    acc[2], acc[3] = acc[3], x


def _white(acc):
    """Variance of the white noise on a smooth sequence, from its second
    differences (a slope or a slow curve does not count)."""
    return acc[0] / (6.0 * acc[1]) if acc[1] else 0.0


def _interp(t, rows, column):
    """``column`` of ``rows`` (in time order, time first) linearly at ``t``, as
    numpy.interp within them."""
    j = bisect.bisect_right(rows, t, key=lambda r: r[0]) - 1
    if j >= len(rows) - 1:
        return rows[-1][column]
    a, b = rows[j], rows[j + 1]
    return a[column] + (t - a[0]) / (b[0] - a[0]) * (b[column] - a[column])
