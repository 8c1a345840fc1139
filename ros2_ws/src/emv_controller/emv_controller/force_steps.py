"""Feedforward of a gas-force step seen in flight (no ROS).

Seed 000 Sec. VII raises the gas force in steps (2 N every 10 openings).  The
energy loop (:mod:`emv_ilc.energy`) learns the preset level from outcomes, so
the first event after a step lands late (an opposing step moves the landing
boundary of ``lqr`` on hoffmann2003 up by about 2.1 V) or hard (an aiding one
moves it down as far): the loop can only learn of the step from that
event's outcome.  The inner loop's EKF, though, estimates the force in
flight (its augmented force state).  Without sensor noise its estimate at
mid-stroke follows the step (about 0.8 of the peak, the random walk lagging
a force that falls linearly to zero at the far seat); under seed 000's
noise it scatters by several newtons from event to event, far more than a
step.

:class:`ForceSteps` (one per valve direction, kept by the event runner)
compares each event's estimate at the checkpoint (mid-stroke) with the mean
of the events since the last step.  A change larger than
:data:`SIGMAS` times the event-to-event scatter it has seen (and than
:data:`FLOOR`) is a step:

* this event: the preset after the checkpoint is raised by ``event_gain x
  change`` (V per N), what puts the boundary back where the learned level
  expects it;
* every later event: the whole preset carries ``persist_gain x change``
  more, the boundary's move per N of estimate, so the learner's level keeps
  its meaning and it only corrects the remainder.

Under noise the scatter gate never fires on a 2 N step (it behaves as
without it).  The gains come from :func:`design` by simulation on the design
model (the boundary's move under a 2 N step of the simulator's gas-force
profile, with and without the correction), separately for an opposing and
an aiding step: the map is not symmetric.
"""

import math
from collections import deque, namedtuple

from emv_controller.base import Feedforward
from emv_controller.closed_loop import simulate_event

__all__ = ['FLOOR', 'FixedCorrection', 'ForceStepGains', 'ForceSteps', 'SIGMAS', 'design',
           'design_for', 'landing_boundary']

#: a change of the checkpoint estimate this many scatters off the mean is a step
#: (at 4 the gate opened on two heavy-tailed events of a noisy run; a noise-free
#: 2 N step is about 100 scatters)
SIGMAS = 10.0
#: ... and at least this large (N): ten times the event-to-event scatter of a
#: noise-free run (0.02 N), so that the estimate's own variation with the
#: learned level is never taken for a step
FLOOR = 0.2
#: events whose change of the estimate make up the scatter
WINDOW = 20
#: events with the same force before a step can be told from scatter
MIN_EVENTS = 3
#: the checkpoint (opening coordinates, m): mid-stroke
Y_CHECK = 0.0

#: V per N of estimate change: ``persist_up`` / ``persist_down`` on the whole
#: preset from the next event, ``event_up`` / ``event_down`` after the
#: checkpoint of the event that saw the step; up: the estimate grew (a force
#: opposing the motion)
ForceStepGains = namedtuple('ForceStepGains', 'persist_up persist_down event_up event_down')


