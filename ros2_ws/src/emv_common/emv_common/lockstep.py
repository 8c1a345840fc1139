"""The fast lock-step transport every node of the graph shares.

A lock-step sample costs the plant's and the controller's work plus two
trips through the middleware, and with rclpy's stock executor the trips
dominate (about 1,500-2,000 samples/s between two processes; README, "Speed
and benchmarks").  This module holds what makes them cheaper, and every use
of rclpy internals of the project:

* Raw CDR.  The per-sample topics are published as serialized bytes
  (``publish_raw``) encoded here, and taken as bytes (``raw=True``) decoded
  here, so no Python message object is built or converted.  The bytes are
  what ``rclpy.serialization`` makes of the same message, with the alignment
  padding zeroed where rclpy leaves it uninitialised (``tests/test_lockstep.py``
  compares them): a recorder or any other subscriber sees the same wire.
* A hand-driven wait set (:func:`spin`).  One ``rcl`` wait set over every
  subscription of the nodes, rebuilt in place each wait; ready subscriptions
  are taken and their callbacks called in creation order, one message each
  per wait, as the stock executor does.  Timers, services, clients and guard
  conditions stay with a stock ``SingleThreadedExecutor``: it runs when a
  timer is due and at least every :data:`SLOW_PERIOD` of wall time while
  messages flow (each pass costs a few hundred microseconds: it builds a wait
  set of every entity), and blocks instead of the wait set whenever nothing
  arrives (an idle node uses no CPU).
* Intra-process delivery (:func:`intra_process`, the composed executable):
  a topic whose publisher and subscriber are both in the process is handed
  from one to the other in the loop, as rclcpp's intra-process
  communication does, and still published to DDS for everyone else (a
  recorder); the local subscriber has no DDS reader.
* The transport: FastDDS's default (shared memory between processes on one
  host, intra-process delivery inside one) and synchronous publication, the
  rmw_fastrtps defaults: no alternative measured faster (README).

The internals are pinned to :data:`RCLPY_VERSION`; with any other rclpy, or
with ``EMV_TRANSPORT=stock`` in the environment, the nodes publish and take
ordinary messages and :func:`spin` is the stock executor (the fallback).
"""

import os
import struct
import time
import warnings
from collections import deque
from importlib import metadata

from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

from emv_common import wire

__all__ = ['ArrayMessage', 'ArrayPublisher', 'ClockPublisher', 'InternalsChanged', 'RCLPY_VERSION',
           'array_subscription', 'check_internals', 'decode_array', 'encode_array', 'fast',
           'intra_process', 'spin', 'waiting_taker']

#: the rclpy release whose internals this module uses
RCLPY_VERSION = '7.1.6'
#: wall time (s) between stock-executor passes while messages flow
SLOW_PERIOD = 0.02
#: longest blocking wait (s) of an idle loop (shutdown and ``until`` are checked between)
IDLE_WAIT = 0.05

# XCDR1 little-endian encapsulation (what rmw_fastrtps writes)
_HEADER = b'\x00\x01\x00\x00'
_U32 = struct.Struct('<I')
_CLOCK = struct.Struct('<4siI')


class InternalsChanged(RuntimeError):
    """The rclpy internals this module relies on are not what it was written for."""


def check_internals():
    """Raise :class:`InternalsChanged` unless rclpy is :data:`RCLPY_VERSION` with the
    private API used here (the wait set of ``_rclpy_pybind11``,
    ``Subscription.handle.take_message``, ``Subscription._callback_type`` and
    ``Publisher.handle.publish_raw``)."""
    try:
        version = metadata.version('ros-jazzy-rclpy')
    except metadata.PackageNotFoundError:
        version = None
    if version != RCLPY_VERSION:
        raise InternalsChanged(f'rclpy {version}, lockstep.py is written for {RCLPY_VERSION}')
    from rclpy.impl.implementation_singleton import rclpy_implementation as impl
    from rclpy.subscription import Subscription
    missing = [name for name in ('clear_entities', 'add_subscription', 'wait',
                                 'get_ready_entities') if not hasattr(impl.WaitSet, name)]
    missing += [name for name in ('take_message', 'pointer')
                if not hasattr(impl.Subscription, name)]
    if not hasattr(impl.Publisher, 'publish_raw'):
        missing.append('publish_raw')
    from rclpy.publisher import Publisher
    if not isinstance(getattr(Publisher, 'handle', None), property):
        missing.append('Publisher.handle')
    if not hasattr(Subscription, 'CallbackType'):
        missing.append('Subscription.CallbackType')
    if missing:
        raise InternalsChanged(f'rclpy {version} lacks {", ".join(missing)}')
    return impl


