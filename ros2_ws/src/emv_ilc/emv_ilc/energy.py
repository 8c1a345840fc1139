"""Run-to-run correction of a valve event's energy from its outcome (no ROS).

Near a soft landing the outcome of seed 000's loop is fractured in the preset
level ``u``.  Below a boundary ``u*`` the armature arrives without the energy
to land on time: it stalls near the seat and creeps in late, or turns back
(a miss).  Above ``u*`` it lands on time and the harder the more surplus
energy it carries: the impact's kinetic energy grows about linearly,
``v_c^2 ~ c (u - u*)`` (on hoffmann2003 with ``lqr``: ``c`` = 0.011 m^2/s^2
per V; ``v_c`` = 0.02 m/s at ``u* + 0.04 V``, 0.1 m/s at ``u* + 1 V``).  A
learning law that steps across the boundary from the soft side sees a late
landing or a miss, and one that only keeps the softest input seen stalls
above it.

:class:`EnergyLoop` brackets the boundary instead.  It estimates ``u*`` with a
scalar Kalman filter, one measurement per on-time landing (``u - v_c^2 / c``,
whose noise is the event-to-event scatter of the loop under sensor noise),
and issues ``u* + v_target^2 / c``; a measurement three standard
deviations off says the boundary moved and is taken at (almost) full
weight.  A late landing or a miss without contact says ``u* > u``: the
level steps above ``u`` by a jump that doubles while the outcomes stay
short; the next run's first jump is 1.3 times how far the boundary moved in
the last one (a gas-force step moves it by about 1.1 V per N on
hoffmann2003).  The first level lands hard, so that a plant needing more
energy than the design still lands; far above the boundary ``v^2`` grows
faster than linearly, so the steps down from there follow the secant
through the last two on-time landings, whose zero lies above the boundary
(:meth:`EnergyLoop._descent`).  A contact that did not hold is too much energy when it was
hard, and too little flux, so more energy, near the target speed.

:func:`calibrate` finds ``u*`` and ``c`` on the design model by simulation
(as seed 000 determines ``p_phi`` "by simulation", Eq. (21)); learning then
corrects them on the plant.
"""

import math
from collections import namedtuple

__all__ = ['Calibration', 'EnergyLoop', 'Outcome', 'bounced_soft', 'calibrate', 'outcome']

# a boundary measurement this many standard deviations off the estimate says
# the boundary moved: it is taken at (almost) full weight
_JUMP_SIGMAS = 3.0
# the weight of such a measurement that moves the boundary down
_JUMP_DOWN = 0.8
# the next late event's first step, in boundary moves of the last run of them
_JUMP_MARGIN = 1.3
# the factor by which the step grows while the outcomes stay late or short
_JUMP_GROWTH = 2.0
# an impact faster than this (m/s) lies beyond the region where v^2 is linear
# in the level: the first step down from it is this share of the linear
# model's surplus (then the secant's, see EnergyLoop._descent)
_FAR_SPEED = 0.4
_FAR_SHARE = 0.25
# the secant needs the two landings' v^2 this many noise deviations apart
_SECANT_SIGMAS = 3.0

#: the design model's boundary ``u_star`` (V), ``c`` (m^2/s^2 per V), the
#: event-to-event standard deviation of ``v_c^2`` near the boundary under the
#: sensors' noise (m^2/s^2; 0 for a noise-free design), the travel time of
#: an on-time landing there (s) and its |impact velocity| ``v_star`` (m/s):
#: how soft the softest on-time landing of this preset is
Calibration = namedtuple('Calibration', 'u_star c v2_sigma travel v_star', defaults=(0.0,))

#: one event as the loop needs it: ``kind`` (see :func:`outcome`), ``v``
#: (|impact velocity|, m/s, or None)
Outcome = namedtuple('Outcome', 'kind v')


def outcome(metrics, late):
    """Classify an event from its metrics: ``on_time`` (landed within ``late``
    seconds of travel), ``late`` (landed after it: it ran out of energy near
    the seat and was pulled in after a stall), ``bounced`` (hit the seat, not
    held), ``short`` (a miss that never reached the seat), ``unknown``
    (landed, but the sensors could not tell the impact velocity honestly)."""
    v, travel = metrics['contact_velocity'], metrics['travel_time']
    if metrics['landed'] and v is None and metrics.get('contact_velocity_bound'):
        return Outcome('unknown', None)
    if metrics['landed'] and v is not None:
        kind = 'on_time' if travel is not None and travel <= late else 'late'
    else:
        kind = 'bounced' if v is not None else 'short'
    return Outcome(kind, None if v is None else abs(v))


def bounced_soft(result, v_target):
    """A touch near the target speed that did not hold: the flux came up short
    (the armature touched and the spring pulled it off), so more energy, not
    less, is what the next event needs."""
    return result.kind == 'bounced' and result.v <= 2.0 * v_target


