"""What every inner-loop controller shares (pure Python, no ROS).

A controller core runs one valve event at a time, in the *opening*
direction: the armature leaves the upper seat (+y_seat) and is caught by
the lower coil on the lower seat (-y_seat).  A closing event is the mirror
image; :class:`Mirrored` maps it onto the opening one (y -> -y, coils
swapped), so a core never needs to know the direction.

Per sample the core gets one :class:`Sample` (what /emv/measurement carries,
with ``k`` counted from the release) and returns the two coil voltages.
Between events it takes a :class:`Feedforward` (the ILC's preset voltage
samples and reference samples); it never changes it inside an event.
"""

import math
from collections import namedtuple

import numpy as np
from scipy.optimize import brentq

from emv_common.schema import MEASUREMENT

__all__ = ['EventController', 'Feedforward', 'Mirrored', 'PHASES', 'Sample',
           'CurrentLimit', 'demagnetising_voltage', 'float_rows', 'hold_flux', 'hold_voltage',
           'landed', 'limit_current', 'seat_of']

#: one sensor sample, /emv/measurement's fields with k = samples since the
#: release in place of n; phi_l / phi_u may be NaN where the bench has no flux sensor
Sample = namedtuple('Sample', ('k',) + MEASUREMENT.fields[1:])
# keywords through __new__ itself: a third of the namedtuple's keyword call
_new_sample = Sample.__new__

#: ILC feedforward of one event: ``u_pre[k]`` for the catching coil from the
#: release (k = 0) until the feedback switch (the last value holds beyond the
#: list); ``y_r[j]`` reference position samples from the switch (j = 0) on
#: (the last value holds beyond the list; empty = the controller's own)
Feedforward = namedtuple('Feedforward', 'u_pre y_r')

#: phases of a valve event, in order; ``recover``: a miss being caught on a seat
#: (emv_controller.recovery), not a phase of a controller core
PHASES = ('release', 'preset', 'feedback', 'landed', 'recover')

# seed 000 Sec. IV: contact when Y - (Y_l + h) < 1e-5 m
LANDED_GAP = 1.0e-5
# releasing-coil current (A) below which the release drive stops
RELEASE_CURRENT = 0.02


def float_rows(m):
    """A matrix as nested tuples of plain floats, for the per-sample hot path
    (numpy on a 3-element state costs ten times more)."""
    return tuple(tuple(float(x) for x in row) for row in np.atleast_2d(m))


def landed(y, y_seat):
    """True when position ``y`` is within 10 um of the lower seat (seed 000 Sec. IV)."""
    return y + y_seat < LANDED_GAP


def seat_of(y, y_seat, tolerance=2.0e-4):
    """+1 / -1 when position ``y`` is within ``tolerance`` (m) of the upper / lower
    seat, 0 in between (a restarted node's guess of where the armature sits)."""
    return 1 if y > y_seat - tolerance else -1 if y < tolerance - y_seat else 0


def demagnetising_voltage(model, i, gap, sample_time, supply):
    """Voltage that empties a coil carrying current ``i`` at ``gap`` (m): dead-beat
    to zero current (its flux gone within one sample, limited to minus the
    supply), then 0.

    Fast demagnetisation through the H-bridge instead of letting a holding
    flux decay with the coil's L/R; aiming at zero rather than driving the
    full supply until the current is gone keeps it from overshooting into an
    attracting negative current within a sample (seen on chung2007).
    """
    if i <= RELEASE_CURRENT:
        return 0.0
    lam = model.flux_from_current(i, max(gap, 0.0))
    u = -lam / sample_time + 0.5 * model.coil_resistance() * i
    return max(-supply, min(0.0, u))


def limit_current(model, u, i, gap, sample_time, i_max):
    """Coil voltage ``u`` (V) kept from driving the coil's current ``i`` (A, at
    air gap ``gap``, m) beyond plus or minus ``i_max`` by the next sample: the
    flux one sample on, ``phi(i) + T (u - R i)``, stays within the fluxes of
    plus and minus ``i_max`` at this gap (the model's static map), so the
    current stops there while the gap holds.  A demagnetising voltage held a
    sample too long drives the current negative, an attracting one past a
    trip; a gap that opens within the sample raises the current at a held
    flux, so ``i_max`` leaves a margin below a trip.  A current already
    beyond ``i_max`` (the gap opened under a flux held at the limit) is
    brought back to it: holding its flux instead let the current climb with
    the gap, sample after sample, past the trip (tests/test_current_limit.py)."""
    g = max(gap, 0.0)
    phi_max = model.flux_from_current(i_max, g)
    phi = math.copysign(model.flux_from_current(abs(i), g), i)
    drop = model.coil_resistance() * i
    return min(max(u, drop - (phi_max + phi) / sample_time), drop + (phi_max - phi) / sample_time)