def _fast():
    if os.environ.get('EMV_TRANSPORT', 'fast') == 'stock':
        return False
    try:
        check_internals()
    except InternalsChanged as err:
        warnings.warn(f'emv_common.lockstep: {err}; falling back to messages and the stock '
                      'executor', RuntimeWarning)
        return False
    return True


#: True when the raw-CDR / hand-driven wait set path is in use (else the fallback)
fast = _fast()
# intra-process delivery: topic -> local callbacks, and the messages not yet delivered
_local = {}
_pending = deque()


def intra_process(*topics):
    """Deliver ``topics`` inside the process from now on (fast path only): call it
    before the nodes are created, only when every publisher and subscriber of
    the topics that matters is one of them (an outside publisher is not heard)."""
    if fast:
        for topic in topics:
            _local.setdefault(topic, [])


# -- CDR of std_msgs/msg/Float64MultiArray -------------------------------------
# Hand-written because no library does it fast enough: rclpy.serialization
# builds a Python message and converts it (measured here: 7 us to serialize,
# 10 us to deserialize a measurement, against 0.3 and 0.7 us below).  Offsets
# are relative to the end of the 4-byte encapsulation header, as CDR
# alignment is.

class _Dim:
    __slots__ = ('label', 'size', 'stride')

    def __init__(self, label, size, stride):
        self.label, self.size, self.stride = label, size, stride


class _Layout:
    __slots__ = ('dim', 'data_offset')

    def __init__(self, dim, data_offset):
        self.dim, self.data_offset = dim, data_offset


class ArrayMessage:
    """A decoded Float64MultiArray: ``layout.dim[i].label / size / stride``,
    ``layout.data_offset`` and ``data`` (a tuple), as the rclpy message has them."""

    __slots__ = ('layout', 'data')

    def __init__(self, layout, data):
        self.layout, self.data = layout, data


def _pad(offset, align):
    return -offset % align


def _encode_prefix(dims, count, data_offset=0):
    """CDR of everything before the doubles, for ``dims`` = [(label, size, stride)]."""
    out = bytearray(_U32.pack(len(dims)))
    for label, size, stride in dims:
        raw = label.encode() + b'\x00'
        out += _pad(len(out), 4) * b'\x00' + _U32.pack(len(raw)) + raw
        out += _pad(len(out), 4) * b'\x00' + struct.pack('<II', size, stride)
    out += _pad(len(out), 4) * b'\x00' + struct.pack('<II', data_offset, count)
    out += _pad(len(out), 8) * b'\x00'     # Fast-CDR aligns an empty sequence too
    return _HEADER + bytes(out)


def encode_array(dims, data, data_offset=0):
    """Serialized Float64MultiArray (bytes) of ``dims`` = [(label, size, stride)] and ``data``."""
    return _encode_prefix(dims, len(data), data_offset) + struct.pack(f'<{len(data)}d', *data)


def decode_array(raw):
    """:class:`ArrayMessage` of a serialized Float64MultiArray (``bytes``)."""
    if raw[:4] != _HEADER:
        raise ValueError(f'not little-endian CDR: header {raw[:4]!r}')
    body = memoryview(raw)[4:]
    (ndim,), i = _U32.unpack_from(body, 0), 4
    dims = []
    for _ in range(ndim):
        i += _pad(i, 4)
        (length,) = _U32.unpack_from(body, i)
        label = bytes(body[i + 4:i + 3 + length]).decode()
        i += 4 + length
        i += _pad(i, 4)
        size, stride = struct.unpack_from('<II', body, i)
        dims.append(_Dim(label, size, stride))
        i += 8
    i += _pad(i, 4)
    data_offset, count = struct.unpack_from('<II', body, i)
    i += 8
    if count:
        i += _pad(i, 8)
    return ArrayMessage(_Layout(dims, data_offset), struct.unpack_from(f'<{count}d', body, i))


