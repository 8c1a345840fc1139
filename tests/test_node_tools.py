"""Logging rules of the nodes (emv_common.node_tools, realtime_loop).

rclpy's logger reads the caller's frame and source file before its throttle
decides: about 2 ms a call here, and on the loop thread of realtime_loop a
late valve command's warning stalled every release for a millisecond.
"""

import threading
import time

from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.node_tools import leveled_log
from emv_common.schema import VALVE_COMMAND


class _Node:
    def __init__(self):
        self.lines = []
        rec = self.lines

        class Logger:
            def error(self, text):
                rec.append(('error', text))

            def warning(self, text):
                rec.append(('warning', text))
        self._logger = Logger()

    def get_logger(self):
        return self._logger


def test_a_held_back_line_reaches_no_logger_and_is_counted_in_the_next():
    node, now = _Node(), [0.0]
    log = leveled_log(node, 1.0, clock=lambda: now[0])
    log('warning', 'a')
    log('warning', 'b')
    log('warning', 'c')
    log('error', 'x')          # another level has a throttle of its own
    assert node.lines == [('warning', 'a'), ('error', 'x')]
    now[0] = 1.0
    log('warning', 'd')
    assert node.lines[-1] == ('warning', 'd (2 more warning lines held back since the last)')
    now[0] = 2.5
    log('warning', 'e')
    assert node.lines[-1] == ('warning', 'e')


def test_each_kind_of_line_has_a_throttle_of_its_own():
    node, now = _Node(), [0.0]
    log = leveled_log(node, 1.0, clock=lambda: now[0])
    for cause in ('non_finite', 'stale', 'non_finite', 'stale', 'future'):
        log('warning', cause, cause)
    assert node.lines == [('warning', 'non_finite'), ('warning', 'stale'), ('warning', 'future')]
    now[0] = 1.0
    log('warning', 'stale', 'stale')
    assert node.lines[-1] == ('warning', 'stale (1 more warning lines held back since the last)')


def test_a_sink_takes_the_lines_instead_of_the_logger():
    node, taken = _Node(), []
    log = leveled_log(node, 1.0, sink=lambda level, text: taken.append((level, text)))
    log('error', 'x')
    assert taken == [('error', 'x')] and node.lines == []


def test_the_loop_thread_of_realtime_loop_never_calls_rclpys_logger(ros_context, monkeypatch):
    """A late valve command's warning (the loop thread finds it) is logged by
    another thread, after the event it started."""
    from emv_controller.realtime_node import RealtimeLoopNode
    calls = []

    def recording(self, message, **kwargs):     # (rclpy's would fix one severity here)
        calls.append((threading.current_thread().name, message))
    for name in ('info', 'warning', 'error'):
        monkeypatch.setattr(RcutilsLogger, name, recording)
    node = RealtimeLoopNode(context=ros_context, parameter_overrides=[
        Parameter('hardware', value='simulator'), Parameter('sample_time', value=1.0e-3),
        Parameter('publish_samples', value=False), Parameter('controller', value='lqr'),
        Parameter('compiled', value=False)])
    try:
        time.sleep(0.3)                      # the loop runs: sample 0 is long past
        msg = wire.pack(VALVE_COMMAND, (0.0, -1.0, 0.0))
        assert isinstance(msg, Float64MultiArray)
        node._on_valve_command(msg)
        end = time.monotonic() + 20.0
        while time.monotonic() < end and not any('started at' in text for _, text in calls):
            time.sleep(0.05)
    finally:
        node.shutdown()
        node.destroy_node()
    late = [thread for thread, text in calls if 'started at' in text]
    assert late and 'realtime_loop' not in late
    assert node.loop.events == 1        # the event it started ran and ended
    assert 'realtime_loop' not in {thread for thread, _ in calls}
