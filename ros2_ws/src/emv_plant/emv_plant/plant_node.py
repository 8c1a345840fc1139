"""plant_node: the simulated EMV actuator on the wire of CONTRACT.md.

Lock-step (default): publish measurement n, wait for voltage command n,
integrate one sample, publish n + 1.  While no command comes (discovery, or a
controller restarting) the current measurement is re-published every
``republish_period`` (clock, truth and measurement of that sample).  Real time: a wall-clock timer integrates each sample
with the last command held; late commands are counted.

Run: ``ros2 run emv_plant plant_node --ros-args -p model:=peterson2006``
(or ``install/emv_plant/lib/emv_plant/plant_node`` where no ``ros2`` CLI exists).
"""

import sys
import time

from rcl_interfaces.msg import SetParametersResult
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node

from emv_common.diagnostics import attach_diagnostics
from emv_common.lockstep import ArrayPublisher, ClockPublisher, array_subscription
from emv_common.node_tools import declare_specs, leveled_log, run_node, wall_timer
from emv_common.parameters import ParameterError, check_one
from emv_common.readiness import announce_ready
from emv_common.schema import (CLOCK, FieldError, MEASUREMENT, PLANT_CONTACT, PLANT_TRUTH,
                               VOLTAGE_COMMAND)
from emv_common.wire import EMV_QOS
from emv_plant.models.base import SCALE_NAMES
from emv_plant.parameters import PARAMETERS, check
from emv_plant.plant import Plant, Rejected

__all__ = ['PlantNode', 'main']

_RUNTIME = ('gas_force_peak',)
_LOG_THROTTLE = 1.0   # s between repeated warnings of one kind


