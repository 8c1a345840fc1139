"""controller_node: the fast inner loop on the wire of CONTRACT.md.

Every /emv/measurement sample n is answered with /emv/voltage_command n.
Between events the occupied seat's coil holds the armature; a valve event
starts on /emv/valve_command (from the ILC supervisor) or, standalone, every
``auto_interval`` seconds of plant time for ``auto_cycles`` events.  Each
finished event is published on /emv/event_record with a one-line summary
in the log.  Feedforward arrives on /emv/feedforward between events.

Run: ``ros2 run emv_controller controller_node --ros-args -p controller:=lqr``.
"""

import sys
import time

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.diagnostics import attach_diagnostics
from emv_common.lockstep import ArrayPublisher, array_subscription
from emv_common.node_tools import declare_specs, leveled_log, run_node, wall_timer
from emv_common.parameters import Spec, check_specs, finite, one_of
from emv_common.readiness import announce_ready
from emv_common.schema import EVENT_RECORD, FEEDFORWARD, MEASUREMENT, VALVE_COMMAND, VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS
from emv_controller import inner_loop
from emv_controller.inner_loop import InnerLoop, Rejected

__all__ = ['ControllerNode', 'PARAMETERS', 'main']

PARAMETERS = inner_loop.PARAMETERS + (
    Spec('wait_for_supervisor', False, 'true | false', one_of(True, False),
         'between events answer no measurement until the next valve command (so a '
         'supervised lock-step run releases at the samples it commands, e.g. t = 0)'),
    Spec('measurement_timeout', 0.5, '(0, 60] s (wall clock)', finite(0.0, 60.0, lo_open=True),
         'no measurement for this long: abort an event, coils safe (only a holding coil on)'),
)
_LOG_THROTTLE = 1.0


class ControllerNode(Node):
    """Translate between the wire and :class:`emv_controller.inner_loop.InnerLoop`."""

    def __init__(self, **node_kwargs):
        super().__init__('controller_node', **node_kwargs)
        p = check_specs(PARAMETERS, declare_specs(self, PARAMETERS))
        self._log = leveled_log(self, _LOG_THROTTLE)
        self.loop = InnerLoop(p, self._log)
        self.params = self.loop.params
        self.runner = self.loop.runner
        self.rejected = self.loop.rejected
        self._last_n = -1
        self._last_cmd = None
        self._withheld = None     # measurement not answered while waiting for a command
        # raw CDR on the fast lock-step path (emv_common.lockstep), messages otherwise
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
        self.get_logger().info(self.loop.describe())
        announce_ready(self, (self._cmd_pub.pub, self._rec_pub), **self.loop.ready_summary())

    @property
    def events(self):
        """Finished events."""
        return self.loop.events


    def _rejected(self, err):
        self._log('warning', f'rejected ({err.cause}, {self.loop.rejected[err.cause]} so far): '
                  f'{err}')

    def _on_measurement(self, msg):
        loop = self.loop
        try:
            m = loop.unpack(MEASUREMENT, msg, finite=False)
            self._last_seen = time.monotonic()
            self._timed_out = False
            loop.check(m)
        except Rejected as err:
            return self._rejected(err)
        n = m[MEASUREMENT.i_n]
        if not loop.synced or (n == 0 and self._last_n > 0):
            self._resync(m)
        if n == self._last_n:           # the plant re-published: our command was lost
            self._cmd_pub.publish(self._last_cmd)
            return
        if n < self._last_n:
            loop.rejected['stale'] += 1
            return self._log('warning', f'rejected (stale): measurement {n} after {self._last_n}')
        if self.params['wait_for_supervisor'] and loop.pending is None and \
                not self.runner.busy:
            # between events the lock-step plant waits for the supervisor's next
            # command, so its release sample is the same on any machine
            self._withheld = msg
            return
        self._last_n = n
        (u_l, u_u), record = loop.step(m)
        self._last_cmd = (n, u_l, u_u)
        self._cmd_pub.publish(self._last_cmd)
        if record is not None:
            self._publish_record(record)
        # a lock-step plant answers only this command: its silence counts from here,
        # not from a measurement this node itself was slow to answer (under load a
        # 0.5 s stall of this process once aborted a landed event)
        self._last_seen = time.monotonic()

    def _resync(self, m):
        record = self.loop.resync(m[MEASUREMENT.i_y])
        self._last_n, self._last_cmd = -1, None
        if record is not None:
            self._publish_record(record)

    def status(self):
        """Counters for /diagnostics."""
        loop = self.loop
        return {'sample': self._last_n, 'seat': self.runner.seat, 'in_event': self.runner.busy,
                'events': loop.events, 'plant_restarts': loop.plant_restarts,
                'rejected': dict(loop.rejected), 'coil_resistance': loop.coil_status(),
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

    def _publish_record(self, rec):
        self._rec_pub.publish(wire.pack(EVENT_RECORD, rec.header(), rec.rows))
        self.get_logger().info(self.loop.finished(rec))

    def _on_valve_command(self, msg):
        try:
            self.loop.valve_command(*self.loop.unpack(VALVE_COMMAND, msg))
        except Rejected as err:
            return self._rejected(err)
        if self._withheld is not None:
            msg, self._withheld = self._withheld, None
            self._on_measurement(msg)

    def _on_feedforward(self, msg):
        try:
            (_, event), u_pre, y_r = self.loop.unpack(FEEDFORWARD, msg)
            self.loop.feedforward(event, u_pre, y_r)
        except Rejected as err:
            self._rejected(err)


def main(args=None):
    """Entry point of the ``controller_node`` executable."""
    return run_node(ControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