class _FixedCodec:
    """Encode / decode the single-dimension messages of one :class:`Layout` quickly."""

    def __init__(self, layout):
        self.prefix = _encode_prefix([(layout.label, layout.size, layout.size)], layout.size)
        self.values = struct.Struct(f'<{layout.size}d')
        self.layout = _Layout((_Dim(layout.label, layout.size, layout.size),), 0)
        self.size = layout.size

    def encode(self, values):
        return self.prefix + self.values.pack(*values)

    def decode(self, raw):
        n = len(self.prefix)
        if raw[:n] == self.prefix and len(raw) == n + 8 * self.size:
            return ArrayMessage(self.layout, self.values.unpack_from(raw, n))
        return decode_array(raw)     # another layout: decoded in full, the node judges it


# -- publishers and subscriptions ------------------------------------------------

class ArrayPublisher:
    """Publisher of one :class:`emv_common.schema.Layout` topic: ``publish(values)``."""

    def __init__(self, node, layout, qos, event_callbacks=None):
        from std_msgs.msg import Float64MultiArray
        self.layout = layout
        self.pub = node.create_publisher(Float64MultiArray, layout.topic, qos,
                                         event_callbacks=event_callbacks)
        self._fast = fast
        if fast:
            codec = _FixedCodec(layout)
            self._encode = codec.encode
            # the bytes straight to rcl: Publisher.publish adds a type check and a
            # destruction guard (the nodes outlive the loop) costing more than the call
            self._publish_raw = self.pub.handle.publish_raw
            self._local = _local.get(layout.topic)
            self._layout = codec.layout
        else:
            self._msg = wire.message(layout)

    def publish(self, values):
        """Publish ``values`` in field order (``FieldError`` for a wrong count)."""
        if self._fast:
            if len(values) != self.layout.size:
                wire.pack(self.layout, values)     # raises the FieldError
            self._publish_raw(self._encode(values))
            if self._local:      # what a DDS reader would decode: doubles
                msg = ArrayMessage(self._layout, tuple(map(float, values)))
                _pending.extend((callback, msg) for callback in self._local)
        else:
            self.pub.publish(wire.pack(self.layout, values, msg=self._msg))


class ClockPublisher:
    """``/clock`` publisher: ``publish(t)`` with ``t`` in seconds (rounded to ns)."""

    def __init__(self, node, topic, qos):
        from rosgraph_msgs.msg import Clock
        self.pub = node.create_publisher(Clock, topic, qos)
        self._msg = Clock()
        self._fast = fast
        if fast:
            self._publish_raw = self.pub.handle.publish_raw

    def publish(self, t):
        sec, nanosec = divmod(round(t * 1e9), 1_000_000_000)
        if self._fast:     # rosgraph_msgs/Clock: builtin_interfaces/Time (int32 sec, uint32 nanosec)
            self._publish_raw(_CLOCK.pack(_HEADER, sec, nanosec))
        else:
            stamp = self._msg.clock
            stamp.sec, stamp.nanosec = sec, nanosec
            self.pub.publish(self._msg)


def array_subscription(node, layout, callback, qos):
    """Subscription to a Float64MultiArray topic; ``callback`` gets a message
    with ``data`` and ``layout`` (an :class:`ArrayMessage` on the fast path)."""
    from std_msgs.msg import Float64MultiArray
    if not fast:
        return node.create_subscription(Float64MultiArray, layout.topic, callback, qos)
    if layout.topic in _local:
        return _local[layout.topic].append(callback)
    decode = _FixedCodec(layout).decode
    return node.create_subscription(Float64MultiArray, layout.topic,
                                    lambda raw: callback(decode(raw)), qos, raw=True)


def waiting_taker(subscription):
    """A function that takes one message already in ``subscription``'s reader
    queue (bytes for a raw subscription) or returns None, whether or not an
    executor was told of it; None when the pinned internals are missing.
    For the recorder's sweep (see :mod:`emv_bringup.recorder_node`)."""
    try:
        check_internals()
    except InternalsChanged:
        return None
    handle, msg_type, raw = subscription.handle, subscription.msg_type, subscription.raw

    def take():
        got = handle.take_message(msg_type, raw)
        return None if got is None else got[0]
    return take