class EnergyLoop:
    """The preset level of one direction, from the outcomes (see module docstring).

    The boundary estimate is kept inside the bracket of the last outcomes:
    ``lo``, the highest level that landed late or short, and ``hi``, the
    lowest that landed on time, each forgotten after ``memory`` events or
    when an outcome contradicts it (the boundary drifts).  A level that
    would fall at or a little below ``lo`` bisects the bracket instead;
    without ``hi`` a late or short event steps up by ``jump``, doubling
    while the outcomes stay short.

    Parameters
    ----------
    calibration : Calibration
    v_target : float
        Impact velocity (m/s) to land at: the issued level is ``u* + v_target^2 / c``,
        raised to two standard deviations of the boundary estimate's noise.
    supply : float
        Levels stay within ``[0, supply]`` (V).
    drift : float
        Standard deviation (V per event) of the boundary's random walk: how
        fast conditions may change (a gas force growing, a coil warming).
    v_start : float
        Impact velocity (m/s) of the first level on the design model by the
        linear model (0.7: 1.17 m/s in fact on hoffmann2003, and a landing
        on seed 000's heavier, more damped rig).
    jump : float, optional
        First step (V) above a late or short event's level without a bracket;
        default four times the target's margin ``v_target^2 / c``.  It becomes
        how far the boundary moved in the last run of late or short events.
    memory : int
        Events after which a bracket end is forgotten.
    """

    def __init__(self, calibration, v_target=0.03, supply=200.0, drift=0.05, jump=None,
                 memory=20, v_start=0.7):
        self.cal = calibration
        self.v_target = float(v_target)
        self.v_start = float(v_start)
        self.supply = float(supply)
        self.q = float(drift) ** 2
        c = calibration.c
        self.r = (calibration.v2_sigma / c) ** 2       # measurement noise of u*, V^2
        self.margin = max(v_target ** 2 / c, 2.0 * math.sqrt(self.r))
        self.jump0 = 4.0 * self.margin if jump is None else float(jump)
        self.memory = int(memory)
        self.reset()

    def reset(self):
        """Back to the calibration: the first level lands at ``v_start`` on the
        design model, so a plant that takes more energy (heavier, more damped)
        still lands rather than falls short, which a miss on seed 000's
        actuator can cost the run."""
        start = max(self.v_start, self.v_target) ** 2 / self.cal.c
        self.u_star = self.cal.u_star + start - self.margin
        self.p = start ** 2 + self.r + self.q
        self.jump = self.jump0
        self.lo = self.hi = None       # (level, age) of the bracket ends
        self._short_from = None        # boundary estimate before a run of late/short events
        self._step = None
        self._above = None             # (level, v) of the last event, if it landed on time

    @property
    def level(self):
        """The preset level (V) for the next event."""
        return min(max(self.u_star + self.margin, 0.0), self.supply)

    def _age(self):
        for end in ('lo', 'hi'):
            b = getattr(self, end)
            if b is not None:
                setattr(self, end, None if b[1] + 1 >= self.memory else (b[0], b[1] + 1))

    def update(self, level, result):
        """Learn from an event run at ``level`` (V) with :class:`Outcome` ``result``;
        returns a dict of what happened (nothing learned when the impact
        velocity is unknown)."""
        if result.kind == 'unknown':
            return {'reason': result.kind, 'level': self.level}
        self._age()
        if result.kind in ('late', 'short') or bounced_soft(result, self.v_target):
            self.lo, self._above = (level, 0), None
            if self.hi is not None and self.hi[0] <= level + self.margin:
                self.hi = None      # it landed on time there: the conditions changed
            if self.hi is not None:
                nxt = 0.5 * (level + self.hi[0])
            else:
                if self._step is None:
                    self._short_from, self._step = self.u_star, self.jump
                else:       # (within the supply: a plant short at it stays finite)
                    self._step = min(self._step * _JUMP_GROWTH, self.supply)
                nxt = min(level + self._step, self.supply)
            self.u_star = nxt - self.margin
            self.p = (nxt - level) ** 2 + self.r
            return {'reason': result.kind, 'level': self.level}
        self.hi = (level, 0)
        if self.lo is not None and self.lo[0] >= level:
            self.lo = None
        z = level - result.v ** 2 / self.cal.c                # this event's boundary
        safe = self._descent(level, result) if self.lo is None else None
        descent = safe is not None and safe > z
        if descent:
            z = safe
        self._above = (level, result.v) if result.kind == 'on_time' else None
        if self._step is not None:      # back on time: remember how far the boundary moved
            # (the next jump a little further: a landing just above the boundary is
            # soft, one just below it is late)
            self.jump = max(self.jump0, _JUMP_MARGIN * (min(z, level) - self._short_from))
            self._step = None
        p = self.p + self.q
        k = p / (p + self.r) if self.r else 1.0
        if descent:
            k, p_next = 1.0, (level - z) ** 2 + self.r     # the next landing in full
        else:
            if (z - self.u_star) ** 2 > _JUMP_SIGMAS ** 2 * (p + self.r):
                # no noise: the boundary moved (a gas-force step).  Downwards not all
                # the way: v^2 = c (u - u*) overstates a large surplus a little, and
                # a level short of the boundary lands late where one above lands hard
                k = max(k, 1.0 if z > self.u_star else _JUMP_DOWN)
                p = k * self.r / (1.0 - k) if k < 1.0 else 0.0
            p_next = (1.0 - k) * p
        self.u_star += k * (z - self.u_star)
        self.p = p_next
        if self.lo is not None and self.level <= self.lo[0]:
            if self.lo[0] - self.level > self.jump:
                self.lo = None      # far below what landed late: the conditions changed
            else:                   # the v^2 model overshot into the bracket's low end
                self.u_star = 0.5 * (self.lo[0] + level) - self.margin
        hard = result.kind == 'bounced' or result.v > 2.0 * self.v_target
        return {'reason': 'hard' if hard else '', 'level': self.level, 'gain': k}

    def _descent(self, level, result):
        """A boundary estimate that lies above the true one, from an on-time
        landing coming down from a harder one (None: none applies; it is used
        where it lies above the linear model's).

        Far above the boundary ``v^2`` grows faster than ``c (u - u*)``
        (hoffmann2003, lqr: 0.011 m^2/s^2 per V at the boundary, 0.03 at
        +40 V), and on a plant unlike the design ``c`` itself differs, so the
        linear model can place the boundary volts or tens of volts too low,
        where the next event falls short (on seed 000's rig a miss the
        recovery cannot catch).  ``v^2`` is convex in the level, so the secant
        through the last on-time landing above this one meets zero above the
        boundary; without one, from a landing beyond ``_FAR_SPEED``, a share
        of the linear model's surplus.  Under noise the secant needs the two
        ``v^2`` apart by ``_SECANT_SIGMAS`` of their scatter."""
        if result.kind != 'on_time':
            return None
        v = result.v
        if self._above is not None and self._above[0] > level:
            u1, v1 = self._above
            dv2 = v1 * v1 - v * v
            if dv2 > _SECANT_SIGMAS * math.sqrt(2.0) * self.cal.v2_sigma and dv2 > 0.0:
                return level - v * v * (u1 - level) / dv2
        if v > _FAR_SPEED:
            return level - _FAR_SHARE * v * v / self.cal.c
        return None

    def state(self):
        """JSON-ready state (for a supervisor's state file)."""
        return {'u_star': self.u_star, 'p': self.p, 'jump': self.jump, 'lo': self.lo,
                'hi': self.hi, 'short_from': self._short_from, 'step': self._step,
                'above': self._above}

    def restore(self, state):
        """Continue from :meth:`state`."""
        self.u_star, self.p, self.jump = (float(state[k]) for k in ('u_star', 'p', 'jump'))
        self.lo, self.hi = (None if state[k] is None else tuple(state[k]) for k in ('lo', 'hi'))
        self._short_from, self._step = state['short_from'], state['step']
        self._above = None if state.get('above') is None else tuple(state['above'])


