"""controller_node: the fast inner loop on the wire of CONTRACT.md.

Every /emv/measurement sample n is answered with /emv/voltage_command n.
Between events the occupied seat's coil holds the armature; a valve event
starts on /emv/valve_command (from the ILC supervisor) or, standalone, every
``auto_interval`` seconds of plant time for ``auto_cycles`` events.  Each
finished event is published on /emv/event_record with a one-line summary
in the log.  Feedforward arrives on /emv/feedforward between events.

Run: ``ros2 run emv_controller controller_node --ros-args -p controller:=lqr``.
"""

import math
import sys
import time
from collections import Counter

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from emv_controller.estimators import ESTIMATORS
from emv_controller.registry import AUTO, CONTROLLERS, ESTIMATING, OWN_OBSERVER, make_controller
from emv_controller.valve_event import ValveEventRunner, WrongState
from emv_plant.contract import (EMV_QOS, EVENT_RECORD, FEEDFORWARD, FieldError, MEASUREMENT,
                                VALVE_COMMAND, VOLTAGE_COMMAND)
from emv_plant.diagnostics import attach_diagnostics
from emv_plant.lockstep import ArrayPublisher, array_subscription
from emv_plant.models import MODELS, make_model
from emv_plant.node_tools import declare_specs, run_node, wall_timer
from emv_plant.parameters import Spec, check_specs, finite, one_of
from emv_plant.readiness import announce_ready

__all__ = ['ControllerNode', 'PARAMETERS', 'main']

PARAMETERS = (
    Spec('controller', 'lqr', ' | '.join(sorted(CONTROLLERS)), one_of(*CONTROLLERS),
         'inner-loop controller (paper)'),
    Spec('model', 'hoffmann2003', ' | '.join(sorted(MODELS)), one_of(*MODELS),
         'actuator model the controller designs itself for'),
    Spec('estimator', AUTO, ' | '.join((AUTO, OWN_OBSERVER) + tuple(sorted(ESTIMATORS))),
         one_of(AUTO, OWN_OBSERVER, *ESTIMATORS),
         f"state estimate of the inner loop: {OWN_OBSERVER} = the controller's paper's own "
         f"observer; ekf / kalman fuse position, currents and flux ({', '.join(ESTIMATING)}); "
         f"{AUTO} = ekf where the controller takes it, its own observer elsewhere"),
    Spec('sample_time', 1.0e-4, '(0, 0.01] s', finite(0.0, 0.01, lo_open=True),
         'sample period (must match the plant)'),
    Spec('supply_voltage', 0.0, '(0, 1000] V, or 0 for the model\'s rig supply',
         finite(0.0, 1000.0), 'voltage limit of the commands'),
    Spec('initial_state', 'closed', 'closed | open', one_of('closed', 'open'),
         'seat the armature starts on'),
    Spec('auto_cycles', 0, 'integer >= 0', lambda x: type(x) is int and x >= 0,
         'standalone: run this many alternating events (0 = wait for valve commands)'),
    Spec('auto_interval', 0.01, '(0, 10] s', finite(0.0, 10.0, lo_open=True),
         'standalone: plant time from the start or an event\'s end to the next event'),
    Spec('max_event_samples', 200, 'integer in [10, 100000]',
         lambda x: type(x) is int and 10 <= x <= 100000,
         'an event that has not landed after this many samples is a miss'),
    Spec('post_landing_samples', 20, 'integer in [0, 10000]',
         lambda x: type(x) is int and 0 <= x <= 10000,
         'samples recorded after landing before the event ends'),
    Spec('wait_for_supervisor', False, 'true | false', one_of(True, False),
         'between events answer no measurement until the next valve command (so a '
         'supervised lock-step run releases at the samples it commands, e.g. t = 0)'),
    Spec('measurement_timeout', 0.5, '(0, 60] s (wall clock)', finite(0.0, 60.0, lo_open=True),
         'no measurement for this long: abort an event, coils safe (only a holding coil on)'),
)
_LOG_THROTTLE = 1.0
# a reference may aim this far (m) past a seat, no further; a measured
# position further out is a sensor fault
_Y_R_MARGIN = 1.0e-3


def _event_name(event):
    return 'open' if event < 0 else 'close'


