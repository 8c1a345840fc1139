"""recorder_node: every topic into a rosbag2 MCAP folder, nothing lost (issue 5).

The recorder and a publisher in one process (private Context and domain), and
the recorder as its own process stopped with SIGINT.  The bag is read back
with both rosbags' AnyReader and the mcap reader (mcap_ros2 decoder), and
compared message by message with what was published.
"""

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from ruamel.yaml import YAML
from std_msgs.msg import Float64MultiArray, String

from emv_common import wire
from emv_common.schema import CLOCK, DIAGNOSTICS, MEASUREMENT, PLANT_TRUTH, READY
from emv_common.wire import EMV_QOS

_SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'
if str(_SRC / 'emv_bringup') not in sys.path:   # the sources under test, not an old install
    sys.path.insert(0, str(_SRC / 'emv_bringup'))

from emv_bringup.bag import Bag, BagError, qos_from_profile, subscription_policy  # noqa: E402
from emv_bringup.recorder_node import RecorderNode, make_executor, spin_until_done  # noqa: E402

RATE = 2000          # samples/s per topic: 6000 msgs/s over the three topics
DURATION = 1.5       # s
N = int(RATE * DURATION)
TOPICS = (CLOCK, MEASUREMENT.topic, PLANT_TRUTH.topic)


def clock_ns(k):
    """Sim time of sample k: 0.1 ms steps from 1 s."""
    return 1_000_000_000 + 100_000 * k


def measurement(k):
    return (float(k), clock_ns(k) * 1e-9, 4e-3 * math.cos(k * 1e-3), 0.5 + k * 1e-6,
            2.0 - k * 1e-6, 0.01 * math.sin(k), -0.02 * math.sin(k))


def truth(k):
    return (float(k), clock_ns(k) * 1e-9, 4e-3 * math.cos(k * 1e-3), -0.1 * k, 0.01, 0.02,
            -50.0, 1.0 if k % 2 else 0.0)


#: EMV_QOS with a deeper writer history.  A KEEP_LAST writer drops samples not
#: yet acknowledged once its history is full: with depth 100 at 2000 samples/s,
#: 50 ms without CPU for the recorder's DDS threads (a loaded CI machine) loses
#: data before the recorder can see it.  The tests check the recorder, not the
#: scheduler; the wire QoS is otherwise the graph's (reliable, volatile).
PUB_QOS = QoSProfile(reliability=EMV_QOS.reliability, history=EMV_QOS.history,
                     durability=EMV_QOS.durability, depth=5000)


class Publisher(Node):
    """The graph's three fast topics plus one that is to be excluded."""

    def __init__(self, context):
        super().__init__('fake_plant', context=context)
        self.clock = self.create_publisher(Clock, CLOCK, PUB_QOS)
        self.meas = self.create_publisher(Float64MultiArray, MEASUREMENT.topic, PUB_QOS)
        self.truth = self.create_publisher(Float64MultiArray, PLANT_TRUTH.topic, PUB_QOS)
        self.debug = self.create_publisher(String, '/debug/chatter', 10)
        self.pubs = (self.clock, self.meas, self.truth, self.debug)
        self._clock, self._meas, self._truth = Clock(), wire.message(MEASUREMENT), wire.message(PLANT_TRUTH)

    def wait_matched(self, timeout=15.0):
        end = time.monotonic() + timeout
        while any(p.get_subscription_count() == 0 for p in self.pubs[:3]):
            assert time.monotonic() < end, 'the recorder did not subscribe'
            time.sleep(0.02)

    def sample(self, k):
        stamp = self._clock.clock
        stamp.sec, stamp.nanosec = divmod(clock_ns(k), 1_000_000_000)
        self.clock.publish(self._clock)
        self.meas.publish(wire.pack(MEASUREMENT, measurement(k), msg=self._meas))
        self.truth.publish(wire.pack(PLANT_TRUTH, truth(k), msg=self._truth))
        if k % 100 == 0:
            self.debug.publish(String(data=f'sample {k}'))

    def run(self, n=N, rate=RATE):
        """Publish n samples paced at ``rate``; returns the achieved sample rate."""
        t0 = time.perf_counter()
        for k in range(n):
            self.sample(k)
            ahead = t0 + (k + 1) / rate - time.perf_counter()
            if ahead > 0.002:
                time.sleep(ahead)
        achieved = n / (time.perf_counter() - t0)
        for p in self.pubs[:3]:
            assert p.wait_for_all_acked(Duration(seconds=10))
        return achieved