class ForceSteps:
    """One direction's step detector and preset offset (see module docstring).

    The core calls :meth:`begin` at the release, :meth:`check` once when its
    estimate passes the checkpoint, and adds :attr:`offset` to the preset.
    """

    def __init__(self, gains):
        self.gains = gains
        self.persistent = 0.0        # V on the whole preset
        self.steps = 0               # steps seen
        self._mean = None
        self._n = 0
        self._changes = deque(maxlen=WINDOW)
        self.begin()

    def begin(self):
        """A new event: until its checkpoint only the persistent offset."""
        self.checked = False
        self.offset = self.persistent
        #: the step (N of estimate) this event saw, else None
        self.change = None

    def scatter(self):
        """Event-to-event scatter (N) of the checkpoint estimate: 1.4826 x the
        median |change| (a standard deviation, robust to a step); inf until
        :data:`MIN_EVENTS` events."""
        if len(self._changes) < MIN_EVENTS:
            return math.inf
        ordered = sorted(self._changes)
        return 1.4826 * ordered[len(ordered) // 2]

    def check(self, force):
        """The estimate ``force`` (N) at this event's checkpoint; sets :attr:`offset`."""
        self.checked = True
        if self._mean is None:
            self._mean, self._n = force, 1
            return
        change = force - self._mean
        if abs(change) > max(SIGMAS * self.scatter(), FLOOR):
            up = change > 0.0
            g = self.gains
            self.offset = self.persistent + (g.event_up if up else g.event_down) * change
            self.persistent += (g.persist_up if up else g.persist_down) * change
            self._mean, self._n = force, 1
            self.steps += 1
            self.change = change
            return
        self._changes.append(abs(change))
        self._n += 1
        self._mean += change / self._n


class FixedCorrection:
    """A correction of ``gain x (estimate - ref)`` after the checkpoint, with
    the estimate kept (what :func:`design` measures with; in the same slot of
    the core as :class:`ForceSteps`)."""

    def __init__(self, gain=0.0, ref=0.0):
        self.gain, self.ref, self.force = gain, ref, None

    def begin(self):
        self.checked, self.offset = False, 0.0

    def check(self, force):
        self.checked, self.force = True, force
        self.offset = self.gain * (force - self.ref)


def design(boundary, supply, step=2.0):
    """:class:`ForceStepGains` from ``boundary(peak, steps, bracket)``.

    ``boundary`` returns the lowest constant preset (V) that lands on time
    under a gas force of ``peak`` (N), bisected within ``bracket`` (``(lo,
    hi)`` V, or None for the whole supply), with ``steps`` (an object like
    :class:`ForceSteps`) in the core.  For each sign of a ``step``: the
    persistent gain is the boundary's move per N of checkpoint estimate;
    the event gain scales a trial correction at that gain to the one that
    puts the boundary back (it moves linearly in the gain, measured).
    Raises ValueError where the design model gives no such gains (no on-time
    landing below the ``supply``, a boundary moving more than 10 V per N).
    """
    probe = FixedCorrection()
    u0 = boundary(0.0, probe, None)
    f0 = probe.force
    if f0 is None or u0 >= supply:
        raise ValueError(f'no preset up to the {supply:g} V supply lands on time')
    gains = {}
    for sign, name in ((1.0, 'up'), (-1.0, 'down')):
        for width in (4.0, 10.0):           # volts per newton of the step
            bracket = (max(u0 - width * step, 0.0), min(u0 + width * step, supply))
            u1 = boundary(sign * step, probe, bracket)
            if u1 not in bracket:
                break
        f1 = probe.force
        if f1 is None or not sign * (f1 - f0) > 0.0 or not sign * (u1 - u0) > 0.0 \
                or u1 in bracket:
            raise ValueError(f'a {sign * step:+g} N gas force moved the checkpoint estimate '
                             f'from {f0:.3f} to {f1} N and the boundary by {u1 - u0:+.3f} V')
        persist = (u1 - u0) / (f1 - f0)
        trial = boundary(sign * step, FixedCorrection(persist, f0), bracket)
        effect = (u1 - trial) / (u1 - u0)    # of the move, what the trial took back
        if not 0.1 < effect < 10.0:
            raise ValueError(f'a correction after mid-stroke took back {effect:.2f} of the '
                             f"boundary's move under {sign * step:+g} N")
        gains['persist_' + name] = persist
        gains['event_' + name] = persist / effect
    return ForceStepGains(**gains)


def landing_boundary(core, peak, steps=None, bracket=None, travel_limit=4.5e-3,
                     iterations=14):
    """The lowest constant preset (V) with which ``core`` lands within
    ``travel_limit`` s from the held seat under a gas force of ``peak`` N, with
    ``steps`` in its ``force_steps`` slot: bisected ``iterations`` times within
    ``bracket`` (``(lo, hi)`` V; None: 0 to the supply, 4 halvings more) on
    the design model.  The last event runs at the result, so ``steps`` holds
    the checkpoint estimate of that landing."""
    def on_time(level):
        core.force_steps = steps
        try:
            r = simulate_event(core, core.model, sample_time=core.sample_time, held=True,
                               settle=3, samples=200, gas_force_peak=peak,
                               feedforward=Feedforward((level,), ()))
        finally:
            core.force_steps = None
        return r.contact is not None and r.travel_time <= travel_limit
    lo, hi = bracket or (0.0, core.supply)
    for _ in range(iterations if bracket else iterations + 4):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if on_time(mid) else (mid, hi)
    on_time(hi)
    return hi


def design_for(core, travel_limit=4.5e-3, iterations=14):
    """:func:`design` for an event core (one with a ``force_steps`` slot and an
    estimator with a force state) by :func:`landing_boundary` on its design
    model."""
    return design(lambda peak, steps, bracket: landing_boundary(
        core, peak, steps, bracket, travel_limit, iterations), core.supply)
