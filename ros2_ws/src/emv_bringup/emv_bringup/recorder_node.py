"""recorder: every topic of the graph into a rosbag2 folder (MCAP, zstd chunks).

Topics are discovered every ``discovery_period`` (``/rosout`` and
``/parameter_events`` only with ``record_ros_internal``) and subscribed raw:
the serialized CDR is written as received, never deserialised.  A topic is
subscribed once it has a publisher, with a QoS every publisher matches
(RELIABLE only if all are, TRANSIENT_LOCAL likewise); their offered profiles
go into the bag.  A topic that gains a best-effort publisher while subscribed
reliably is re-subscribed best effort.  Messages are stamped with the wall
clock at receipt, or with ``timestamp:=sim`` with the last /clock received.

Every ``_TICK`` a sweep takes what is still queued in each subscription's
reader, whether or not the executor was told of it: a CI bag once lacked one
of four /emv/cycle_metrics messages that the supervisor had published and
was alive to re-send (not reproduced in 40 runs since); a message left in
the reader without a notification is written anyway, a little later.

SIGINT / SIGTERM stop the recording after a drain (until nothing arrives for
one ``_TICK`` or ``drain_timeout`` passes), close the bag (also on any error,
in ``finally``) and log the per-topic counts; a second signal stops at once.

Run: ``ros2 run emv_bringup recorder_node --ros-args -p output:=bags/run1``
(or ``install/emv_bringup/lib/emv_bringup/recorder_node`` without ``ros2``).
"""

import fnmatch
import importlib
import signal
import sys
import threading
import time
from collections import Counter, namedtuple
from datetime import datetime
from pathlib import Path

import rclpy
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from emv_bringup.bag import Bag, BagError, qos_from_profile, subscription_policy
from emv_common.diagnostics import attach_diagnostics
from emv_common.lockstep import waiting_taker
from emv_common.node_tools import declare_specs, leveled_log, wall_timer
from emv_common.parameters import ParameterError, Spec, check_specs, finite, one_of
from emv_common.readiness import announce_ready
from emv_common.schema import CLOCK

__all__ = ['PARAMETERS', 'RecorderNode', 'main', 'make_executor', 'spin_until_done']

_ROS_INTERNAL = ('/rosout', '/parameter_events')
_TICK = 0.05   # s: stop-request polling and drain granularity


def _patterns(x):
    # a CLI ``[]`` arrives as None (not set), a single pattern as a string
    return x is None or isinstance(x, str) or (
        isinstance(x, (list, tuple)) and all(isinstance(p, str) for p in x))


PARAMETERS = (
    Spec('output', '', 'a folder that does not exist yet; empty = ./rosbag2_<date>-<time>',
         lambda x: isinstance(x, str), 'bag folder to create'),
    Spec('topics_exclude', [], 'list of topic names or fnmatch patterns', _patterns,
         'topics not recorded'),
    Spec('record_ros_internal', False, 'true | false', one_of(True, False),
         'also record /rosout and /parameter_events'),
    Spec('discovery_period', 0.2, '(0, 60] s', finite(0.0, 60.0, lo_open=True),
         'period of the topic discovery'),
    Spec('timestamp', 'receive', 'receive | sim', one_of('receive', 'sim'),
         'bag time stamp: wall clock at receipt, or the last /clock received'),
    Spec('queue_depth', 10000, 'integer in [1, 1000000]',
         lambda x: type(x) is int and 1 <= x <= 1_000_000,
         'KEEP_LAST depth of each subscription (absorbs bursts)'),
    Spec('executor', 'events', 'events | single_threaded', one_of('events', 'single_threaded'),
         'events: rclpy.experimental.EventsExecutor (falls back to single_threaded)'),
    Spec('compression', True, 'true | false', one_of(True, False), 'zstd chunk compression'),
    Spec('drain_timeout', 1.0, '[0, 60] s', finite(0.0, 60.0),
         'after a stop request, keep writing what still arrives for at most this long'),
)


def message_class(msgtype):
    """Python class of ``pkg/msg/Name`` (raises ImportError/AttributeError/ValueError)."""
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _msg_text(msgtype):
    """The .msg file of ``msgtype`` from the ament index, or None."""
    try:
        from ament_index_python.packages import get_package_share_directory
        pkg, kind, name = msgtype.split('/')
        return (Path(get_package_share_directory(pkg)) / kind / f'{name}.msg').read_text()
    except Exception:   # noqa: BLE001  (no index, no package, no file: unknown type)
        return None


def make_executor(kind, context):
    """``(executor, name)``: the EventsExecutor when asked and available, else single-threaded."""
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context), 'events'
        except (ImportError, AttributeError, RuntimeError, TypeError):
            pass
    return SingleThreadedExecutor(context=context), 'single_threaded'