def calibrate(run, supply, late, v_probe=0.1, seeds=0, iterations=16):
    """:class:`Calibration` of a loop on its design model by simulation.

    ``run(level, seed)`` runs one event at a constant preset ``level`` (V)
    (``seed`` None: no sensor noise) and returns ``(v, travel)``: |impact
    velocity| (m/s) and travel time (s), None where it did not land.  ``u*``
    is bisected between 0 and ``supply`` for the lowest level that lands
    within ``late`` s; ``c`` comes from the level where the impact reaches
    about ``v_probe``; with ``seeds`` > 0 the scatter of ``v^2`` over that
    many noisy events near ``u*`` is measured too.
    """
    def on_time(level):
        v, travel = run(level, None)
        return v is not None and travel is not None and travel <= late
    lo, hi = 0.0, supply
    if not on_time(hi):
        raise ValueError(f'no preset up to the {supply} V supply lands within {late * 1e3} ms')
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if on_time(mid) else (mid, hi)
    u_star = hi
    step = 1.0
    while True:            # a probe far enough above u* that v^2 is linear in it
        v, _ = run(u_star + step, None)
        if v is None or v >= v_probe or u_star + 2.0 * step > supply:
            break
        step *= 2.0
    v, _ = run(u_star + step, None)
    v0, travel = run(u_star, None)
    c = (v * v - v0 * v0) / step
    if not c > 0.0:
        raise ValueError(f'the impact does not grow with the preset above {u_star:.2f} V')
    sigma = 0.0
    if seeds:
        level = u_star + v_probe ** 2 / (2.0 * c)
        v2 = [(run(level, seed)[0] or 0.0) ** 2 for seed in range(seeds)]
        mean = sum(v2) / len(v2)
        sigma = math.sqrt(sum((x - mean) ** 2 for x in v2) / max(len(v2) - 1, 1))
    return Calibration(u_star, c, sigma, travel, v0)
