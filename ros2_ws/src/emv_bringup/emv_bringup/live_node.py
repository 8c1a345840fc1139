"""live_view: the graph's events, feedforward and cycle figures, live in Foxglove.

Subscribes to /emv/event_record, /emv/feedforward and /emv/cycle_metrics and
serves them on a Foxglove WebSocket (:mod:`emv_bringup.live_view`).  In the
Foxglove app: *Open connection*, *Foxglove WebSocket*, ``ws://HOST:PORT``
(default ``ws://127.0.0.1:8765``), then *Import layout* of
``docs/foxglove_layout.json``.  Started by ``run_testbench.sh --live``.

Run: ``ros2 run emv_bringup live_view --ros-args -p port:=8765``.
"""

import math
import sys
import time

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from emv_bringup.live_view import LiveView
from emv_common.diagnostics import attach_diagnostics
from emv_common.node_tools import declare_specs, leveled_log, run_node
from emv_common.parameters import ParameterError, Spec, check_specs, finite
from emv_common.schema import CYCLE_METRICS, EVENT_RECORD, FEEDFORWARD, FieldError
from emv_common.wire import EMV_QOS

__all__ = ['LiveNode', 'PARAMETERS', 'main']

PARAMETERS = (
    Spec('host', '127.0.0.1', 'an address of this machine (0.0.0.0: every interface)',
         lambda x: isinstance(x, str) and bool(x), 'address the WebSocket server binds to'),
    Spec('port', 8765, 'integer in [0, 65535]; 0 = any free port (logged)',
         lambda x: type(x) is int and 0 <= x <= 65535, 'WebSocket port'),
    Spec('stride', 4, 'integer in [1, 1000]', lambda x: type(x) is int and 1 <= x <= 1000,
         'every stride-th sample of each event goes on /live/samples'),
    Spec('max_rate', 10.0, '(0, 1000] events/s', finite(0.0, 1000.0, lo_open=True),
         'events shown per second at most (a person reads no more; the bag has every '
         'one): a record that comes sooner is skipped unread'),
)


class LiveNode(Node):
    """Translate the graph's messages into :class:`LiveView` calls."""

    def __init__(self, **node_kwargs):
        super().__init__('live_view', **node_kwargs)
        # one line per rejection cause per second (leveled_log: not rclpy's throttle)
        self._warn = leveled_log(self, 1.0)
        p = check_specs(PARAMETERS, declare_specs(self, PARAMETERS))
        try:
            self.view = LiveView(p['host'], p['port'], p['stride'])
        except RuntimeError as err:      # address in use, not of this machine
            raise ParameterError(f"parameters 'host' = {p['host']!r}, 'port' = {p['port']}: "
                                 f'no WebSocket server there ({err})') from err
        self.rejected = self.skipped = 0
        self._period = 1.0 / p['max_rate']
        self._last_event = -math.inf
        # each topic's unpack gives the arguments of its LiveView call (a cycle's
        # figures are NaN where there are none, e.g. no contact velocity on a miss)
        for topic, unpack, take in (
                (EVENT_RECORD.topic, self._unpack_shown, self._event),
                (FEEDFORWARD.topic, FEEDFORWARD.unpack, self.view.feedforward),
                (CYCLE_METRICS.topic, lambda m: (CYCLE_METRICS.unpack(m, finite=False),),
                 self.view.metrics)):
            self.create_subscription(Float64MultiArray, topic,
                                     lambda msg, u=unpack, t=take: self._on(u, t, msg), EMV_QOS)
        self.diagnostics = attach_diagnostics(self, self.status)
        self.get_logger().info(f"live view on ws://{p['host']}:{self.view.port} "
                               '(Foxglove: Open connection, Foxglove WebSocket)')

    def _unpack_shown(self, msg):
        """The record unpacked, or None (skipped unread: the unpacking and checking
        is most of a record's cost) when it comes sooner than ``max_rate`` allows."""
        if time.monotonic() - self._last_event < self._period:
            self.skipped += 1
            return None
        return EVENT_RECORD.unpack(msg)

    def _event(self, header, rows):
        self.view.event(header, rows)
        self._last_event = time.monotonic()

    def _on(self, unpack, take, msg):
        try:
            args = unpack(msg)
        except FieldError as err:
            self.rejected += 1
            self._warn('warning', f'rejected ({err.cause}, {self.rejected} so far): {err}',
                       err.cause)
            return
        if args is not None:
            take(*args)

    def status(self):
        """Counters for /diagnostics."""
        return {'port': self.view.port, 'sent': dict(self.view.sent), 'rejected': self.rejected,
                'skipped_events': self.skipped}

    def destroy_node(self):
        self.view.close()
        text = (f'live view closed: sent {self.view.sent}, {self.skipped} events skipped '
                f'(max_rate), {self.rejected} messages rejected')
        if self.context.ok():
            self.get_logger().info(text)
        else:
            print(text, file=sys.stderr)
        return super().destroy_node()


def main(args=None):
    """Entry point of the ``live_view`` executable."""
    return run_node(LiveNode, args)


if __name__ == '__main__':
    sys.exit(main())
