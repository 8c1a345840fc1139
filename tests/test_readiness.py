"""The readiness status's matched counts (emv_common.readiness): checked often
while the graph forms, seldom once they hold, often again when one changes."""

import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from emv_common import readiness
from emv_common.readiness import MATCHED, announce_ready
from emv_common.schema import READY
from emv_common.wire import EMV_QOS, READY_QOS

TOPIC = '/emv/test_readiness_output'


def _spin_until(ex, done, timeout=20.0):
    end = time.monotonic() + timeout
    while not done():
        assert time.monotonic() < end, 'timed out'
        ex.spin_once(timeout_sec=0.02)


def test_matched_counts_are_checked_seldom_once_they_hold(ros_context, monkeypatch):
    monkeypatch.setattr(readiness, '_QUIET_AFTER', 0.3)
    node = Node('test_writer', context=ros_context)
    listener = Node('test_listener', context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    try:
        pub = node.create_publisher(Float64MultiArray, TOPIC, EMV_QOS)
        announce_ready(node, [pub], role='test')
        timer, = node.timers
        statuses = []
        listener.create_subscription(DiagnosticStatus, READY, statuses.append, READY_QOS)
        for n in (node, listener):
            ex.add_node(n)
        quiet = round(readiness._QUIET_PERIOD * 1e9)
        _spin_until(ex, lambda: timer.timer_period_ns == quiet)
        # a reader joins: its match is reported and the checks are frequent again
        listener.create_subscription(Float64MultiArray, TOPIC, lambda msg: None, EMV_QOS)

        def matched():
            return any(kv.key == MATCHED + TOPIC and kv.value == '1'
                       for s in statuses if s.name == 'test_writer' for kv in s.values)
        _spin_until(ex, matched)
        assert timer.timer_period_ns == round(readiness._MATCH_PERIOD * 1e9)
    finally:
        ex.shutdown()
        node.destroy_node()
        listener.destroy_node()
