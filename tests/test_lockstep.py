"""emv_common.lockstep: the rclpy internals it is pinned to, its hand-written CDR
against rclpy.serialization, and its loop against the stock executor."""

import math
import random
import struct
import threading
import time
from importlib import metadata

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from emv_common import wire
from emv_common import lockstep
from emv_common.schema import FieldError, MEASUREMENT, PLANT_CONTACT, PLANT_TRUTH, VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS

SPECIALS = (math.nan, -math.nan, math.inf, -math.inf, -0.0, 0.0, 5e-324, 1.7976931348623157e308)


def test_pinned_rclpy_internals_are_present():
    # fails loudly when rclpy is upgraded: re-check lockstep.py against the new
    # release's executor (wait set, take_message, callback types), then re-pin
    assert metadata.version('ros-jazzy-rclpy') == lockstep.RCLPY_VERSION
    lockstep.check_internals()
    from rclpy.executors import Executor
    from rclpy.subscription import Subscription
    assert [t.name for t in Subscription.CallbackType] == ['MessageOnly', 'WithMessageInfo']
    # the stock executor still takes messages the way _WaitSet.run imitates
    import inspect
    assert 'sub.handle.take_message(sub.msg_type, sub.raw)' in inspect.getsource(
        Executor._take_subscription)


def test_fallback_when_the_version_differs(monkeypatch):
    monkeypatch.setattr(lockstep, 'RCLPY_VERSION', '0.0.0')
    with pytest.raises(lockstep.InternalsChanged, match='written for 0.0.0'):
        lockstep.check_internals()
    with pytest.warns(RuntimeWarning, match='falling back'):
        assert lockstep._fast() is False
    monkeypatch.setenv('EMV_TRANSPORT', 'stock')
    monkeypatch.setattr(lockstep, 'RCLPY_VERSION', metadata.version('ros-jazzy-rclpy'))
    assert lockstep._fast() is False


def _bits(values):
    return [struct.pack('<d', x) for x in values]


def _random_message(rng):
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(
        label=''.join(rng.choice('nty_,lué0') for _ in range(rng.randrange(0, 40))),
        size=rng.randrange(0, 1 << 32), stride=rng.randrange(0, 1 << 32))
        for _ in range(rng.randrange(0, 5))]
    msg.layout.data_offset = rng.randrange(0, 1 << 32)
    msg.data = [rng.choice(SPECIALS) if rng.random() < 0.3 else rng.uniform(-1e9, 1e9)
                for _ in range(rng.randrange(0, 40))]
    return msg


def _same(decoded, msg):
    assert [(d.label, d.size, d.stride) for d in decoded.layout.dim] == \
        [(d.label, d.size, d.stride) for d in msg.layout.dim]
    assert decoded.layout.data_offset == msg.layout.data_offset
    assert _bits(decoded.data) == _bits(msg.data)      # NaN payloads and signed zeros too


def test_cdr_matches_rclpy_serialization_for_many_messages():
    rng = random.Random(7)
    for _ in range(2000):
        msg = _random_message(rng)
        ref = serialize_message(msg)
        dims = [(d.label, d.size, d.stride) for d in msg.layout.dim]
        ours = lockstep.encode_array(dims, list(msg.data), msg.layout.data_offset)
        # rclpy leaves alignment padding uninitialised; ours is zero, all else equal
        assert len(ours) == len(ref)
        assert all(a == b or a == 0 for a, b in zip(ours, ref))
        _same(lockstep.decode_array(ref), msg)
        _same(deserialize_message(ours, Float64MultiArray), msg)


@pytest.mark.parametrize('layout', [MEASUREMENT, PLANT_TRUTH, PLANT_CONTACT, VOLTAGE_COMMAND])
def test_fixed_codec_of_each_contract_layout(layout):
    codec = lockstep._FixedCodec(layout)
    rng = random.Random(layout.size)
    for _ in range(300):
        values = [rng.choice(SPECIALS) if rng.random() < 0.3 else rng.uniform(-1e3, 1e3)
                  for _ in range(layout.size)]
        msg = wire.pack(layout, values)
        ref = serialize_message(msg)
        ours = codec.encode(values)
        assert len(ours) == len(ref) and all(a == b or a == 0 for a, b in zip(ours, ref))
        _same(codec.decode(ref), msg)
        _same(deserialize_message(ours, Float64MultiArray), msg)


