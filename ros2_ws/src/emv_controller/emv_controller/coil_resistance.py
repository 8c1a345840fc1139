"""Each coil's resistance, measured while it holds a seat between events.

A coil holding the armature on its seat sees a known gap (zero).  Over a
hold, Faraday's law ``u = R i + dphi/dt`` integrates to

    R = (integral(u dt) - phi_end + phi_start) / integral(i dt)

(the voltage held over each sample, the current's integral by the trapezoid
rule, both between the middles of the ends).  The flux change comes from the flux sensor where the rig has one,
else from the design's seated flux of the current (``flux_from_current`` at
zero gap, the only place the design's inductance enters); the ends are
averaged over :data:`ENDS` samples.  A hold's standard deviation follows
from the noise of its own readings (second differences, so a settling
current does not count as noise); a hold less precise than
:data:`PRECISION` or outside :data:`PLAUSIBLE` is rejected.

Each coil keeps a scalar Kalman estimate over its holds with a random walk of
:data:`DRIFT` of the design resistance per hold: +10 % over a 200-cycle
run, the warm-up of issue 17, is 0.1 % per hold of each coil.  Measured
with seed 000's sensors (0.01 A of current noise) on 49-sample holds at 10
kHz: on hoffmann2003 (2.6 A held, 1.2 ms time constant on the seat) one hold
gives R to 0.06 %, the first hold of a coil carries the estimate; on
peterson2006 (0.32 A held, 125 ms) to 0.46 %, and the estimate averages
about ten holds (its scatter 0.15 %).

What it is for: :class:`emv_controller.valve_event.ValveEventRunner` adds
``(R_hat - R) i`` to every voltage, so that a hot or cold coil follows the
design's electrical dynamics.  Written by hand: a closed-form integral and a
scalar filter.
"""

import math

__all__ = ['DRIFT', 'ENDS', 'HeldCoils', 'corrected']

#: samples averaged for each end current of a hold
ENDS = 5
#: random walk of a coil's resistance per hold, relative to the design's
DRIFT = 0.001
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
        #: holds that gave an estimate, and holds rejected (implausible)
        self.holds = 0
        self.rejected = 0
        self._coil = None

    @property
    def holding(self):
        """A hold is being observed."""
        return self._coil is not None

    @property
    def holding(self):
        """A hold is being observed."""
        return self._coil is not None

    def begin(self, coil):
        """A hold of ``coil`` (0 lower, 1 upper) starts."""
        self._coil, self._u, self._i, self._phi = coil, [], [], []

    def observe(self, u, i, phi):
        """One sample of the held coil: the voltage applied from it (V), its
        current (A) and flux (Vs; NaN without a flux sensor).  A sample without
        a current ends the hold's record (its integral needs every sample)."""
        if self._coil is None:
            return
        if not math.isfinite(i):
            self._coil = None
            return
        self._u.append(float(u))
        self._i.append(float(i))
        self._phi.append(float(phi))

    def abort(self):
        """The hold ends without an estimate (the seat became unknown)."""
        self._coil = None

    def end(self):
        """The hold ends: fold its estimate in; returns it (Ohm) or None."""
        coil, self._coil = self._coil, None
        if coil is None:
            return None
        k = self.settle
        u, i, phi = self._u[k:], self._i[k:], self._phi[k:]
        if len(i) < MIN_SAMPLES:
            return None
        h, c = self.sample_time, ENDS // 2
        # integrals between the middles of the two averaged ends
        charge = h * (sum(i[c:-c]) - 0.5 * (i[c] + i[-1 - c]))
        if not charge > 0.0:
            return None
        if all(map(math.isfinite, phi)):   # a flux sensor
            ends = (phi[:ENDS], phi[-ENDS:])
            flux = (sum(ends[1]) - sum(ends[0])) / ENDS
            flux_noise2 = 2.0 * _noise2(phi) / ENDS
        else:       # the seated flux of the current
            flux_of = self.model.flux_from_current
            i0, i1 = sum(i[:ENDS]) / ENDS, sum(i[-ENDS:]) / ENDS
            flux = flux_of(i1, 0.0) - flux_of(i0, 0.0)
            inductance = (flux_of(i1 + 1e-3, 0.0) - flux_of(i1, 0.0)) / 1e-3
            flux_noise2 = 2.0 * inductance * inductance * _noise2(i) / ENDS
        r = (h * sum(u[c:-1 - c]) - flux) / charge
        var = (r * r * _noise2(i) * h * h * (len(i) - 2 * c) + flux_noise2) / (charge * charge)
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

    def ratio(self, coil):
        """Estimated over design resistance of ``coil``."""
        return self.resistance[coil] / self.design


def corrected(u, i, r_hat, r, supply):
    """``u + (r_hat - r) i`` within plus/minus ``supply``: a coil of resistance
    ``r_hat`` then follows the dynamics of one of ``r``.  A coil switched off
    (``u`` 0) or without a current reading is left alone."""
    if not u or not math.isfinite(i):
        return u
    return min(max(u + (r_hat - r) * i, -supply), supply)


def _noise2(x):
    """Variance of the white noise on a smooth sequence, from its second
    differences (a slope or a slow curve does not count)."""
    d = [a - 2.0 * b + c for a, b, c in zip(x, x[1:], x[2:])]
    return sum(v * v for v in d) / (6.0 * len(d))