# -- the loop ----------------------------------------------------------------------

class _WaitSet:
    """Every message-only subscription of ``nodes`` in one rcl wait set."""

    def __init__(self, impl, nodes, context):
        from rclpy.subscription import Subscription
        self.all = [s for node in nodes for s in node.subscriptions]
        subs = [s for s in self.all
                if s._callback_type is Subscription.CallbackType.MessageOnly]
        self.entries = [(s.handle, s.handle.pointer, s.msg_type, s.raw, s.callback)
                        for s in subs]
        self.ws = impl.WaitSet(len(subs), 0, 0, 0, 0, 0, context.handle)

    def current(self, nodes):
        """False once the nodes' subscriptions changed (rebuild)."""
        return [s for node in nodes for s in node.subscriptions] == self.all

    def poll(self):
        """Take one message of each subscription that has one, without waiting
        (rcl_wait with a zero timeout costs far more than a failed take)."""
        for handle, _, msg_type, raw, callback in self.entries:
            got = handle.take_message(msg_type, raw)
            if got is not None:
                callback(got[0])

    def run(self, timeout_ns):
        """Wait up to ``timeout_ns``; take one message of each ready subscription and
        call its callback, in creation order.  Returns the number of messages taken."""
        if not self.entries:
            return 0       # (rcl refuses an empty wait set)
        ws = self.ws
        ws.clear_entities()
        for entry in self.entries:
            ws.add_subscription(entry[0])
        ws.wait(timeout_ns)
        ready = ws.get_ready_entities('subscription')
        if not ready:
            return 0
        taken = 0
        for handle, pointer, msg_type, raw, callback in self.entries:
            if pointer in ready:
                got = handle.take_message(msg_type, raw)
                if got is not None:
                    taken += 1
                    callback(got[0])
        return taken


def _next_timer(nodes, now):
    """Monotonic time (s) when the first timer of ``nodes`` is due, or ``now + 1``."""
    due = [t.time_until_next_call() for node in nodes for t in node.timers]
    due = [d for d in due if d is not None]
    return now + (max(min(due), 0) * 1e-9 if due else 1.0)


def spin(nodes, context, until=None, slow_period=SLOW_PERIOD):
    """Run the callbacks of ``nodes`` until shutdown or until ``until()`` is true.

    Fast path: the hand-driven wait set over every subscription, with a stock
    executor for the rest every ``slow_period`` s, when a timer is due and
    whenever nothing arrives.  Fallback (``fast`` false): the stock executor alone.  Raises
    ``ExternalShutdownException`` when the context is shut down (Ctrl-C).
    """
    executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    try:
        if not fast:
            while context.ok() and not (until is not None and until()):
                executor.spin_once(timeout_sec=IDLE_WAIT)
            return
        impl = check_internals()
        waits = _WaitSet(impl, nodes, context)
        next_slow = 0.0
        local = 0
        while not (until is not None and until()):
            now = time.monotonic()
            if _pending:
                # intra-process messages in publication order; DDS is polled (not
                # waited for) after every second one, so its readers keep up
                callback, msg = _pending.popleft()
                callback(msg)
                local += 1
                if local % 2 and now < next_slow:
                    continue
                waits.poll()
            if now >= next_slow:
                if not context.ok():
                    raise ExternalShutdownException()
                executor.spin_once(timeout_sec=0.0)
                if not waits.current(nodes):
                    waits = _WaitSet(impl, nodes, context)
                now = time.monotonic()
                # a timer (e.g. a real-time tick) is not kept waiting for the period
                next_slow = min(now + slow_period, _next_timer(nodes, now))
            if _pending:
                continue
            if not waits.run(int((next_slow - now) * 1e9)) and not _pending:
                # idle: block in the stock executor (timers, services, any message)
                executor.spin_once(timeout_sec=IDLE_WAIT)
                now = time.monotonic()
                next_slow = min(now + slow_period, _next_timer(nodes, now))
    except RCLError:
        if context.ok():
            raise
        # Ctrl-C shut the context between our check and rcl's wait: a shutdown
        raise ExternalShutdownException() from None
    finally:
        executor.shutdown(timeout_sec=0.0)
