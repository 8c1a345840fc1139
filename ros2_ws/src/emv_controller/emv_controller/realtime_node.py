"""realtime_loop: the inner loop and the hardware in one process, on one loop.

As in ros2_control, the hardware interface (:mod:`emv_plant.hardware`: the
driver's sysfs PWM + IIO, or the simulator as a real-time HIL plant) and the
controller share one thread that reads, updates and writes every sample on
absolute deadlines (:mod:`emv_plant.realtime`).  ROS carries only what
leaves the loop:

- Out: /emv/measurement and /emv/voltage_command every sample and (simulator)
  /emv/plant_truth, /emv/plant_contact and /clock go through a pipe to a
  publisher process of their own (:mod:`emv_controller.sample_publisher`:
  from a thread of this process they cost 41 % missed deadlines at 10 kHz,
  the GIL and the DDS writes it holds); a sample that finds the pipe full is
  dropped from the topics and counted (``dropped_samples``), the loop never
  waits.  Event records (one per event) go to a publisher thread here and
  are never dropped.
- Log lines: the loop thread never logs.  rclpy's logger reads the caller's
  frame and source file, about 2 ms a line (20 samples at 10 kHz; a late
  valve command's warning stalled every release for 1 ms), and a thread
  running Python slows every GIL hand-back of the loop.  A line waits in a
  queue and leaves with the next event record, or on the next sample
  outside an event.
- In: valve commands, feedforward and the emergency stop are queued by the
  executor and taken by the loop before its next sample, so the hardware
  and the controller are touched by the loop thread alone.

Loop statistics (achieved period, missed deadlines, read / update / write /
publish times) go to /diagnostics, the shutdown line and the readiness
status's successor on /diagnostics.  Started by ``run_testbench.sh
--driver`` (through the guard) and ``--realtime`` (simulator); lock-step
simulation keeps the separate controller_node.

Run: ``ros2 run emv_controller realtime_loop --ros-args -p hardware:=driver
--params-file emv_plant/config/driver.yaml -p controller:=posflux``.
"""

import os
import queue
import subprocess
import sys
import threading
import traceback
from collections import deque

from rclpy.node import Node
from std_msgs.msg import Bool, Float64MultiArray

from emv_common import wire
from emv_common.diagnostics import attach_diagnostics
from emv_common.node_tools import declare_specs, emit, leveled_log, run_hardware_node
from emv_common.parameters import Spec, check_specs, finite, one_of
from emv_common.readiness import announce_ready
from emv_common.schema import EMERGENCY_STOP, EVENT_RECORD, FEEDFORWARD, MEASUREMENT, VALVE_COMMAND
from emv_common.wire import EMV_QOS
from emv_controller import inner_loop
from emv_controller.base import CurrentLimit
from emv_controller.inner_loop import InnerLoop, Rejected
from emv_controller.sample_publisher import SampleChannel
from emv_plant.hardware import HARDWARE
from emv_plant.heartbeat import GuardLost, Link
from emv_plant.plant import Rejected as HardwareRejected
from emv_plant.realtime import SPIN, Deadlines, LoopStats, pin_to_cpu, run_loop

__all__ = ['LOOP_PARAMETERS', 'RealtimeLoopNode', 'main']

LOOP_PARAMETERS = (
    Spec('hardware', 'simulator', ' | '.join(HARDWARE), one_of(*HARDWARE),
         'the hardware interface: the simulator (a real-time HIL plant) or the driver'),
    Spec('spin_time', SPIN, '[0, 0.01] s', finite(0.0, 0.01),
         'the last stretch before each deadline that is busy-waited, not slept'),
    Spec('priority', 0, 'integer in [0, 99]', lambda x: type(x) is int and 0 <= x <= 99,
         'SCHED_FIFO priority of the loop thread (0: leave every thread as it is); the '
         'executor and the record publisher run one below it'),
    Spec('cpu', -1, 'integer in [-1, CPUs - 1]',
         lambda x: type(x) is int and -1 <= x < os.cpu_count(),
         'the CPU the loop thread and its helpers (executor, record publisher) run on '
         '(-1: any): apart from the fake device and the other processes'),
    Spec('publish_samples', True, 'true | false', one_of(True, False),
         'publish measurement and voltage command (and truth) every sample; false: only '
         'event records leave the loop (they hold every sample of an event)'),
)
# the GIL switch interval (s): another thread never holds the loop off longer
_SWITCH_INTERVAL = 5.0e-5
# the shortest sample period (s) at which the helpers share the loop's CPU: at
# 20 kHz the loop's own work (read 28-35 us, update, write, publish) fills its
# 50 us, a helper beside it never ran, and the graph never saw the loop's
# writers matched
_SHARED_CPU_PERIOD = 1.0e-4
_LOG_THROTTLE = 1.0
# share of the driver's current_limit at which the voltages stop raising the current
_CURRENT_MARGIN = 0.85