class CurrentLimit:
    """:func:`limit_current` for every sample of a loop, skipped (the voltage as
    asked) while no voltage within ``supply`` can bring the current to
    ``i_max`` within a sample: the map costs 5 us a sample, most of a 20 kHz
    loop's slack.  The bound takes the smallest incremental inductance the
    model has below ``i_max`` (the widest gap, at ``i_max``)."""

    def __init__(self, model, sample_time, supply, i_max):
        self.model, self.sample_time, self.i_max = model, float(sample_time), float(i_max)
        self.resistance = model.coil_resistance()
        g = 2.0 * model.y_seat
        l_min = (model.flux_from_current(i_max, g)
                 - model.flux_from_current(0.9 * i_max, g)) / (0.1 * i_max)
        #: A below which no sample reaches ``i_max`` (the most one sample can
        #: change the current: the supply plus the drop over that inductance)
        self.reach = i_max - (supply + self.resistance * i_max) * sample_time / l_min

    def voltages(self, u_l, u_u, y, i_l, i_u):
        """``(u_l, u_u)`` (V) for the coils carrying ``i_l``, ``i_u`` (A) at
        position ``y`` (m)."""
        reach = self.reach
        if abs(i_l) < reach and abs(i_u) < reach:
            return u_l, u_u
        m, T, i_max = self.model, self.sample_time, self.i_max
        g_l, g_u = m.gaps(min(max(y, -m.y_seat), m.y_seat))
        return (limit_current(m, u_l, i_l, g_l, T, i_max),
                limit_current(m, u_u, i_u, g_u, T, i_max))


def hold_voltage(model, margin=1.5):
    """Catching-coil voltage (V) whose steady state holds the armature on the
    lower seat with ``margin`` times the force the spring needs.

    Found from the model itself: the coil current at which the net force on the
    seated armature vanishes, scaled by ``margin`` on the force (so by about
    sqrt(margin) on an unsaturated current), times the coil resistance.
    """
    y = -model.y_seat

    def accel(i):
        s = [y, 0.0] + [0.0] * (len(model.state_names) - 2)
        s[2] = model.coil_state(i, 0.0)
        return model.derivatives(s, 0.0, 0.0, 0.0)[1]

    def net(i):   # spring force to beat is -m a at zero current (points up)
        return accel(i) - (1.0 - margin) * accel(0.0)
    i_hold = brentq(net, 0.0, 1.0e3)
    return model.coil_resistance() * i_hold


def hold_flux(model, hold=None):
    """Flux linkage (Vs) of a seated coil in the steady state of ``hold`` V
    (default :func:`hold_voltage`): what a release starts from once the seat
    has been held long enough (the models are symmetric: either seat)."""
    return model.fluxes(model.seated_state(-1, hold_voltage(model) if hold is None
                                           else hold))[0]


class EventController:
    """Base of an inner-loop controller core (opening direction): the
    bookkeeping of :class:`emv_controller.interface.ControllerCore`.

    Subclasses design themselves in ``__init__`` from the model's parameters
    (never from constants copied for one model) and implement :meth:`start`
    and :meth:`update`.
    """

    #: name used by the controller node's ``controller`` parameter
    name = ''
    #: paper and section the design comes from
    reference = ''
    #: takes ``estimator=NAME`` (one of emv_controller.estimators) instead of
    #: its paper's own observer
    takes_estimator = False
    #: takes ``compiled=True`` (compiled kernels, emv_controller.kernels)
    has_kernels = False

    def __init__(self, model, sample_time, supply_voltage):
        self.model = model
        self.sample_time = float(sample_time)
        self.supply = float(supply_voltage)
        EventController.start(self)

    def start(self, feedforward=None):
        """Reset for a new event that releases at k = 0: what every core shares.
        A core extends it (``super().start(feedforward)``) with its own state."""
        #: the event's Feedforward, or None (the core's own)
        self.feedforward = feedforward
        self.phase = 'release'
        #: k of the feedback switch in the current event (None before it)
        self.switch_index = None
        #: position / velocity estimates at the switch (seed 000's Y_fb, V_fb)
        self.y_fb = self.v_fb = math.nan
        #: last per-sample signals for the event record: name -> float
        self.signals = {}

    def update(self, sample):
        """Return ``(u_l, u_u)`` (V, finite, within the supply) for ``sample``."""
        raise NotImplementedError

    def skip(self, samples):
        """``samples`` slots passed without a measurement, the last voltages held
        (:class:`emv_controller.interface.ControllerCore`); nothing to propagate."""

    def release_voltage(self, s):
        """Voltage on the releasing (upper) coil for sample ``s``
        (:func:`demagnetising_voltage`)."""
        return demagnetising_voltage(self.model, s.i_u, self.model.y_seat - s.y,
                                     self.sample_time, self.supply)

    def clip(self, u):
        """``u`` limited to plus/minus the supply (NaN never leaves a core)."""
        if not math.isfinite(u):
            raise FloatingPointError(f'{self.name}: non-finite voltage {u}')
        return max(-self.supply, min(self.supply, u))


class Mirrored:
    """Run an opening-direction core for a closing event (y -> -y, coils swapped)."""

    def __init__(self, core):
        self.core = core

    def start(self, feedforward=None):
        self.core.start(feedforward)

    def update(self, s):
        u_l, u_u = self.core.update(_new_sample(Sample, k=s.k, t=s.t, y=-s.y, i_l=s.i_u,
                                                i_u=s.i_l, phi_l=s.phi_u, phi_u=s.phi_l))
        return u_u, u_l

    def __getattr__(self, name):
        return getattr(self.core, name)
