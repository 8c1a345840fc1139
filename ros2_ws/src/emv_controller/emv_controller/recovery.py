"""Catching an armature that a miss left in mid-stroke (pure Python).

After a miss the armature swings about the spring's neutral point with the
energy it kept, decaying slowly (seed 000: about 5 % per half period).  It
cannot be pulled onto a seat from rest in the middle (the coils' force falls
off with the gap faster than any supply can make up), but it can on a swing:
whenever it has passed the middle heading for a seat, that seat's coil gets
the full supply, so its flux is up when the armature arrives near the seat,
and the other coil is emptied (:func:`~emv_controller.base.demagnetising_voltage`).
Each such pull also adds energy (the coil pulls along the motion), so a
decayed swing is pumped up until one arrives.  The landing is hard (1.4-2.5
m/s on the four models, simulated), but the armature is back on a seat and
the schedule goes on.

The pulls work on a large swing: near the middle the coils' force is a few
percent of the force near a seat, so a swing that has decayed to a couple
of millimetres is not pumped up again (seen on hoffmann2003).  So a miss is
caught on its first return swing: during every event the filter follows
the armature, and once it has gone back more than ``lost`` from the closest
it came to the target seat, heading away (it turned back short, or hit and
bounced off), the event is a miss and the catch starts at once
(:meth:`Recovery.lost`).

The position comes from the sensor through an alpha-beta filter, so the
recovery depends on no controller core.  A heading changes only when the
filtered velocity points the other way by more than ``deadband``, so noise
at the swing's turning points does not flip the pull.
"""

import math

from emv_controller.base import demagnetising_voltage, hold_flux

__all__ = ['Recovery']


class Recovery:
    """Pull a mid-stroke armature onto the seat it swings towards.

    Parameters
    ----------
    model : emv_plant ActuatorModel
    sample_time, supply, hold : float
        Sample period (s), supply (V) and the seat's hold voltage (V).
    capture : float
        Within this distance of a seat (m) and slower than ``still`` (m/s)
        for ``settle`` samples the armature counts as seated (wider than the
        position noise: the filtered estimate never rests within 10 um).
    alpha, beta : float
        Gains of the alpha-beta filter on the measured position.
    lost : float
        An event's armature that went back this far (m) from the closest it
        came to its target seat, heading away, is a miss.
    """

    def __init__(self, model, sample_time, supply, hold, capture=0.25e-3, still=0.1,
                 settle=10, alpha=0.5, beta=0.1, deadband=0.2, lost=0.8e-3):
        self.model, self.t = model, float(sample_time)
        self.supply, self.hold = float(supply), float(hold)
        self.lam_hold = hold_flux(model, self.hold)
        self.capture, self.still, self.settle = float(capture), float(still), int(settle)
        self.alpha, self.beta, self.deadband = float(alpha), float(beta), float(deadband)
        self.lost_gap = float(lost)
        self.follow(0.0, 1)

    def follow(self, y, target):
        """Start following an event from measured position ``y`` (m) to seat
        ``target`` (+1 / -1)."""
        self.y_hat, self.v_hat = float(y), 0.0
        self.heading = 1 if y > 0.0 else -1
        self.target = target
        self._closest = math.inf
        self.seat = 0
        self._near = 0

    def observe(self, y, samples=1):
        """Fold in one measured position (m), ``samples`` sample periods after
        the last one (more than one after slots a real-time loop skipped)."""
        dt = self.t * samples
        predicted = self.y_hat + self.v_hat * dt
        residual = y - predicted
        self.y_hat = predicted + self.alpha * residual
        self.v_hat += self.beta * residual / dt
        ys = self.model.y_seat
        if abs(self.y_hat) > ys:        # the seats stop it (a filter overshoots them)
            self.y_hat = math.copysign(ys, self.y_hat)
            self.v_hat = 0.0
        if self.v_hat * self.heading < -self.deadband:
            self.heading = -self.heading
        self._closest = min(self._closest, self.model.y_seat - self.target * self.y_hat)

    def off_seat(self, seat):
        """True if the followed armature is farther than ``capture`` from
        ``seat`` (+1 / -1): a landing it has bounced off."""
        return self.model.y_seat - seat * self.y_hat > self.capture

    def lost(self):
        """True once the followed armature has turned away from its target."""
        gap = self.model.y_seat - self.target * self.y_hat
        return self.heading != self.target and gap > self._closest + self.lost_gap

    def step(self, y, i_l, i_u):
        """Voltages ``(u_l, u_u)`` for one sample of the catch; :attr:`seat` is
        +1 / -1 once the armature rests on a seat (0 while it is being caught)."""
        m, t = self.model, self.t
        self.observe(y)
        target = 1 if self.y_hat > 0.0 else -1
        gap = m.y_seat - target * self.y_hat
        self._near = self._near + 1 if gap < self.capture and abs(self.v_hat) < self.still else 0
        if self._near >= self.settle:
            self.seat = target
        ys = m.y_seat
        empty_l = demagnetising_voltage(m, i_l, self.y_hat + ys, t, self.supply)
        empty_u = demagnetising_voltage(m, i_u, ys - self.y_hat, t, self.supply)
        if self.seat:
            return (self.hold, empty_u) if self.seat < 0 else (empty_l, self.hold)
        if self._near:
            # settling on a seat: its coil, pulled at the full supply, carries
            # far more than the hold flux, and the hold voltage alone would
            # take the seated coil's time constant (0.12 s on peterson2006) to
            # shed it; the next release would fight it.  Dead-beat to the hold
            # flux instead (seed 002 Eq. (19) from the current at the seat),
            # never above the hold voltage: it sheds flux, and a dead-beat rise
            # that a real-time loop held over skipped slots, from the flux of a
            # current read as if at the seat, drove a coil past the driver's
            # current trip under load
            i = i_l if target < 0 else i_u
            u = (self.lam_hold - m.flux_from_current(i, 0.0)) / t + m.coil_resistance() * i
            u = min(max(u, -self.supply), self.hold)
            return (u, empty_u) if target < 0 else (empty_l, u)
        # heading for a seat: pull with its coil from the far turning point on,
        # so its flux is up (its L/R is about a millisecond) when the armature nears
        return (self.supply, empty_u) if self.heading < 0 else (empty_l, self.supply)
