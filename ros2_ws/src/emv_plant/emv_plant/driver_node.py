"""driver_node: the real actuator on the wire of CONTRACT.md, in place of plant_node.

A sampling thread measures every ``sample_time`` of wall time (absolute
deadlines of :mod:`emv_plant.realtime`: a missed deadline is counted, the
slots it passed are skipped, never made up in a burst) and publishes
/emv/measurement; each
/emv/voltage_command is checked and applied at once through the PWM channels
(and direction lines), and held.  The thread keeps the sample clock
independent of how the executor schedules timers; a lock serialises it with
the command callbacks.  The safety layer (:mod:`emv_plant.safety`) acts
independently of the controller; ``true`` on the emergency-stop topic latches
it.  PWM is disabled on shutdown (Ctrl-C, SIGTERM) and on any exception (the
node then exits with code 1).  Started by the guard (:mod:`emv_plant.guard`),
the sampling loop beats its heartbeat every sample, and the node stops (code
1, trip ``guard_lost``) when the guard has died.  No truth topics, no /clock:
real time only.

Run: ``ros2 run emv_plant driver_node --ros-args --params-file config/driver.yaml``
(or ``install/emv_plant/lib/emv_plant/driver_node`` where no ``ros2`` CLI exists).
"""

import sys
import threading
import time
import traceback

from rclpy.node import Node
from std_msgs.msg import Bool, Float64MultiArray

from emv_common import wire
from emv_common.diagnostics import attach_diagnostics
from emv_common.node_tools import declare_specs, leveled_log, run_hardware_node
from emv_common.schema import EMERGENCY_STOP, FieldError, MEASUREMENT, VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS
from emv_plant.driver import PARAMETERS, Driver, check
from emv_plant.heartbeat import GuardLost, Link
from emv_plant.plant import Rejected
from emv_plant.realtime import Deadlines, LoopStats, run_loop
from emv_plant.sysfs import write_attr

__all__ = ['DriverNode', 'main']

_LOG_THROTTLE = 1.0   # s between repeated warnings of one kind


class DriverNode(Node):
    """Translate between the wire and :class:`emv_plant.driver.Driver`.

    ``write(path, value)`` writes the sysfs attributes (tests record it).
    """

    def __init__(self, write=write_attr, **node_kwargs):
        super().__init__('driver_node', **node_kwargs)
        # one line per rejection cause per second (leveled_log: not rclpy's throttle)
        self._warn = leveled_log(self, _LOG_THROTTLE)
        values = declare_specs(self, PARAMETERS)
        self.params = check(values)
        link = Link.from_environment()
        try:
            self.driver = Driver(self.params, write, log=self.get_logger().error, link=link)
        except OSError as err:   # TimeoutError included: no hardware at root
            raise ValueError(f"no bench hardware under root '{self.params['root']}' "
                             f'(pwm_chip {self.params["pwm_chip"]}, calibration channels): '
                             f'{err}') from None
        self.diagnostics = attach_diagnostics(self, self.status)
        self._meas_pub = self.create_publisher(Float64MultiArray, MEASUREMENT.topic, EMV_QOS)
        self._meas_msg = wire.message(MEASUREMENT)
        self.create_subscription(Float64MultiArray, VOLTAGE_COMMAND.topic, self._on_command,
                                 EMV_QOS)
        self.create_subscription(Bool, EMERGENCY_STOP, self._on_emergency_stop, EMV_QOS)
        self.failure = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.deadlines = Deadlines(self.params['sample_time'])
        self.loop_stats = LoopStats(self.deadlines)
        self._thread = threading.Thread(target=self._sample_loop, name='driver_sampling',
                                        daemon=True)
        p = self.params
        self.get_logger().info(
            f"driver on {p['root']}: pwmchip{p['pwm_chip']} channels {p['pwm_channel_l']} / "
            f"{p['pwm_channel_u']} at {p['pwm_period']} ns, ADC {p['adc']}, "
            f"{', '.join(self.driver.quantities)}; T = {p['sample_time']} s, limits "
            f"{p['voltage_limit']} V / {p['current_limit']} A, watchdog "
            f"{p['watchdog_timeout']} s, flux {p['flux_source']} ({self.driver.model.name}); "
            f"{'guarded (heartbeat every sample)' if link else 'no guard'}")
        self._thread.start()

    def _read(self, now, slot):
        with self._lock:
            return self.driver.read(now, slot)

    def _publish(self, m, _):
        self._meas_pub.publish(wire.pack(MEASUREMENT, m, msg=self._meas_msg))

    def _sample_loop(self):
        try:
            run_loop(self._read, _nothing, _nothing, self._publish, self.deadlines,
                     self._stop.is_set, stats=self.loop_stats)
        except Exception as err:   # the driver has switched the coils off (Driver._guard)
            if self._stop.is_set() or not self.context.ok():
                return   # shutting down (Ctrl-C): not a failure
            self.failure = err
            trace = '' if isinstance(err, GuardLost) else f'\n{traceback.format_exc()}'
            self.get_logger().error(f'driver_node stops: {type(err).__name__}: {err}{trace}')

    def _reject(self, cause, err):
        self._warn('warning', f'rejected voltage command ({cause}, '
                   f'{self.driver.rejected[cause]} so far): {err}', cause)

    def _on_command(self, msg):
        try:
            cmd = VOLTAGE_COMMAND.unpack(msg)
        except FieldError as err:
            self.driver.rejected[err.cause] += 1
            return self._reject(err.cause, err)
        try:
            with self._lock:
                self.driver.write(*cmd, time.monotonic())
        except Rejected as err:
            self._reject(err.cause, err)

    def _on_emergency_stop(self, msg):
        if msg.data:
            with self._lock:
                self.driver.emergency_stop(True)
        elif self.driver.safety.latched == 'emergency_stop':
            self._warn('warning', 'emergency stop released on the topic; it stays latched '
                       'until driver_node restarts', 'emergency_stop')

    def status(self):
        """Counters for logs and diagnostics (see :meth:`Driver.status`)."""
        return dict(self.driver.status(), **{f'loop_{k}': v for k, v in
                                             self.loop_stats.figures().items()})

    def shutdown(self):
        """Stop sampling; PWM off, lines and ADC released; the status logged once."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        with self._lock:
            errors = self.driver.close()
        line = f'driver_node: PWM disabled; status: {self.status()}'
        if errors:
            line += f'; errors while switching off: {errors}'
        if self.context.ok():
            self.get_logger().info(line)
        else:   # after Ctrl-C rclpy has shut the context down: no /rosout
            print(line, file=sys.stderr)


def _nothing(*_):
    return None


def main(args=None):
    """Entry point of the ``driver_node`` executable (exit 1 after a driver error)."""
    sys.setswitchinterval(2.0e-4)   # the sampling thread gets the GIL within 0.2 ms
    return run_hardware_node(DriverNode, args)


if __name__ == '__main__':
    sys.exit(main())