def spin_until_done(node, executor):
    """Spin ``executor`` until ``node.done`` (stopped and drained) or shutdown."""
    # rclpy 7.1 EventsExecutor: without a timeout spin_until_future_complete
    # waits forever and never runs a callback, hence the loop
    while not node.done.done() and node.context.ok():
        executor.spin_until_future_complete(node.done, timeout_sec=1.0)


#: a recorded topic: its subscription, whether reliable, the writing callback,
#: and the sweep's take (None without the pinned rclpy internals)
_Recorded = namedtuple('_Recorded', 'subscription reliable callback take')


class RecorderNode(Node):
    """Discover, subscribe raw and write; ``done`` completes once stopped and drained."""

    def __init__(self, stop_event=None, **node_kwargs):
        super().__init__('recorder', **node_kwargs)
        # one line per topic's losses per second (leveled_log: not rclpy's throttle,
        # and losses come when the recorder is already behind)
        self._warn = leveled_log(self, 1.0)
        p = check_specs(PARAMETERS, declare_specs(self, PARAMETERS))
        excl = p['topics_exclude']
        p['topics_exclude'] = [excl] if isinstance(excl, str) else list(excl or ())
        if not p['output']:
            p['output'] = datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
        self.params = p
        self._exclude = tuple(p['topics_exclude']) + (
            () if p['record_ros_internal'] else _ROS_INTERNAL)
        try:
            self.bag = Bag(p['output'], compression=p['compression'], custom_data={
                'recorder': 'emv_bringup recorder', 'timestamp': p['timestamp']})
        except BagError as err:
            raise ParameterError(f"parameter 'output' = {p['output']!r} is invalid: {err}; "
                                 f"allowed: {PARAMETERS[0].allowed}") from err
        self.stop_event = stop_event or threading.Event()
        self.done = Future()
        self._subs = {}         # topic -> _Recorded
        self._skipped = set()   # topics (or topic types) warned about once
        self._clock_ns = 0      # last /clock, for timestamp = sim
        self.lost = Counter()   # topic -> messages the middleware reports lost
        self.swept = Counter()  # topic -> messages written by the sweep
        # rclpy 7.1's EventsExecutor deadlocks in take_event when a QoS event
        # (message lost) fires under load: no event handlers with it
        self.event_handlers = p['executor'] != 'events'
        self._drain_until = None
        self._last_total = -1
        wall_timer(self, p['discovery_period'], self.discover)
        wall_timer(self, _TICK, self._on_tick)
        self.diagnostics = attach_diagnostics(self, self.status)
        self.get_logger().info(
            f"recording to {self.bag.path} (MCAP{', zstd' if p['compression'] else ''}, "
            f"{p['timestamp']} time), excluding {list(self._exclude)}")
        self.discover()
        announce_ready(self, output=self.bag.path)

    # -- discovery --------------------------------------------------------------

    def _excluded(self, topic):
        return any(fnmatch.fnmatchcase(topic, pat) for pat in self._exclude)

    def _skip_once(self, key, text):
        if key not in self._skipped:
            self._skipped.add(key)
            self.get_logger().warning(text)

    def discover(self):
        """Subscribe to every new topic that has a publisher (and is not excluded)."""
        if self.stop_event.is_set():
            return
        for topic, types in self.get_topic_names_and_types():
            if self._excluded(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            sub = self._subs.get(topic)
            if sub is not None:
                self._check_reliability(topic, sub, infos)
                continue
            if len(types) > 1:
                self._skip_once(topic + '#types', f'{topic} has several types {types}; '
                                f'recording {types[0]} only')
            self._start(topic, types[0], infos)

    def _check_reliability(self, topic, sub, infos):
        if sub.reliable and not subscription_policy([qos_from_profile(i.qos_profile)
                                                     for i in infos])[0]:
            self.get_logger().warning(f'{topic}: a best-effort publisher joined; '
                                      're-subscribing best effort')
            self._sweep_one(topic, sub)
            self.destroy_subscription(sub.subscription)
            conn = self.bag.connections[topic]
            self._subs[topic] = self._subscribe(topic, conn, message_class(conn.msgtype),
                                                False, False)

    def _start(self, topic, msgtype, infos):
        try:
            cls = message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as err:
            return self._skip_once(topic, f'not recording {topic}: no Python type {msgtype} '
                                   f'({err})')
        if not self.bag.knows(msgtype) and (text := _msg_text(msgtype)) is not None:
            try:
                self.bag.register_msg(msgtype, text)
            except Exception as err:   # noqa: BLE001  (rosbags' parser errors vary)
                return self._skip_once(topic, f'not recording {topic}: {msgtype}: {err}')
        offered = [qos_from_profile(i.qos_profile) for i in infos]
        try:
            conn = self.bag.add_topic(topic, msgtype, offered)
        except BagError as err:
            return self._skip_once(topic, f'not recording {topic}: {err}')
        reliable, latched = subscription_policy(offered)
        self._subs[topic] = self._subscribe(topic, conn, cls, reliable, latched)
        self.get_logger().info(f"recording {topic} [{msgtype}] "
                               f"{'reliable' if reliable else 'best effort'}"
                               f"{', transient local' if latched else ''}")

    def _subscribe(self, topic, conn, cls, reliable, latched):
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.params['queue_depth'],
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                        else DurabilityPolicy.VOLATILE))
        if self.event_handlers:
            events = SubscriptionEventCallbacks(
                message_lost=lambda info: self._on_lost(topic, info))
        else:
            events = SubscriptionEventCallbacks(use_default_callbacks=False)
        callback = self._callback(topic, conn, cls)
        sub = self.create_subscription(cls, topic, callback, qos, event_callbacks=events,
                                       raw=True)
        return _Recorded(sub, reliable, callback, waiting_taker(sub))

    def _sweep_one(self, topic, sub):
        if sub.take is not None:
            while (data := sub.take()) is not None:
                self.swept[topic] += 1
                sub.callback(data)

    def sweep(self):
        """Write what waits in any subscription's queue (executor told or not)."""
        for topic, sub in self._subs.items():
            self._sweep_one(topic, sub)

    def _on_lost(self, topic, info):
        self.lost[topic] += info.total_count_change
        self._warn('warning', f'{topic}: {self.lost[topic]} messages lost so far', topic)

    def _callback(self, topic, conn, cls):
        # the hot path: one writer call per message, every name bound in advance
        write = self.bag.write
        if self.params['timestamp'] == 'receive':
            now = time.time_ns
            return lambda data: write(conn, now(), data)
        if topic == CLOCK:
            def on_clock(data):
                stamp = deserialize_message(data, cls).clock
                self._clock_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
                write(conn, self._clock_ns, data)
            return on_clock
        return lambda data: write(conn, self._clock_ns, data)

    def status(self):
        """Counters for /diagnostics: topics recorded, messages written and lost."""
        counts = self.bag.counts()
        lost = sum(self.lost.values())
        return {'bag': str(self.bag.path), 'topics': len(counts),
                'messages': sum(counts.values()), 'lost': dict(self.lost),
                'swept': dict(self.swept),
                'warning': f'{lost} message(s) reported lost by the middleware' if lost else ''}

    # -- stopping ---------------------------------------------------------------

    def request_stop(self, *_):
        """Stop after the drain (signal-handler signature); a second request stops at once."""
        if self.stop_event.is_set():
            self._drain_until = 0.0
        self.stop_event.set()

    def _on_tick(self):
        if self.done.done():
            return
        self.sweep()
        if not self.stop_event.is_set():
            return
        total = sum(self.bag.counts().values())
        now = time.monotonic()
        if self._drain_until is None:
            self._drain_until = now + self.params['drain_timeout']
        elif total == self._last_total or now >= self._drain_until:
            self.done.set_result(total)
        self._last_total = total

    def close(self):
        """Close the bag (idempotent) and log the per-topic counts; returns them."""
        counts = self.bag.counts()
        self.bag.close()
        lines = [f'bag {self.bag.path} closed: {sum(counts.values())} messages'] + [
            f'  {topic}: {n}' + (f' ({self.lost[topic]} lost)' if self.lost[topic] else '')
            + (f' ({self.swept[topic]} by the sweep)' if self.swept[topic] else '')
            for topic, n in sorted(counts.items())]
        if self.context.ok():
            self.get_logger().info('\n'.join(lines))
        else:
            print('\n'.join(lines), file=sys.stderr)
        return counts


def main(args=None):
    """Entry point of the ``recorder_node`` executable."""
    stop = threading.Event()
    node = None

    def on_signal(*_):
        if node is not None:
            node.request_stop()
        elif stop.is_set():
            raise KeyboardInterrupt   # twice before the node exists
        else:
            stop.set()                # the node will start stopped and drain at once
    # rclpy's own handlers would shut the context down at once and drop what
    # is still queued; ours let the node drain, then spin returns
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = RecorderNode(stop_event=stop)
    except ParameterError as err:
        print(f'recorder: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor, kind = make_executor(node.params['executor'], node.context)
    node.get_logger().info(f'executor: {kind}')
    try:
        executor.add_node(node)
        spin_until_done(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            node.close()
        finally:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