class InProcess:
    """The recorder spinning in a thread of this process."""

    def __init__(self, context, **params):
        self.node = RecorderNode(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.executor, self.kind = make_executor(self.node.params['executor'], context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=spin_until_done, args=(self.node, self.executor),
                                       daemon=True)
        self.thread.start()

    def wait_counts(self, expected, timeout=10.0):
        end = time.monotonic() + timeout
        while self.node.bag.counts() != expected and time.monotonic() < end:
            time.sleep(0.02)
        return self.node.bag.counts()

    def stop(self):
        self.node.request_stop()
        self.thread.join(10.0)
        assert not self.thread.is_alive(), 'the recorder did not stop'
        counts = self.node.close()
        self.executor.shutdown()
        self.node.destroy_node()
        return counts


def read_metadata(bag):
    return YAML(typ='safe').load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def expected_values(topic, k):
    if topic == CLOCK:
        return clock_ns(k)
    return list(measurement(k) if topic == MEASUREMENT.topic else truth(k))


def read_rosbags(bag):
    """``{topic: [(timestamp, value)]}`` through rosbags' AnyReader (its own type store)."""
    from rosbags.highlevel import AnyReader
    out = {}
    with AnyReader([bag]) as reader:
        for conn, stamp, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == CLOCK:
                value = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
            else:
                assert msg.layout.dim[0].label in (MEASUREMENT.label, PLANT_TRUTH.label)
                value = msg.data.tolist()
            out.setdefault(conn.topic, []).append((stamp, value))
        types = {c.topic: c.msgtype for c in reader.connections}
    return out, types


def read_mcap(bag):
    """``(messages, summary, header)`` through mcap's reader and the mcap_ros2 decoder."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    (path,) = bag.glob('*.mcap')
    out = {}
    with path.open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        for _, channel, message, msg in reader.iter_decoded_messages():
            if channel.topic == CLOCK:
                value = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
            else:
                value = list(msg.data)
            out.setdefault(channel.topic, []).append((message.log_time, value))
    return out, summary, header


def check_bag(bag, n, publisher_info):
    """Everything the issue asks of the bag, for samples 0 .. n - 1 on TOPICS."""
    meta = read_metadata(bag)
    assert meta['version'] == 9
    assert meta['ros_distro'] == 'jazzy'
    assert meta['storage_identifier'] == 'mcap'
    assert meta['message_count'] == 3 * n
    topics = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert set(topics) == set(TOPICS)   # /debug/* excluded, /rosout, /parameter_events skipped
    for name, t in topics.items():
        md = t['topic_metadata']
        assert t['message_count'] == n
        assert md['type'] == publisher_info[name]['type']
        # rosbags' RIHS01 of the Jazzy type store is the hash ROS itself announces
        assert md['type_description_hash'] == publisher_info[name]['hash']
        (qos,) = md['offered_qos_profiles']            # one publisher, as it offered
        assert (qos['reliability'], qos['durability']) == ('reliable', 'volatile')

    msgs, types = read_rosbags(bag)
    assert types == {t: meta_t['topic_metadata']['type'] for t, meta_t in topics.items()}
    for topic in TOPICS:
        assert [v for _, v in msgs[topic]] == [expected_values(topic, k) for k in range(n)]

    mmsgs, summary, header = read_mcap(bag)
    assert header.profile == 'ros2'
    assert summary.statistics.message_count == 3 * n
    assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
    for schema in summary.schemas.values():
        assert schema.encoding == 'ros2msg'
    schemas = {s.name: s.data.decode() for s in summary.schemas.values()}
    # complete definitions: every nested type is spelt out (Foxglove, PlotJuggler)
    assert 'MSG: std_msgs/MultiArrayDimension' in schemas['std_msgs/msg/Float64MultiArray']
    assert 'MSG: builtin_interfaces/Time' in schemas['rosgraph_msgs/msg/Clock']
    for channel in summary.channels.values():
        assert channel.message_encoding == 'cdr'
        assert 'reliability: reliable' in channel.metadata['offered_qos_profiles']
    for topic in TOPICS:
        assert mmsgs[topic] == msgs[topic]   # same stamps and values through both readers
    return msgs


def info_of(node):
    out = {}
    for topic in TOPICS:
        (info,) = node.get_publishers_info_by_topic(topic)
        out[topic] = {'type': info.topic_type, 'hash': str(info.topic_type_hash)}
    return out


def test_records_every_topic_without_loss(ros_context, tmp_path):
    bag = tmp_path / 'bag'
    rec = InProcess(ros_context, output=str(bag),
                    topics_exclude=['/debug/*', DIAGNOSTICS, READY], discovery_period=0.05)
    pub = Publisher(ros_context)
    try:
        pub.wait_matched()
        t0 = time.time_ns()
        achieved = pub.run()
        t1 = time.time_ns()
        counts = rec.wait_counts({t: N for t in TOPICS})
        publisher_info = info_of(pub)
    finally:
        final = rec.stop()
    assert achieved > 0.8 * RATE
    assert counts == final == {t: N for t in TOPICS}, f'lost messages ({rec.kind} executor)'
    msgs = check_bag(bag, N, publisher_info)
    for topic in TOPICS:   # receive time, wall clock, in order
        stamps = [s for s, _ in msgs[topic]]
        assert t0 <= stamps[0] and stamps[-1] <= t1 + 10**9
        assert stamps == sorted(stamps)


def test_sweep_writes_what_no_executor_was_told_of(ros_context, tmp_path):
    # rclpy 7.1's EventsExecutor once left a message of a slow topic unrecorded
    # (CI): the sweep takes what waits in a reader whether or not an executor
    # was notified.  Here no executor runs at all.
    pub = Publisher(ros_context)
    node = RecorderNode(context=ros_context, parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag')),
        Parameter('topics_exclude', value=['/debug/*', DIAGNOSTICS, READY, CLOCK])])
    try:
        end = time.monotonic() + 15.0
        while pub.meas.get_subscription_count() == 0 or pub.truth.get_subscription_count() == 0:
            assert time.monotonic() < end, 'the recorder did not subscribe'
            time.sleep(0.02)
        for k in range(5):
            pub.sample(k)
        for p in (pub.meas, pub.truth):
            assert p.wait_for_all_acked(Duration(seconds=10))
        assert node.bag.counts() == {MEASUREMENT.topic: 0, PLANT_TRUTH.topic: 0}
        node.sweep()
        assert node.bag.counts() == {MEASUREMENT.topic: 5, PLANT_TRUTH.topic: 5}
        assert node.status()['swept'] == {MEASUREMENT.topic: 5, PLANT_TRUTH.topic: 5}
    finally:
        node.close()
        node.destroy_node()
        pub.destroy_node()
    msgs, _ = read_rosbags(tmp_path / 'bag')
    assert [tuple(v) for _, v in msgs[MEASUREMENT.topic]] == [measurement(k) for k in range(5)]


def test_sim_time_stamps_from_clock(ros_context, tmp_path):
    bag = tmp_path / 'bag'
    rec = InProcess(ros_context, output=str(bag), timestamp='sim', discovery_period=0.05,
                    topics_exclude=['/debug/*', DIAGNOSTICS, READY])
    pub = Publisher(ros_context)
    n = 300
    try:
        pub.wait_matched()
        pub.run(n, rate=1000)
        rec.wait_counts({t: n for t in TOPICS})
    finally:
        rec.stop()
    msgs, _ = read_rosbags(bag)
    assert [s for s, _ in msgs[CLOCK]] == [clock_ns(k) for k in range(n)]
    clocks = {0} | {clock_ns(k) for k in range(n)}
    for topic in TOPICS[1:]:
        # the last /clock received before the message (0 before any); the readers of
        # different topics are served in no fixed order, so which one is not asserted
        stamps = [s for s, _ in msgs[topic]]
        assert set(stamps) <= clocks
        assert stamps == sorted(stamps)


def test_latched_and_mixed_reliability_topics(ros_context, tmp_path):
    bag = tmp_path / 'bag'
    node = Node('talkers', context=ros_context)
    latched = node.create_publisher(String, '/latched', QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data='before the recorder'))   # kept for a transient-local reader
    rec = InProcess(ros_context, output=str(bag), discovery_period=0.05,
                    topics_exclude=[DIAGNOSTICS, READY])
    reliable = node.create_publisher(String, '/x', 10)
    try:
        end = time.monotonic() + 10
        while reliable.get_subscription_count() == 0:
            assert time.monotonic() < end
            time.sleep(0.02)
        reliable.publish(String(data='a1'))
        # a best-effort writer never matches a reliable reader: the recorder re-subscribes
        best_effort = node.create_publisher(String, '/x', QoSProfile(
            depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        while best_effort.get_subscription_count() == 0:
            assert time.monotonic() < end
            time.sleep(0.02)
        best_effort.publish(String(data='b1'))
        reliable.publish(String(data='a2'))
        rec.wait_counts({'/latched': 1, '/x': 3}, timeout=5.0)
    finally:
        rec.stop()
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        got = [(c.topic, reader.deserialize(raw, c.msgtype).data)
               for c, _, raw in reader.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
    assert ('/latched', 'before the recorder') in got
    assert [d for t, d in got if t == '/x'] == ['a1', 'b1', 'a2']
    assert qos['/latched'].durability.name == 'TRANSIENT_LOCAL'


def start_recorder(context, bag, **popen):
    """recorder_node from the sources as a process on ``context``'s domain."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(context.get_domain_id()),
               PYTHONPATH=os.pathsep.join([str(_SRC / 'emv_bringup'), str(_SRC / 'emv_plant'),
                                           os.environ.get('PYTHONPATH', '')]))
    return subprocess.Popen([sys.executable, '-m', 'emv_bringup.recorder_node', '--ros-args',
                             '-p', f'output:={bag}',
                             '-p', f'topics_exclude:=[/debug/*,{DIAGNOSTICS},{READY}]',
                             '-p', 'discovery_period:=0.05'], env=env, **popen)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_subprocess_signal_leaves_a_complete_bag(ros_context, tmp_path, sig):
    bag = tmp_path / 'bag'
    proc = start_recorder(ros_context, bag, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True)
    pub = Publisher(ros_context)
    try:
        pub.wait_matched()
        pub.run()
        publisher_info = info_of(pub)
        proc.send_signal(sig)   # right away: what is still queued is drained, not lost
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    assert 'executor: events' in out
    for topic in TOPICS:
        assert f'{topic}: {N}' in out   # the per-topic counts logged at shutdown
    check_bag(bag, N, publisher_info)


