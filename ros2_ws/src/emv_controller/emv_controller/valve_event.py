"""The valve-event state machine of the controller node (pure Python).

hold -> (valve command) -> event: release, preset / open loop, feedback,
landed -> hold on the new seat.  While holding, the coil of the occupied
seat gets the model's hold voltage and the other none.  An event runs its
core (mirrored for closing) on wire samples and records every sample; it
ends ``post_samples`` after the core reports ``landed`` (a miss, caught, if
the armature has bounced off the seat by then), or as a miss after
``max_samples``, or as soon as the armature turns away from its target (it
fell short, or hit and bounced off).  A miss that leaves the armature off
the target seat is caught on a seat within the same event (phase
``recover``, :class:`emv_controller.recovery.Recovery`), so the next event
starts from a seat; an event commanded while the seat is unknown catches
the armature first.  Feedforward is kept per direction and taken at the start of the next
event of that direction, never inside one.

Every voltage leaves with the coil's resistive drop corrected, ``u + (R_hat
- R) i`` (``R`` the design's resistance, ``R_hat`` the coil's as measured in
its holds, :class:`emv_controller.coil_resistance.HeldCoils`, ``i`` the
sample's current): a hot or cold coil then follows the design's electrical
dynamics, ``dphi/dt = u - R i``, so the core, its estimator and the
learner, all designed on the design model, meet the coil they were designed
for; a hold carries the design's holding current and a release starts from
the design's flux.
"""

import math

from emv_common.schema import EVENT_RECORD
from emv_controller.base import Feedforward, Mirrored, PHASES, Sample, hold_voltage, seat_of
from emv_controller.coil_resistance import HeldCoils, corrected
from emv_controller.force_steps import ForceSteps, design_for
from emv_controller.recovery import Recovery

__all__ = ['EventRecord', 'ValveEventRunner', 'WrongState']

OPEN, CLOSE = -1, 1
_ROW, _HEADER = EVENT_RECORD.samples.row, EVENT_RECORD.header.row
# the record's core signals (after the phase), positions or velocities: mirrored
# back for closing events
_NO_SIGNALS = dict.fromkeys(EVENT_RECORD.samples.fields[EVENT_RECORD.samples.i_phase + 1:],
                            math.nan)


class WrongState(ValueError):
    """A valve command or feedforward that does not fit the current state."""


class EventRecord:
    """One finished event: header values and per-sample rows (wire coordinates)."""

    def __init__(self, cycle, event, n_release):
        self.cycle, self.event, self.n_release = cycle, event, n_release
        self.switch_index = -1
        self.y_fb = self.v_fb = math.nan
        self.landed = False
        #: k at which a miss started to be caught (-1: no recovery)
        self.recover_index = -1
        #: seat the event ended on (+1 / -1; 0: unknown, nothing held)
        self.seat = 0
        #: each coil's resistance correction (Ohm): the rows' voltages are the
        #: core's plus ``dr i``
        self.dr = (0.0, 0.0)
        self.rows = []

    def header(self):
        return _HEADER(cycle=float(self.cycle), event=float(self.event),
                       n_release=float(self.n_release), switch_index=float(self.switch_index),
                       y_fb=self.y_fb, v_fb=self.v_fb, landed=float(self.landed),
                       recover_index=float(self.recover_index), seat=float(self.seat),
                       dr_l=self.dr[0], dr_u=self.dr[1])