def _specs(hw_specs):
    """The hardware's parameters, then the inner loop's not named there."""
    names = {s.name for s in hw_specs}
    return tuple(hw_specs) + tuple(s for s in inner_loop.PARAMETERS if s.name not in names)


class RealtimeLoopNode(Node):
    """Hardware + inner loop on one real-time thread; the node moves messages."""

    def __init__(self, **node_kwargs):
        super().__init__('realtime_loop', **node_kwargs)
        loop_p = check_specs(LOOP_PARAMETERS, declare_specs(self, LOOP_PARAMETERS))
        hw_specs, check, make = HARDWARE[loop_p['hardware']]
        values = declare_specs(self, _specs(hw_specs))
        hw_p = check({s.name: values[s.name] for s in hw_specs})
        inner_p = check_specs(inner_loop.PARAMETERS,
                              {s.name: values[s.name] for s in inner_loop.PARAMETERS})
        self.params = dict(inner_p, **loop_p)
        #: (level, text) lines for the publisher thread to log (see the module docstring)
        self._lines = deque()
        self._log = leveled_log(self, _LOG_THROTTLE, sink=self._hand_off)
        # (the driver's command and measurement delays: the controller predicts over them)
        self.loop = InnerLoop(inner_p, self._log, hw_p.get('command_delay', 0),
                              hw_p.get('measurement_delay', 0))
        link = Link.from_environment() if loop_p['hardware'] == 'driver' else None
        self.hardware = make(hw_p, lambda text: self._hand_off('error', text), link)
        self.simulated = hasattr(self.hardware, 'truth')
        self.deadlines = Deadlines(inner_p['sample_time'], spin=loop_p['spin_time'])
        self.stats = LoopStats(self.deadlines)
        self.failure = None
        self.hardware_rejected = 0
        # below the driver's current trip, which latches the coils off for the rest
        # of the run: the recovery's full-supply pull (and a core) once reached it
        core = self.loop.runner.core
        self._limit = CurrentLimit(core.model, inner_p['sample_time'], core.supply,
                                   _CURRENT_MARGIN * hw_p['current_limit']) \
            if 'current_limit' in hw_p else None
        #: samples whose voltage the current limit lowered
        self.current_limited = 0
        self._inbox = deque()                      # callables for the loop thread
        # never dropped; the publisher thread blocks on it, so it wakes (and takes
        # the GIL from the loop) once per event, not on a polling period
        self._records = queue.SimpleQueue()
        self._rec_pub = self.create_publisher(Float64MultiArray, EVENT_RECORD.topic, EMV_QOS)
        self.samples, self._sample_proc = None, None
        if loop_p['publish_samples']:
            self.samples, self._sample_proc = _start_sample_publisher(
                'simulator' if self.simulated else 'driver')
        self.create_subscription(Float64MultiArray, FEEDFORWARD.topic, self._on_feedforward,
                                 EMV_QOS)
        self.create_subscription(Float64MultiArray, VALVE_COMMAND.topic, self._on_valve_command,
                                 EMV_QOS)
        self.create_subscription(Bool, EMERGENCY_STOP, self._on_emergency_stop, EMV_QOS)
        self.diagnostics = attach_diagnostics(self, self.status)
        self._stop = threading.Event()
        self._stopped_publishing = threading.Event()
        self._publisher = threading.Thread(target=self._publish_loop, name='publisher',
                                           daemon=True)
        self._thread = threading.Thread(target=self._run, name='realtime_loop', daemon=True)
        # the executor (this thread) and the record publisher just below the loop:
        # the loop takes the GIL back after every read, and a thread holding it that
        # an ordinary process preempted held the loop off for milliseconds (at
        # 10 kHz 20-25 % missed deadlines with this thread left alone, 5-12 % so)
        self._helper_priority = max(loop_p['priority'] - 1, 0)
        self._helper('executor thread')
        self.get_logger().info(
            f"{loop_p['hardware']} at T = {inner_p['sample_time']} s, one loop: "
            f'{self.loop.describe()}; {"guarded" if link else "no guard"}')
        announce_ready(self, (self._rec_pub,), hardware=loop_p['hardware'],
                       **self.loop.ready_summary())
        self._publisher.start()
        self._thread.start()


    def _rejected(self, err):
        self._log('warning', f'rejected ({err.cause}, {self.loop.rejected[err.cause]} so far): '
                  f'{err}')

    # -- the loop thread --------------------------------------------------------

    def _read(self, now, slot):
        while self._inbox:
            self._inbox.popleft()()
        return self.hardware.read(now, slot)

    def _update(self, m):
        loop = self.loop
        try:
            loop.check(m)
        except Rejected as err:    # hold the seat; the event (if any) goes on next sample
            self._rejected(err)
            return loop.runner.safe_voltages(), None
        if not loop.synced:       # the first sample: the seat from the position
            loop.resync(m[MEASUREMENT.i_y])
        (u_l, u_u), record = loop.step(m)
        if self._limit is not None:
            M = MEASUREMENT
            limited = self._limit.voltages(u_l, u_u, m[M.i_y], m[M.i_i_l], m[M.i_i_u])
            if limited != (u_l, u_u):
                self.current_limited += 1
            return limited, record
        return (u_l, u_u), record

    def _write(self, m, out, now):
        (u_l, u_u), _ = out
        try:
            self.hardware.write(m[MEASUREMENT.i_n], u_l, u_u, now)
        except HardwareRejected as err:
            self.hardware_rejected += 1
            self._log('error', f'the hardware refused command {m[MEASUREMENT.i_n]:.0f}: {err}')

    def _hand_off(self, level, text):
        self._lines.append((level, text))

    def _take_lines(self):
        lines = []
        while self._lines:
            lines.append(self._lines.popleft())
        return lines

    def _publish(self, m, out):
        (u_l, u_u), record = out
        if record is not None:    # counted here: the loop thread owns the inner loop
            self._records.put((record, self.loop.finished(record), self._take_lines()))
        elif self._lines and not self.loop.runner.busy:
            self._records.put((None, None, self._take_lines()))
        if self.samples is None:
            return
        hw = self.hardware
        if self.simulated:
            for c in hw.contacts:
                self.samples.contact(c)
            self.samples.sample(m, u_l, u_u, hw.truth())
        else:
            self.samples.sample(m, u_l, u_u)

    def _realtime(self, what, priority):
        """The calling thread at SCHED_FIFO ``priority`` (0: left as it is)."""
        if priority:
            try:   # pid 0: this thread only
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            except (OSError, AttributeError) as err:
                self.get_logger().warning(f'{what} not at SCHED_FIFO {priority}: {err}')

    def _pin(self, what):
        """The calling thread on the loop's CPU (``cpu``; -1: left as it is)."""
        try:
            pin_to_cpu(self.params['cpu'])
        except (OSError, ValueError) as err:
            self.get_logger().warning(f"{what} not on CPU {self.params['cpu']}: {err}")

    def _helper(self, what):
        """A thread that takes the GIL beside the loop: just below it, on its CPU
        where the loop leaves it time (periods of ``_SHARED_CPU_PERIOD`` and more).

        On another CPU a higher-priority process (the fake device at the loop's
        priority) preempts it while it holds the GIL, and the loop waits for it;
        on the loop's CPU the loop preempts it, and it hands the GIL back at once.
        """
        self._realtime(what, self._helper_priority)
        if self.params['sample_time'] >= _SHARED_CPU_PERIOD:
            self._pin(what)

    def _run(self):
        sys.setswitchinterval(_SWITCH_INTERVAL)
        self._realtime('loop thread', self.params['priority'])
        self._pin('loop thread')
        try:
            run_loop(self._read, self._update, self._write, self._publish, self.deadlines,
                     self._stop.is_set, stats=self.stats)
        except Exception as err:
            if self._stop.is_set() or not self.context.ok():
                return
            self.failure = err
            self.hardware.close()
            trace = '' if isinstance(err, GuardLost) else f'\n{traceback.format_exc()}'
            self.get_logger().error(f'realtime_loop stops: {type(err).__name__}: {err}{trace}')

    # -- the publisher thread ---------------------------------------------------

    def _publish_loop(self):
        self._helper('record publisher')
        logger = self.get_logger()
        while (item := self._records.get()) is not None:     # None: the loop has ended
            rec, line, lines = item
            if rec is not None:
                self._rec_pub.publish(wire.pack(EVENT_RECORD, rec.header(), rec.rows))
                emit(logger, 'info', line)
            for level, text in lines:
                emit(logger, level, text)
        self._stopped_publishing.set()

    # -- executor callbacks: queued for the loop ----------------------------------

    def _queue(self, action):
        def run():
            try:
                action()
            except Rejected as err:
                self._rejected(err)
        self._inbox.append(run)

    def _on_valve_command(self, msg):
        try:
            args = self.loop.unpack(VALVE_COMMAND, msg)
        except Rejected as err:
            return self._rejected(err)
        self._queue(lambda: self.loop.valve_command(*args))

    def _on_feedforward(self, msg):
        try:
            (_, event), u_pre, y_r = self.loop.unpack(FEEDFORWARD, msg)
        except Rejected as err:
            return self._rejected(err)
        self._queue(lambda: self.loop.feedforward(event, u_pre, y_r))

    def _on_emergency_stop(self, msg):
        if msg.data and hasattr(self.hardware, 'emergency_stop'):
            self._inbox.append(lambda: self.hardware.emergency_stop(True))

    # -- status -------------------------------------------------------------------

    def status(self):
        """Hardware counters, the inner loop's and the loop's statistics (``loop_*``)."""
        loop = self.loop
        out = dict(self.hardware.status())
        out.update({'events': loop.events, 'seat': loop.runner.seat,
                    'in_event': loop.runner.busy, 'controller_rejected': dict(loop.rejected),
                    'hardware_refused': self.hardware_rejected,
                    'current_limited': self.current_limited,
                    'dropped_samples': self.samples.dropped if self.samples else 0,
                    'coil_resistance': loop.coil_status()})
        out.update({f'loop_{k}': v for k, v in self.stats.figures().items()})
        return out

    def shutdown(self):
        """Stop the loop, hardware safe, drain the publisher; the statistics once."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        errors = self.hardware.close()
        self._records.put((None, None, self._take_lines()))
        self._records.put(None)
        self._stopped_publishing.wait(timeout=5.0)
        if self.samples is not None:     # end of the pipe: the publisher drains and exits
            self.samples.close()
            try:
                self._sample_proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._sample_proc.kill()
        line = f'realtime_loop: {self.stats.line()}; status: {self.status()}'
        if errors:
            line += f'; errors while switching off: {errors}'
        if self.context.ok():
            self.get_logger().info(line)
        else:
            print(line, file=sys.stderr)


def _start_sample_publisher(kind):
    """The pipe and the process that publishes what comes through it."""
    r, w = os.pipe()
    proc = subprocess.Popen([sys.executable, '-m', 'emv_controller.sample_publisher', str(r),
                             kind, '--ros-args', '--log-level', 'warn'], pass_fds=(r,))
    os.close(r)
    return SampleChannel(w), proc


def main(args=None):
    """Entry point of the ``realtime_loop`` executable (exit 1 after a loop error)."""
    return run_hardware_node(RealtimeLoopNode, args)


if __name__ == '__main__':
    sys.exit(main())
