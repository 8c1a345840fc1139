"""The inner loop on the wire of CONTRACT.md, free of ROS.

What ``controller_node`` (lock-step, over DDS) and ``realtime_loop`` (one
process next to the I/O) share: the controller core and its
:class:`ValveEventRunner`, the checks of measurements, valve commands and
feedforward (each rejection counted per cause), when a commanded or
automatic event starts, and the bookkeeping of finished events.  The nodes
only move messages and parameters.
"""

import math
import time
from collections import Counter

from emv_common.parameters import Spec, finite, one_of
from emv_common.schema import MEASUREMENT, FieldError
from emv_controller.estimators import ESTIMATORS
from emv_controller.registry import (AUTO, OWN_OBSERVER, available, find_core,
                                     make_controller)
from emv_controller.valve_event import ValveEventRunner, WrongState
from emv_plant.models import make_model
from emv_plant.parameters import SHARED

__all__ = ['InnerLoop', 'PARAMETERS', 'Rejected', 'event_name']

PARAMETERS = (
    Spec('controller', 'lqr', ' | '.join(sorted(available())) + ' | package.module:Class',
         lambda x: isinstance(x, str) and find_core(x) is not None,   # its error names it
         'inner-loop controller core: a registered name (emv_controller.interface) or a class'),
    SHARED['model']._replace(description='actuator model the controller designs itself for'),
    Spec('estimator', AUTO, ' | '.join((AUTO, OWN_OBSERVER) + tuple(sorted(ESTIMATORS))),
         one_of(AUTO, OWN_OBSERVER, *ESTIMATORS),
         f"state estimate of the inner loop: {OWN_OBSERVER} = the controller's paper's own "
         f"observer; ekf / kalman fuse position, currents and flux (cores that take an "
         f"estimator: lqr); "
         f"{AUTO} = ekf where the controller takes it, its own observer elsewhere"),
    SHARED['sample_time']._replace(description='sample period (must match the plant)'),
    SHARED['supply_voltage']._replace(description='voltage limit of the commands'),
    SHARED['initial_state']._replace(description='seat the armature starts on'),
    Spec('auto_cycles', 0, 'integer >= 0', lambda x: type(x) is int and x >= 0,
         'standalone: run this many alternating events (0 = wait for valve commands)'),
    Spec('auto_interval', 0.01, '(0, 10] s', finite(0.0, 10.0, lo_open=True),
         'standalone: plant time from the start or an event\'s end to the next event'),
    Spec('max_event_samples', 200, 'integer in [10, 100000]',
         lambda x: type(x) is int and 10 <= x <= 100000,
         'an event that has not landed after this many samples is a miss'),
    Spec('compiled', True, 'true | false', one_of(True, False),
         'numba kernels where they exist (lqr with the ekf, posflux; models hoffmann2003 '
         'and peterson2006): the same commands to the bit, about 15x faster for lqr'),
    Spec('post_landing_samples', 20, 'integer in [0, 10000]',
         lambda x: type(x) is int and 0 <= x <= 10000,
         'samples recorded after landing before the event ends'),
    Spec('resistance_compensation', True, 'true | false', one_of(True, False),
         "add (R_hat - R) i to every voltage, R_hat each coil's resistance measured in its "
         'holds between events (emv_controller.coil_resistance): a hot or cold coil '
         "follows the design's dynamics; false: measured and reported only"),
)
# a reference may aim this far (m) past a seat, no further; a measured
# position further out is a sensor fault
_Y_R_MARGIN = 1.0e-3


def event_name(event):
    """'open' (-1) or 'close' (+1)."""
    return 'open' if event < 0 else 'close'


class Rejected(ValueError):
    """An input the inner loop does not take; ``cause`` names why (counted)."""

    def __init__(self, cause, text):
        super().__init__(text)
        self.cause = cause