def test_sigkill_loses_only_the_open_chunk_and_recovers(ros_context, tmp_path):
    """After SIGKILL the mcap stream reader reads every closed chunk of the file
    as it is; ``bag_recover`` makes it a complete bag for rosbags and mcap."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    from emv_bringup.recover import recover
    bag = tmp_path / 'bag'
    proc = start_recorder(ros_context, bag, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
    pub = Publisher(ros_context)
    n = 3 * N                       # about 3 MiB: a few chunks closed, one open
    try:
        pub.wait_matched()
        pub.run(n, rate=2 * RATE)
        time.sleep(1.0)             # everything received and written to the open chunk
    finally:
        proc.kill()
        proc.wait(10)
    assert not (bag / 'metadata.yaml').exists()    # killed: nothing was closed
    (path,) = bag.glob('*.mcap')
    streamed, sizes = {}, {}
    with path.open('rb') as f:
        channels = {}
        try:
            for record in StreamReader(f).records:
                if type(record).__name__ == 'Channel':
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels[record.channel_id]
                    streamed[topic] = streamed.get(topic, 0) + 1
                    sizes[topic] = len(record.data) + 31     # MCAP message record size
        except Exception:    # noqa: BLE001 - the truncated tail ends the stream
            pass
    lost = {t: n - streamed.get(t, 0) for t in TOPICS}
    assert sum(streamed.values()) > 0
    # only the chunk being filled is lost: rosbags closes a chunk beyond 1 MiB
    assert sum(lost[t] * sizes[t] for t in TOPICS) <= 2**20 + max(sizes.values())
    counts = recover(bag, tmp_path / 'recovered')
    assert counts == streamed
    msgs, _ = read_rosbags(tmp_path / 'recovered')
    mmsgs, summary, _ = read_mcap(tmp_path / 'recovered')
    for topic in TOPICS:    # a prefix of what was published, intact, through both readers
        assert [v for _, v in msgs[topic]] == [expected_values(topic, k)
                                               for k in range(streamed[topic])]
        assert mmsgs[topic] == msgs[topic]
    meta = read_metadata(tmp_path / 'recovered')
    assert meta['message_count'] == sum(streamed.values())
    offered = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
               for t in meta['topics_with_message_count']}
    assert all(q[0]['reliability'] == 'reliable' for q in offered.values())


def test_bad_output_exits_with_code_2(tmp_path, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain),
               PYTHONPATH=os.pathsep.join([str(_SRC / 'emv_bringup'), str(_SRC / 'emv_plant'),
                                           os.environ.get('PYTHONPATH', '')]))
    res = subprocess.run([sys.executable, '-m', 'emv_bringup.recorder_node', '--ros-args',
                          '-p', f'output:={tmp_path}'], env=env, capture_output=True, text=True,
                         timeout=30)
    assert res.returncode == 2
    assert "parameter 'output'" in res.stderr and 'exists already' in res.stderr


# -- the pure part ------------------------------------------------------------


def test_subscription_matches_every_publisher():
    reliable = qos_from_profile(EMV_QOS)
    best_effort = qos_from_profile(QoSProfile(depth=5,
                                              reliability=ReliabilityPolicy.BEST_EFFORT))
    latched = qos_from_profile(QoSProfile(depth=1,
                                          durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert subscription_policy([reliable]) == (True, False)
    assert subscription_policy([reliable, best_effort]) == (False, False)   # DDS matching rules
    assert subscription_policy([latched]) == (True, True)
    assert subscription_policy([latched, reliable]) == (True, False)
    assert subscription_policy([]) == (False, False)


def test_qos_mapping_of_discovered_profiles():
    from rclpy.duration import Infinite
    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT)
    profile.deadline = Infinite
    q = qos_from_profile(profile)
    assert (q.history.name, q.depth, q.reliability.name) == ('KEEP_LAST', 7, 'BEST_EFFORT')
    # rmw's infinite duration is rosbag2's {sec: 9223372036, nsec: 854775807}
    assert (q.deadline.sec, q.deadline.nsec) == (9223372036, 854775807)


def test_bag_refuses_to_overwrite_and_unknown_types(tmp_path):
    with pytest.raises(BagError, match='exists already'):
        Bag(tmp_path)
    bag = Bag(tmp_path / 'b')
    with pytest.raises(BagError, match='cannot record'):
        bag.add_topic('/x', 'nosuch_msgs/msg/Thing')
    bag.register_msg('nosuch_msgs/msg/Thing', 'float64 x\nbuiltin_interfaces/Time stamp\n')
    bag.add_topic('/x', 'nosuch_msgs/msg/Thing')
    bag.close()
    assert read_metadata(tmp_path / 'b')['topics_with_message_count'][0]['message_count'] == 0


def test_a_stalled_recorder_keeps_the_rare_messages_of_a_flood(ros_context, tmp_path):
    """A 10 kHz run on two busy CPUs: the recorder's process waits for a CPU while
    the per-sample topics pour in.  Its shared-memory port then overflows and
    drops what arrives, the rare records too; with the bench's Fast DDS profile
    (scripts/env.sh) the port holds the backlog and the heartbeats repair the
    rest before the writer is gone.  Stalled here with SIGSTOP."""
    rare = '/emv/cycle_metrics'
    bag = tmp_path / 'bag'
    proc = start_recorder(ros_context, bag, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True)
    node = Node('flood', context=ros_context)
    flood = node.create_publisher(Float64MultiArray, MEASUREMENT.topic, EMV_QOS)
    metrics = node.create_publisher(Float64MultiArray, rare, EMV_QOS)
    msg = wire.message(MEASUREMENT)
    try:
        end = time.monotonic() + 15.0
        while flood.get_subscription_count() == 0 or metrics.get_subscription_count() == 0:
            assert time.monotonic() < end, 'the recorder did not subscribe'
            time.sleep(0.02)
        proc.send_signal(signal.SIGSTOP)
        for k in range(4000):      # 0.4 s of a 10 kHz loop, one rare message per 40 ms
            flood.publish(wire.pack(MEASUREMENT, measurement(k), msg=msg))
            if k % 400 == 0:
                metrics.publish(Float64MultiArray(data=[float(k // 400)]))
        proc.send_signal(signal.SIGCONT)
        for k in range(4000, 8000):   # the flood goes on while the recorder catches up
            flood.publish(wire.pack(MEASUREMENT, measurement(k), msg=msg))
        # the supervisor's flush at its exit (ilc_supervisor_node.flush)
        metrics.wait_for_all_acked(Duration(seconds=2))
        node.destroy_node()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.communicate()
    assert os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE', '').endswith('fastdds.xml')
    assert f'{rare}: 10' in out, out[-2000:]