class ValveEventRunner:
    """Hold / event logic around one controller core.

    Parameters
    ----------
    core : EventController
        Opening-direction core; closing events run it through :class:`Mirrored`.
    initial_seat : int
        +1 (upper, closed) or -1 (lower, open); 0 after a miss (seat unknown).
    max_samples, post_samples : int
        Event length limit (a miss beyond it) and samples recorded after landing.
    recovery_samples : int
        Longest catch of a missed armature (samples; 0: no recovery, the
        armature is left where the miss left it).
    resistance_compensation : bool
        Correct each voltage for the coil's measured resistance (else the
        resistances are measured and reported only).
    """

    def __init__(self, core, initial_seat=1, max_samples=200, post_samples=20,
                 recovery_samples=600, resistance_compensation=True):
        self.core = core
        self.seat = initial_seat
        self.max_samples = int(max_samples)
        self.post_samples = int(post_samples)
        self.recovery_samples = int(recovery_samples)
        self.u_hold = hold_voltage(core.model)
        #: the coils' resistances, measured in their holds
        self.coils = HeldCoils(core.model, core.sample_time)
        self.resistance_compensation = bool(resistance_compensation)
        self.recovery = Recovery(core.model, core.sample_time, core.supply, self.u_hold)
        #: events whose miss was caught on a seat
        self.recoveries = 0
        self.feedforward = {OPEN: None, CLOSE: None}
        self.record = None
        #: the direction of the last event (the next alternating one is its opposite)
        self.last_event = initial_seat
        self._runner = None
        self._skip = self._last_k = None
        self._landed_at = None
        #: the exception of a failed core, until :meth:`take_core_error`
        self.core_error = None
        #: per direction, the feedforward of gas-force steps its estimator sees in
        #: flight (cores with ``force_feedforward``; designed here by simulation)
        self.force_steps = {}
        #: why a core with a force estimate has no step feedforward (else None)
        self.force_steps_off = None
        if getattr(core, 'force_feedforward', False):
            try:
                gains = design_for(core)
            except (ValueError, ArithmeticError) as err:   # the design model gives none
                self.force_steps_off = f'no design on {core.model.name}: {err}'
            else:
                self.force_steps = {OPEN: ForceSteps(gains), CLOSE: ForceSteps(gains)}

    @property
    def busy(self):
        """True inside an event."""
        return self.record is not None

    def set_feedforward(self, event, u_pre, y_r):
        """Store feedforward (wire coordinates) for the next ``event`` (+1 / -1)."""
        if event not in (OPEN, CLOSE):
            raise WrongState(f'feedforward for event {event}: must be -1 (open) or +1 (close)')
        y_r = [event * -y for y in y_r]   # the core sees the opening direction
        self.feedforward[event] = Feedforward(tuple(u_pre), tuple(y_r))

    def command(self, cycle, event, n):
        """Start ``event`` (-1 open, +1 close) at sample ``n``."""
        if self.busy:
            raise WrongState(f'valve command {event} during an event')
        if event not in (OPEN, CLOSE):
            raise WrongState(f'valve command {event}: must be -1 (open) or +1 (close)')
        if event == self.seat:
            raise WrongState(f"valve command {'close' if event > 0 else 'open'}: "
                             'the valve is already there')
        if self.force_steps:
            self.core.force_steps = self.force_steps[event]
        self.coils.end()
        self._runner = self.core if event == OPEN else Mirrored(self.core)
        self._runner.start(self.feedforward[event])
        self._skip = getattr(self.core, 'skip', None)   # optional for a plug-in core
        self._last_k = None
        self.record = EventRecord(cycle, event, n)
        self.record.dr = self.corrections()
        self.last_event = event
        self._landed_at = None
        self._follow = True           # (re)start the tracker on the first sample
        if not self.seat and self.recovery_samples:
            self.record.recover_index = 0     # armature off its seats: catch it first

    def safe_voltages(self):
        """Hold voltage on the occupied seat's coil, none on the other (before
        the resistance correction)."""
        if not self.seat:
            return 0.0, 0.0
        return (self.u_hold, 0.0) if self.seat < 0 else (0.0, self.u_hold)

    def corrections(self):
        """Each coil's resistance correction (Ohm): measured minus design, or
        none without ``resistance_compensation`` (constant within an event: the
        estimates change when a hold ends)."""
        if not self.resistance_compensation:
            return 0.0, 0.0
        return tuple(r - self.coils.design for r in self.coils.resistance)

    def applied(self, u_l, u_u, i_l, i_u):
        """``(u_l, u_u)`` corrected for the coils' measured resistances at the
        currents ``i_l``, ``i_u`` (a current that is not finite: no correction),
        within the supply."""
        (dr_l, dr_u), supply = self.corrections(), self.core.supply
        return corrected(u_l, i_l, dr_l, supply), corrected(u_u, i_u, dr_u, supply)

    def abort(self):
        """End a running event as a miss because measurements stopped: the seat is
        unknown, nothing is held.  Its record, or None outside an event."""
        self.coils.abort()
        return self._finish(landed=False, seat=0) if self.busy else None

    def resync(self, y, tolerance=2.0e-4):
        """After a restart (this node's or the plant's): end a running event as a
        miss and take the seat from the measured position ``y`` (within
        ``tolerance`` m of a seat; 0 = in flight, nothing held).  Returns the
        aborted record or None."""
        record = self.abort()
        self.seat = seat_of(y, self.core.model.y_seat, tolerance)
        if self.seat:
            self.last_event = self.seat
        return record

    def step(self, n, t, y, i_l, i_u, phi_l, phi_u):
        """Voltages ``(u_l, u_u)`` for wire sample ``n``, and the finished record or None."""
        if not self.busy:
            u = self.applied(*self.safe_voltages(), i_l, i_u)
            if self.seat:
                coil = 0 if self.seat < 0 else 1
                if not self.coils.holding:
                    self.coils.begin(coil)
                self.coils.observe(n, u[coil], (i_l, i_u)[coil], (phi_l, phi_u)[coil])
            return u, None
        rec = self.record
        k = n - rec.n_release
        if self._follow:
            self.recovery.follow(y, rec.event)
            self._follow = False
        if rec.recover_index >= 0:
            return self._recover(k, n, t, y, i_l, i_u, phi_l, phi_u)
        # slots a real-time loop skipped since the last sample (0 in lock-step)
        skipped = k - self._last_k - 1 if self._last_k is not None else 0
        self._last_k = k
        self.recovery.observe(y, 1 + skipped)
        core = self.core
        try:
            if skipped > 0 and self._skip is not None:
                self._skip(skipped)
            u_l, u_u = self._runner.update(Sample(k, t, y, i_l, i_u, phi_l, phi_u))
            if not (math.isfinite(u_l) and math.isfinite(u_u)):
                raise FloatingPointError(f'non-finite voltages ({u_l}, {u_u})')
            u_l, u_u = self.applied(u_l, u_u, i_l, i_u)
        except Exception as err:   # a core may raise anything (a plug-in's included)
            return self._core_failed(err, k, n, t, y, i_l, i_u, phi_l, phi_u)
        sig = core.signals
        mirror = -rec.event   # +1 for opening, -1 for closing
        get, nan = sig.get, math.nan
        rec.rows.append(_ROW(k=k, n=n, t=t, y=y, i_l=i_l, i_u=i_u, phi_l=phi_l, phi_u=phi_u,
                             u_l=u_l, u_u=u_u, phase=float(PHASES.index(core.phase)),
                             y_hat=mirror * get('y_hat', nan), v_hat=mirror * get('v_hat', nan),
                             y_d=mirror * get('y_d', nan), y_r=mirror * get('y_r', nan)))
        if core.phase != 'landed':
            self._landed_at = None          # (again) in flight
        elif self._landed_at is None:
            self._landed_at = k
        if self._landed_at is not None and k - self._landed_at >= self.post_samples:
            if not (self.recovery_samples and self.recovery.off_seat(rec.event)):
                return (u_l, u_u), self._finish(True, rec.event)
            # the core holds a landing the armature has bounced off: a miss, caught
            rec.recover_index = k + 1
            return (u_l, u_u), None
        if (self._landed_at is None and self.recovery.lost()) or k + 1 >= self.max_samples:
            if self.recovery_samples:
                rec.recover_index = k + 1     # caught next sample (near a seat: held there)
            else:      # left where it is; the seat as the sensor says
                return (u_l, u_u), self._finish(False, seat_of(y, core.model.y_seat))
        return (u_l, u_u), None

    def _core_failed(self, err, k, n, t, y, i_l, i_u, phi_l, phi_u):
        """The core failed at sample ``k``: both coils off this sample, the
        recovery catches the armature from the next (or, without recovery, the
        event ends as a miss).  The error waits in :attr:`core_error`."""
        self.core_error = err
        rec = self.record
        rec.rows.append(_ROW(k=k, n=n, t=t, y=y, i_l=i_l, i_u=i_u, phi_l=phi_l, phi_u=phi_u,
                             u_l=0.0, u_u=0.0, phase=float(PHASES.index('recover')),
                             **_NO_SIGNALS))
        if self.recovery_samples:
            rec.recover_index = k + 1
            return (0.0, 0.0), None
        return (0.0, 0.0), self._finish(False, seat_of(y, self.core.model.y_seat))

    def take_core_error(self):
        """The exception of the core's last failure (once), or None."""
        err, self.core_error = self.core_error, None
        return err

    def _recover(self, k, n, t, y, i_l, i_u, phi_l, phi_u):
        """One sample of catching a missed armature (phase ``recover``)."""
        rec, rc = self.record, self.recovery
        u_l, u_u = self.applied(*rc.step(y, i_l, i_u), i_l, i_u)
        rec.rows.append(_ROW(k=k, n=n, t=t, y=y, i_l=i_l, i_u=i_u, phi_l=phi_l, phi_u=phi_u,
                             u_l=u_l, u_u=u_u, phase=float(PHASES.index('recover')),
                             **{**_NO_SIGNALS, 'y_hat': rc.y_hat, 'v_hat': rc.v_hat}))
        if rc.seat:
            self.recoveries += 1
            return (u_l, u_u), self._finish(False, rc.seat)
        if k - rec.recover_index + 1 >= self.recovery_samples:
            return (0.0, 0.0), self._finish(False, 0)         # not caught: nothing held
        return (u_l, u_u), None

    def _finish(self, landed, seat):
        rec, core = self.record, self.core
        rec.landed = landed
        rec.seat = seat
        if core.switch_index is not None:
            rec.switch_index = core.switch_index
            rec.y_fb = -rec.event * core.y_fb
            rec.v_fb = -rec.event * core.v_fb
        self.seat = seat
        self.record = None
        return rec