class ControllerNode(Node):
    """Translate between the wire and :class:`ValveEventRunner`."""

    def __init__(self, **node_kwargs):
        super().__init__('controller_node', **node_kwargs)
        p = check_specs(PARAMETERS, declare_specs(self, PARAMETERS))
        model = make_model(p['model'])
        supply = p['supply_voltage'] or model.default_supply
        self.params = dict(p, supply_voltage=supply)
        t0 = time.monotonic()
        core = make_controller(p['controller'], model, p['sample_time'], supply,
                               p['estimator'])
        design_time = time.monotonic() - t0
        self.runner = ValveEventRunner(core, 1 if p['initial_state'] == 'closed' else -1,
                                       p['max_event_samples'], p['post_landing_samples'])
        self.rejected = Counter()
        self.events = 0
        self.plant_restarts = 0
        self._synced = False      # seat taken from the first measured position
        self._last_n = -1
        self._last_cmd = None
        self._pending = None      # (cycle, event, n_start) of a commanded event
        self._withheld = None     # measurement not answered while waiting for a command
        self._auto_left = p['auto_cycles']
        self._auto_at = 0   # the first event releases at t = 0 (the papers' idealisation)
        # raw CDR on the fast lock-step path (emv_plant.lockstep), messages otherwise
        self._cmd_pub = ArrayPublisher(self, VOLTAGE_COMMAND, EMV_QOS)
        self._rec_pub = self.create_publisher(Float64MultiArray, EVENT_RECORD.topic, EMV_QOS)
        array_subscription(self, MEASUREMENT, self._on_measurement, EMV_QOS)
        # feedforward before valve command: executors take ready subscriptions in
        # creation order, and the supervisor's feedforward belongs to the event its
        # next valve command starts (else, arriving together, it came one event late)
        self.create_subscription(Float64MultiArray, FEEDFORWARD.topic, self._on_feedforward,
                                 EMV_QOS)
        self.create_subscription(Float64MultiArray, VALVE_COMMAND.topic, self._on_valve_command,
                                 EMV_QOS)
        self._last_seen = time.monotonic()
        self._timed_out = False
        wall_timer(self, p['measurement_timeout'] / 2.0, self._on_watchdog)
        self.diagnostics = attach_diagnostics(self, self.status)
        self.get_logger().info(f"controller {core.name} ({core.reference}) on model "
                               f"{model.name}, supply {supply} V, hold {self.runner.u_hold:.3g} V, "
                               f"designed in {design_time:.2f} s")
        announce_ready(self, controller=core.name, model=model.name,
                       sample_time=p['sample_time'], supply_voltage=supply,
                       hold_voltage=self.runner.u_hold, design_time=design_time)

    def _reject(self, cause, text):
        self.rejected[cause] += 1
        self.get_logger().warning(f'rejected ({cause}, {self.rejected[cause]} so far): {text}',
                                  throttle_duration_sec=_LOG_THROTTLE)

    def _on_measurement(self, msg):
        try:
            m = MEASUREMENT.unpack(msg, finite=False)
        except FieldError as err:
            return self._reject(err.cause, err)
        n = m[MEASUREMENT.i_n]
        self._last_seen = time.monotonic()
        self._timed_out = False
        if not all(map(math.isfinite, m[:5])):
            return self._reject('non_finite', f'measurement {m}')
        if abs(m[MEASUREMENT.i_y]) > self.runner.core.model.y_seat + _Y_R_MARGIN or n != int(n):
            # beyond the seats (the stroke's mechanical end) or not a sample index
            return self._reject('out_of_range', f'measurement {m}')
        if not self._synced or (n == 0 and self._last_n > 0):
            self._resync(m)
        if n == self._last_n:           # the plant re-published: our command was lost
            self._cmd_pub.publish(self._last_cmd)
            return
        if n < self._last_n:
            return self._reject('stale', f'measurement {n} after {self._last_n}')
        if self.params['wait_for_supervisor'] and self._pending is None and \
                not self.runner.busy:
            # between events the lock-step plant waits for the supervisor's next
            # command, so its release sample is the same on any machine
            self._withheld = msg
            return
        self._last_n = n
        self._start_pending(int(n))
        try:
            (u_l, u_u), record = self.runner.step(int(n), *m[1:])
        except FloatingPointError as err:
            # never pass NaN to hardware: both coils off, counted and reported
            self.get_logger().error(f'controller failed at sample {n}: {err}; coils off')
            self.rejected['controller_error'] += 1
            (u_l, u_u), record = (0.0, 0.0), None
        self._last_cmd = (n, u_l, u_u)
        self._cmd_pub.publish(self._last_cmd)
        if record is not None:
            self._publish_record(record)

    def _resync(self, m):
        """First sample after our start or the plant's restart: seat from the position."""
        restarted = self._synced
        self._synced = True
        record = self.runner.resync(m[MEASUREMENT.i_y])
        self._last_n, self._last_cmd = -1, None
        if restarted:
            # a release commanded for a later sample counts the old plant's samples;
            # one for sample 0 is the new plant's first event
            if self._pending is not None and self._pending[2] > 0:
                self._pending = None
            self.plant_restarts += 1
            self.get_logger().error('the plant restarted (sample 0 again): '
                                    f"{'event aborted, ' if record else ''}seat "
                                    f'{self.runner.seat:+d} from the measured position')
        elif self.runner.seat != (1 if self.params['initial_state'] == 'closed' else -1):
            self.get_logger().warning(f'armature found at seat {self.runner.seat:+d} '
                                      f"(0 = neither), not {self.params['initial_state']}")
        if record is not None:
            self._publish_record(record)

    def status(self):
        """Counters for /diagnostics."""
        return {'sample': self._last_n, 'seat': self.runner.seat, 'in_event': self.runner.busy,
                'events': self.events, 'plant_restarts': self.plant_restarts,
                'rejected': dict(self.rejected),
                'fault': f"no measurement for {self.params['measurement_timeout']} s"
                if self._timed_out else ''}

    def _on_watchdog(self):
        if self._timed_out or self._last_n < 0:
            return
        if time.monotonic() - self._last_seen < self.params['measurement_timeout']:
            return
        self._timed_out = True
        record = self.runner.abort()
        u_l, u_u = self.runner.safe_voltages()
        self.get_logger().error(
            f"no measurement for {self.params['measurement_timeout']} s after sample "
            f"{self._last_n}: {'event aborted, ' if record else ''}coils safe "
            f'(u_l = {u_l:.3g} V, u_u = {u_u:.3g} V)')
        self._cmd_pub.publish((self._last_n + 1, u_l, u_u))
        if record is not None:
            self._publish_record(record)

    def _start_pending(self, n):
        if self.runner.busy:
            return
        if self._pending is None and self._auto_left and n >= self._auto_at:
            self._auto_left -= 1
            self._pending = (self.events, -self.runner.last_event, n)
        if self._pending is not None and n >= self._pending[2]:
            cycle, event, n_start = self._pending
            self._pending = None
            if n > n_start:
                self.rejected['late_valve_command'] += 1
                self.get_logger().warning(f'valve command for sample {n_start} started at {n}')
            try:
                self.runner.command(cycle, event, n)
            except WrongState as err:
                self._reject('wrong_state', err)

    def _publish_record(self, rec):
        self.events += 1
        self._rec_pub.publish(EVENT_RECORD.pack(rec.header(), rec.rows))
        self._auto_at = rec.rows[-1][1] + round(self.params['auto_interval']
                                                / self.params['sample_time'])
        self.get_logger().info(
            f"cycle {rec.cycle} {_event_name(rec.event)}: "
            f"{'landed' if rec.landed else 'MISSED'}, switch k={rec.switch_index}, "
            f"y_fb={rec.y_fb * 1e3:+.3f} mm, v_fb={rec.v_fb:+.3f} m/s, {len(rec.rows)} samples")

    def _on_valve_command(self, msg):
        try:
            cycle, event, n_start = VALVE_COMMAND.unpack(msg)
        except FieldError as err:
            return self._reject(err.cause, err)
        # the seat is checked when the event starts: a plant restart may change it
        if self.runner.busy or event not in (-1.0, 1.0):
            return self._reject('wrong_state', f'valve command {event} for cycle {cycle} while '
                                f"{'in an event' if self.runner.busy else 'holding'}"
                                f' (seat {self.runner.seat})')
        if self._pending is not None and self._pending[0] != int(cycle):
            # the supervisor moved on (it skipped that cycle: the plant restarted
            # before the release, its command is for the old plant's samples)
            self.get_logger().warning(f'valve command for cycle {self._pending[0]} superseded '
                                      f'by cycle {int(cycle)} before it started')
        self._pending = (int(cycle), int(event), int(n_start))
        if self._withheld is not None:
            msg, self._withheld = self._withheld, None
            self._on_measurement(msg)

    def _on_feedforward(self, msg):
        try:
            (cycle, event), u_pre, y_r = FEEDFORWARD.unpack(msg)
            supply = self.params['supply_voltage']
            if any(abs(u) > supply for (u,) in u_pre):
                raise FieldError('over_supply', f'feedforward preset beyond +/-{supply} V')
            limit = self.params['max_event_samples']
            if len(u_pre) > limit or len(y_r) > limit:
                raise FieldError('wrong_length', f'feedforward of {len(u_pre)} preset and '
                                 f'{len(y_r)} reference samples; an event has at most {limit}')
            reach = self.runner.core.model.y_seat + _Y_R_MARGIN
            if any(abs(y) > reach for (y,) in y_r):
                raise FieldError('out_of_range', f'feedforward reference beyond +/-{reach} m')
            self.runner.set_feedforward(int(event), [u for (u,) in u_pre], [y for (y,) in y_r])
        except (FieldError, WrongState) as err:
            self._reject(getattr(err, 'cause', 'wrong_state'), err)


def main(args=None):
    """Entry point of the ``controller_node`` executable."""
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