class PlantNode(Node):
    """Translate between the wire and :class:`emv_plant.plant.Plant`."""

    def __init__(self, **node_kwargs):
        super().__init__('plant_node', **node_kwargs)
        # one line per rejection cause per second (leveled_log: not rclpy's throttle)
        self._warn = leveled_log(self, _LOG_THROTTLE)
        self.params = check(declare_specs(self, PARAMETERS, _RUNTIME))
        self.plant = Plant(self.params)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        # raw CDR on the fast lock-step path (emv_common.lockstep), messages otherwise
        self._clock_pub = ClockPublisher(self, CLOCK, EMV_QOS)
        self._meas_pub = ArrayPublisher(self, MEASUREMENT, EMV_QOS)
        self._truth_pub = ArrayPublisher(self, PLANT_TRUTH, EMV_QOS, PublisherEventCallbacks(
            matched=self._on_truth_matched))
        self._contact_pub = ArrayPublisher(self, PLANT_CONTACT, EMV_QOS)
        realtime = self.params['mode'] == 'realtime'
        array_subscription(self, VOLTAGE_COMMAND,
                           self._on_realtime_command if realtime else self._on_command, EMV_QOS)
        self._last_progress = self.plant.sim.n
        # real time: last tick, and count / sum / sum of squares of the periods
        self._last_tick = None
        self._last_command = time.perf_counter()
        self._periods = [0, 0.0, 0.0]
        if realtime:
            wall_timer(self, self.params['sample_time'], self._on_tick)
        else:
            wall_timer(self, self.params['republish_period'], self._on_republish)
        self.diagnostics = attach_diagnostics(self, self.status)
        self.get_logger().info(
            f"model {self.params['model']} ({self.plant.model.reference}), "
            f"{self.params['mode']}, T = {self.params['sample_time']} s, supply "
            f"{self.params['supply_voltage']} V, initial {self.params['initial_state']}")
        self._publish_sample()
        announce_ready(self, (self._meas_pub.pub, self._truth_pub.pub, self._contact_pub.pub),
                       model=self.params['model'], sample_time=self.params['sample_time'],
                       mode=self.params['mode'], supply_voltage=self.params['supply_voltage'],
                       sensor_noise=self.params['sensor_noise'],
                       resistance_drift=self.params['resistance_drift'],
                       **{f'{n}_scale': self.params[f'{n}_scale'] for n in SCALE_NAMES})

    # -- wire -> plant --------------------------------------------------------

    def _unpack(self, msg):
        try:
            return VOLTAGE_COMMAND.unpack(msg)
        except FieldError as err:
            self.plant.rejected[err.cause] += 1
            self._warn_rejected(err.cause, err)
            return None

    def _warn_rejected(self, cause, err):
        self._warn('warning', f'rejected voltage command ({cause}, '
                   f'{self.plant.rejected[cause]} so far): {err}', cause)

    def _on_command(self, msg):
        cmd = self._unpack(msg)
        if cmd is None:
            return
        try:
            contacts = self.plant.command(*cmd)
        except Rejected as err:
            self._warn_rejected(err.cause, err)
            return
        if contacts is None:     # a second delivery of the command just integrated
            return
        self._publish_contacts(contacts)
        self._publish_sample()

    def _on_realtime_command(self, msg):
        cmd = self._unpack(msg)
        if cmd is None:
            return
        try:
            self.plant.hold(*cmd)
        except Rejected as err:
            self._warn_rejected(err.cause, err)
            return
        self._last_command = time.perf_counter()

    def _on_tick(self):
        now = time.perf_counter()
        if self._last_tick is not None:
            p = now - self._last_tick
            self._periods[0] += 1
            self._periods[1] += p
            self._periods[2] += p * p
        self._last_tick = now
        if now - self._last_command > self.params['command_timeout'] and \
                self.plant.held != (0.0, 0.0):
            self.plant.release()
            self.get_logger().error(f"no valid command for {self.params['command_timeout']} s: "
                                    'both coils 0 V until commands come again')
        self._publish_contacts(self.plant.tick())
        self._publish_sample()

    def _on_republish(self):
        n = self.plant.sim.n
        if n == self._last_progress:   # the whole sample, so late joiners see its truth too
            self._publish_sample()
        self._last_progress = n

    def _on_truth_matched(self, info):
        # a late joiner (a recorder) gets the sample the plant waits at at once, not
        # a republish_period later, when the run may have started without it
        if info.current_count_change > 0 and self.plant.sim.n == self._last_progress:
            self._publish_sample()

    def _on_set_parameters(self, params):
        for p in params:
            try:
                value = check_one(PARAMETERS, p.name, p.value)
            except (ParameterError, StopIteration) as err:
                return SetParametersResult(successful=False, reason=str(err))
            if p.name == 'gas_force_peak':
                self.plant.sim.gas_force_peak = value
                self.get_logger().info(f'gas_force_peak set to {value} N')
        return SetParametersResult(successful=True)

    # -- plant -> wire --------------------------------------------------------

    def _publish_contacts(self, contacts):
        for c in contacts:
            self._contact_pub.publish((c.t, c.v, float(c.seat)))
            # debug: the contact topic carries it, the supervisor's cycle line
            # reports the event's impact, and an INFO line per bounce cost the
            # composed 10 kHz loop 17 % of its time (rclpy finds the caller's
            # frame for every message it logs)
            self.get_logger().debug(f"impact on {'upper' if c.seat > 0 else 'lower'} seat "
                                    f'at t = {c.t:.6f} s, v = {c.v:+.4f} m/s')

    def _publish_sample(self):
        sim = self.plant.sim
        self._clock_pub.publish(sim.t)
        self._truth_pub.publish(sim.truth())
        self._meas_pub.publish(self.plant.measurement())

    def status(self):
        """The plant's counters and, in real time, the achieved period and jitter."""
        status = self.plant.status()
        count, total, squares = self._periods
        if count > 1:
            mean = total / count
            status['achieved_period_s'] = mean
            status['jitter_s'] = max(squares / count - mean * mean, 0.0) ** 0.5
        return status

    def report(self):
        """Log the counters (and real-time timing) once, at shutdown."""
        status = self.status()
        line = f'plant_node status: {status}'
        if self.context.ok():
            self.get_logger().info(line)
        else:   # after Ctrl-C rclpy has shut the context down: no /rosout
            print(line, file=sys.stderr)
        return status


def main(args=None):
    """Entry point of the ``plant_node`` executable."""
    return run_node(PlantNode, args, on_exit=PlantNode.report)


if __name__ == '__main__':
    sys.exit(main())