class InnerLoop:
    """Controller core, event runner and the wire rules around them.

    ``p`` holds checked :data:`PARAMETERS` (``supply_voltage`` 0 is resolved to
    the model's rig supply); ``log(level, text)`` takes warnings and errors.
    Every method that refuses an input raises :class:`Rejected` after counting
    it in :attr:`rejected`.
    """

    def __init__(self, p, log, command_delay=0, measurement_delay=0):
        model = make_model(p['model'])
        supply = p['supply_voltage'] or model.default_supply
        self.params = dict(p, supply_voltage=supply)
        self.log = log
        t0 = time.monotonic()
        cls = find_core(p['controller'])
        self.compiled = p['compiled'] and getattr(cls, 'has_kernels', False)
        # the hardware's command and measurement delays, where the core predicts
        # over them (else it runs as in lock-step; posflux holds soft landings
        # under a sample of either)
        takes = getattr(cls, 'takes_command_delay', False) and p['estimator'] != OWN_OBSERVER
        self.command_delay = command_delay if takes else 0
        self.measurement_delay = measurement_delay if takes else 0
        options = {name: delay for name, delay in (('command_delay', self.command_delay),
                                                   ('measurement_delay', self.measurement_delay))
                   if delay}
        try:
            core = make_controller(p['controller'], model, p['sample_time'], supply,
                                   p['estimator'],
                                   **(dict(options, compiled=True) if self.compiled else options))
        except ValueError as err:
            if not self.compiled:
                raise
            log('warning', f'no compiled kernels here ({err}): the pure-Python reference runs')
            self.compiled = False
            core = make_controller(p['controller'], model, p['sample_time'], supply,
                                   p['estimator'], **options)
        self.runner = ValveEventRunner(core, 1 if p['initial_state'] == 'closed' else -1,
                                       p['max_event_samples'], p['post_landing_samples'],
                                       resistance_compensation=p['resistance_compensation'])
        self.design_time = time.monotonic() - t0
        self.rejected = Counter()
        self.events = 0
        self.plant_restarts = 0
        self.synced = False       # seat taken from the first measured position
        #: (cycle, event, n_start) of a commanded event not yet started
        self.pending = None
        self._new_plant = False   # restarted, its first event not yet started
        self._auto_left = p['auto_cycles']
        self._auto_at = 0   # the first event releases at t = 0 (the papers' idealisation)

    def reject(self, cause, text):
        """Count a refused input and raise :class:`Rejected`."""
        self.rejected[cause] += 1
        raise Rejected(cause, text)

    def ready_summary(self):
        """Design summary for the readiness status."""
        core = self.runner.core
        return {'controller': core.name, 'model': core.model.name,
                'sample_time': self.params['sample_time'],
                'supply_voltage': self.params['supply_voltage'],
                'hold_voltage': self.runner.u_hold, 'design_time': self.design_time,
                'compiled': self.compiled, 'command_delay': self.command_delay,
                'measurement_delay': self.measurement_delay}

    def coil_status(self):
        """The coils' resistances as measured in their holds, for /diagnostics
        (``coil_resistance.*``) and the run's summary."""
        c = self.runner.coils
        return {'lower': c.resistance[0], 'upper': c.resistance[1], 'design': c.design,
                'holds': c.holds, 'rejected': c.rejected,
                'compensation': self.runner.resistance_compensation}

    def describe(self):
        """One line: what runs, for the start-up log."""
        core = self.runner.core
        return (f"controller {core.name} ({core.reference}) on model {core.model.name}, "
                f"supply {self.params['supply_voltage']} V, hold {self.runner.u_hold:.3g} V, "
                f"designed in {self.design_time:.2f} s{', compiled' if self.compiled else ''}"
                + (', gas-force steps fed forward' if self.runner.force_steps else
                   f', no gas-force step feedforward ({self.runner.force_steps_off})'
                   if self.runner.force_steps_off else ''))

    # -- measurements ---------------------------------------------------------

    def check(self, m):
        """Refuse a measurement tuple that is not finite, beyond the seats or not
        at a sample index."""
        if not all(map(math.isfinite, m[:5])):
            self.reject('non_finite', f'measurement {m}')
        n = m[MEASUREMENT.i_n]
        if abs(m[MEASUREMENT.i_y]) > self.runner.core.model.y_seat + _Y_R_MARGIN or n != int(n):
            # beyond the seats (the stroke's mechanical end) or not a sample index
            self.reject('out_of_range', f'measurement {m}')

    def resync(self, y):
        """First sample after our start or the plant's restart: seat from the
        position ``y``.  Returns an aborted event's record or None."""
        restarted = self.synced
        self.synced = True
        record = self.runner.resync(y)
        if restarted:
            # a release commanded for a later sample counts the old plant's samples;
            # one for sample 0 is the new plant's first event
            if self.pending is not None and self.pending[2] > 0:
                self.pending = None
            self._new_plant = True
            self.plant_restarts += 1
            self.log('error', 'the plant restarted (sample 0 again): '
                     f"{'event aborted, ' if record else ''}seat {self.runner.seat:+d} "
                     'from the measured position')
        elif self.runner.seat != (1 if self.params['initial_state'] == 'closed' else -1):
            self.log('warning', f'armature found at seat {self.runner.seat:+d} '
                     f"(0 = neither), not {self.params['initial_state']}")
        return record

    def step(self, m):
        """Voltages ``(u_l, u_u)`` for checked measurement ``m``, and the record of
        an event that ended with it (or None).  A failing core gives 0 V on both
        coils and hands the event to the recovery (counted as
        ``controller_error``, logged naming the core): never NaN to hardware."""
        n = int(m[MEASUREMENT.i_n])
        self._start_pending(n)
        out = self.runner.step(n, *m[1:])
        err = self.runner.take_core_error()
        if err is not None:
            self.rejected['controller_error'] += 1
            self.log('error', f"controller '{self.params['controller']}' failed at sample {n}: "
                     f'{type(err).__name__}: {err}; coils off, the recovery catches the armature')
        return out

    def _start_pending(self, n):
        if self.runner.busy:
            return
        if self.pending is None and self._auto_left and n >= self._auto_at:
            self._auto_left -= 1
            # away from the seat it is on (a miss caught on the seat it left: again)
            self.pending = (self.events, -(self.runner.seat or self.runner.last_event), n)
        if self.pending is not None and n >= self.pending[2]:
            cycle, event, n_start = self.pending
            self.pending = None
            if n > n_start:
                self.rejected['late_valve_command'] += 1
                self.log('warning', f'valve command for sample {n_start} started at {n}')
            self._new_plant = False
            try:
                self.runner.command(cycle, event, n)
            except WrongState as err:
                self.rejected['wrong_state'] += 1
                self.log('warning', f'rejected (wrong_state): {err}')

    def finished(self, rec):
        """Count a finished event; its one-line summary."""
        self.events += 1
        self._auto_at = rec.rows[-1][1] + round(self.params['auto_interval']
                                                / self.params['sample_time'])
        line = (f"cycle {rec.cycle} {event_name(rec.event)}: "
                f"{'landed' if rec.landed else 'MISSED'}, switch k={rec.switch_index}, "
                f"y_fb={rec.y_fb * 1e3:+.3f} mm, v_fb={rec.v_fb:+.3f} m/s, {len(rec.rows)} samples")
        steps = self.runner.force_steps.get(rec.event)
        if steps is not None and steps.change is not None:
            line += (f', gas-force step: estimate {steps.change:+.2f} N at mid-stroke, preset '
                     f'{steps.offset:+.2f} V after it, {steps.persistent:+.2f} V from the next '
                     'event')
        return line

    @property
    def auto_done(self):
        """Standalone: all ``auto_cycles`` events have run."""
        return 0 < self.params['auto_cycles'] <= self.events

    # -- between events -------------------------------------------------------

    def valve_command(self, cycle, event, n_start):
        """Take the supervisor's next event (started at sample ``n_start``)."""
        # the seat is checked when the event starts: a plant restart may change it
        if self.runner.busy or event not in (-1.0, 1.0):
            self.reject('wrong_state', f'valve command {event} for cycle {cycle} while '
                        f"{'in an event' if self.runner.busy else 'holding'}"
                        f' (seat {self.runner.seat})')
        if self._new_plant and n_start > 0:
            # a restarted plant starts unheld: its first event releases at sample 0,
            # a later one is numbered for the old plant (sent before the restart
            # was seen); answering with the hold voltage till then drops the armature
            self.reject('stale_valve_command', f'valve command for cycle {cycle:.0f} at '
                        f'sample {n_start:.0f}: numbered for the plant before its restart')
        if self.pending is not None and self.pending[0] != int(cycle):
            # the supervisor moved on (it skipped that cycle: the plant restarted
            # before the release, its command is for the old plant's samples)
            self.log('warning', f'valve command for cycle {self.pending[0]} superseded '
                     f'by cycle {int(cycle)} before it started')
        self.pending = (int(cycle), int(event), int(n_start))

    def feedforward(self, event, u_pre, y_r):
        """Take the ILC's feedforward (unpacked FEEDFORWARD rows) for the next
        ``event`` of that direction."""
        supply = self.params['supply_voltage']
        limit = self.params['max_event_samples']
        reach = self.runner.core.model.y_seat + _Y_R_MARGIN
        if any(abs(u) > supply for (u,) in u_pre):
            self.reject('over_supply', f'feedforward preset beyond +/-{supply} V')
        if len(u_pre) > limit or len(y_r) > limit:
            self.reject('wrong_length', f'feedforward of {len(u_pre)} preset and '
                        f'{len(y_r)} reference samples; an event has at most {limit}')
        if any(abs(y) > reach for (y,) in y_r):
            self.reject('out_of_range', f'feedforward reference beyond +/-{reach} m')
        try:
            self.runner.set_feedforward(int(event), [u for (u,) in u_pre], [y for (y,) in y_r])
        except WrongState as err:
            self.reject('wrong_state', str(err))

    def unpack(self, contract, msg, **options):
        """``contract.unpack(msg)``; a malformed message is counted and refused."""
        try:
            return contract.unpack(msg, **options)
        except FieldError as err:
            self.reject(err.cause, str(err))