def test_other_layouts_decode_in_full_and_are_judged_by_the_contract():
    codec = lockstep._FixedCodec(VOLTAGE_COMMAND)
    wrong_label = lockstep.encode_array([('n,u_u,u_l', 3, 3)], [1.0, 2.0, 3.0])
    with pytest.raises(FieldError) as err:
        VOLTAGE_COMMAND.unpack(codec.decode(wrong_label))
    assert err.value.cause == 'label'
    unlabelled = lockstep.encode_array([], [4.0, 5.0, 6.0])
    assert VOLTAGE_COMMAND.unpack(codec.decode(unlabelled)) == (4.0, 5.0, 6.0)
    short = lockstep.encode_array([(VOLTAGE_COMMAND.label, 2, 2)], [1.0, 2.0])
    with pytest.raises(FieldError) as err:
        VOLTAGE_COMMAND.unpack(codec.decode(short))
    assert err.value.cause == 'field_count'
    nan = codec.encode([1.0, math.nan, 0.0])
    with pytest.raises(FieldError) as err:
        VOLTAGE_COMMAND.unpack(codec.decode(nan))
    assert err.value.cause == 'non_finite'


def test_clock_bytes_are_rclpys():
    for t in (0.0, 1e-4, 0.9999999999, 12.3456789, 2.0 ** 31 - 1.0):
        sec, nanosec = divmod(round(t * 1e9), 1_000_000_000)
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = sec, nanosec
        assert lockstep._CLOCK.pack(lockstep._HEADER, sec, nanosec) == serialize_message(msg)


def _exchange(ros_context, fast, monkeypatch, intra=False, n=300):
    """A ping node and an echo node in one context, spun by lockstep.spin until
    every message went round and a timer (the stock executor's part) fired."""
    import rclpy
    from emv_common.schema import MEASUREMENT as M, VOLTAGE_COMMAND as V
    monkeypatch.setattr(lockstep, 'fast', fast)
    monkeypatch.setattr(lockstep, '_local', {})
    if intra:
        lockstep.intra_process(M.topic, V.topic)
    a = rclpy.create_node('ping', context=ros_context)
    b = rclpy.create_node('echo', context=ros_context)
    got, stock, ticks = [], [], []
    meas = lockstep.ArrayPublisher(a, M, EMV_QOS)
    cmd = lockstep.ArrayPublisher(b, V, EMV_QOS)

    def on_cmd(msg):
        values = V.unpack(msg)
        got.append(values)
        if len(got) < n:
            meas.publish((float(len(got)), 0.0, math.nan, 1.0, 2.0, math.nan, -0.0))

    lockstep.array_subscription(a, V, on_cmd, EMV_QOS)
    lockstep.array_subscription(b, M, lambda m: cmd.publish(
        (m.data[0], m.data[3] + m.data[0], m.data[4])), EMV_QOS)
    b.create_subscription(Float64MultiArray, M.topic, stock.append, EMV_QOS)   # a plain one
    b.create_timer(0.001, lambda: ticks.append(1))                           # stock path
    try:
        deadline = time.monotonic() + 10.0
        while meas.pub.get_subscription_count() < (1 if intra else 2) or \
                cmd.pub.get_subscription_count() < (0 if intra else 1):
            assert time.monotonic() < deadline, 'no match within 10 s'
            time.sleep(0.01)
        meas.publish((0.0, 0.0, math.nan, 1.0, 2.0, math.nan, -0.0))
        lockstep.spin([a, b], ros_context,
                      until=lambda: len(got) >= n and len(stock) >= n and len(ticks) >= 3)
        # intra-process, the lock-step subscriptions have no DDS reader
        assert any(s.topic_name == V.topic for s in a.subscriptions) is not intra
    finally:
        a.destroy_node()
        b.destroy_node()
    return got, [tuple(m.data) for m in stock], ticks


@pytest.mark.parametrize('fast, intra', [(True, False), (True, True), (False, False)])
def test_spin_delivers_every_message_in_order(ros_context, monkeypatch, fast, intra):
    # intra-process: the ping-pong stays in the loop, and a DDS reader still gets all
    got, stock, ticks = _exchange(ros_context, fast, monkeypatch, intra)
    assert got == [(float(k), 1.0 + k, 2.0) for k in range(300)]
    assert [s[0] for s in stock] == [float(k) for k in range(300)]
    assert all(math.isnan(s[2]) and math.copysign(1.0, s[6]) < 0 for s in stock)


def test_timers_keep_their_period_while_messages_flow(ros_context, monkeypatch):
    # a real-time plant ticks on a timer of one sample while commands stream in
    start = time.monotonic()
    got, _, ticks = _exchange(ros_context, True, monkeypatch, n=3000)
    elapsed = time.monotonic() - start
    assert len(got) == 3000
    # a 1 ms timer, not once per SLOW_PERIOD: well above that rate, with room for a
    # loaded machine (two suites at once gave 556 ticks in 1.31 s, 0.43 of 1 ms)
    assert len(ticks) > 5 * elapsed / lockstep.SLOW_PERIOD


def test_spin_returns_on_shutdown(ros_context):
    import rclpy
    node = rclpy.create_node('idle', context=ros_context)
    threading.Timer(0.3, ros_context.shutdown).start()
    from rclpy.executors import ExternalShutdownException
    with pytest.raises(ExternalShutdownException):
        lockstep.spin([node], ros_context)
    node.destroy_node()
