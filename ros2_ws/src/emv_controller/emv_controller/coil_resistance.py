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

import math

import numpy as np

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
        self._coil, self._rows = coil, []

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
        self._rows.append((float(n), float(u), float(i), float(phi)))

    def abort(self):
        """The hold ends without an estimate (the seat became unknown)."""
        self._coil = None

    def end(self):
        """The hold ends: fold its estimate in; returns it (Ohm) or None."""
        coil, self._coil = self._coil, None
        if coil is None or len(self._rows) - self.settle < MIN_SAMPLES:
            return None
        n, u, i, phi = np.array(self._rows[self.settle:]).T
        dt = np.diff(n) * self.sample_time
        volts = np.concatenate(([0.0], np.cumsum(u[:-1] * dt)))
        charge = np.concatenate(([0.0], np.cumsum(0.5 * (i[1:] + i[:-1]) * dt)))
        if not charge[-1] > 0.0:
            return None
        noise = _noise2(i)
        if np.isfinite(phi).all():      # a flux sensor
            flux_noise2 = _noise2(phi)
        else:       # the seated flux of the current
            phi = np.array([self.model.flux_from_current(x, 0.0) for x in i])
            inductance = np.polyfit(i, phi, 1)[0] if np.ptp(i) > 0.0 else 0.0
            flux_noise2 = inductance * inductance * noise
        # between the mean times of the first and the last ENDS samples, where
        # their averages stand (the ends' noise averaged down)
        t = (n - n[0]) * self.sample_time
        ta, tb = t[:ENDS].mean(), t[-ENDS:].mean()
        q = np.interp(tb, t, charge) - np.interp(ta, t, charge)
        r = float((np.interp(tb, t, volts) - np.interp(ta, t, volts)
                   - phi[-ENDS:].mean() + phi[:ENDS].mean()) / q)
        # the current's noise through the charge, both ends' through the flux
        var = (r * r * noise * float(np.sum(dt * dt)) + 2.0 * flux_noise2 / ENDS) / (q * q)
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


def corrected(u, i, dr, supply):
    """``u + dr i`` within plus/minus ``supply``: with ``dr`` a coil's measured
    resistance less the design's, the coil follows the design's dynamics.  A
    coil switched off (``u`` 0) or without a current reading is left alone."""
    if not u or not math.isfinite(i):
        return u
    return min(max(u + dr * i, -supply), supply)


def _noise2(x):
    """Variance of the white noise on a smooth sequence, from its second
    differences (a slope or a slow curve does not count)."""
    d = x[2:] - 2.0 * x[1:-1] + x[:-2]
    return float(np.mean(d * d)) / 6.0 if len(d) else 0.0
