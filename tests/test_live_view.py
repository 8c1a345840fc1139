"""The live view: a WebSocket client (no browser) subscribes to the Foxglove
server and gets the run's events, samples and cycle figures by field name."""

import math
import os
import re
import socket
import subprocess
import time
from pathlib import Path

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from emv_bringup.analysis import load
from emv_bringup.live_node import LiveNode
from emv_bringup.live_view import CHANNELS, LiveClient, layout
from emv_common import wire
from emv_common.schema import CYCLE_METRICS, EVENT_RECORD
from emv_common.wire import EMV_QOS
from emv_controller.controller_node import ControllerNode
from emv_plant.plant_node import PlantNode
from test_plant_node import spin_until

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'docs' / 'foxglove_layout.json'
SCRIPT = ROOT / 'scripts' / 'run_testbench.sh'


def _same(live, sent):
    return live is None if math.isnan(sent) else live == sent


def test_a_client_gets_each_event_and_cycle_by_field_name(ros_context):
    live = LiveNode(context=ros_context, parameter_overrides=[
        Parameter('port', value=0), Parameter('stride', value=1), Parameter('max_rate', value=1e3)])
    client = LiveClient(live.view.port)
    records = []
    listener = Node('listener', context=ros_context)
    listener.create_subscription(Float64MultiArray, EVENT_RECORD.topic,
                                 records.append, EMV_QOS)
    metrics = listener.create_publisher(Float64MultiArray, CYCLE_METRICS.topic, EMV_QOS)
    # made now, so that discovery has matched it to the live node before it
    # publishes (one made just before publishing lost its message under load)
    malformed = listener.create_publisher(Float64MultiArray, EVENT_RECORD.topic, EMV_QOS)
    nodes = [live, listener,
             PlantNode(context=ros_context),
             ControllerNode(context=ros_context, parameter_overrides=[
                 Parameter('auto_cycles', value=2), Parameter('auto_interval', value=0.005)])]
    ex = SingleThreadedExecutor(context=ros_context)
    for n in nodes:
        ex.add_node(n)
    try:
        spin_until(ex, lambda: len(records) == 2, timeout=60)
        figures = (0.0, -1.0, 0.0, math.nan, math.nan, 3.1e-3, 2e-5, 180.0, 0.5, 0.0, 0.0)
        metrics.publish(wire.pack(CYCLE_METRICS, figures))
        records = [EVENT_RECORD.unpack(m) for m in records]
        bad = wire.pack(EVENT_RECORD, *records[0])
        bad.layout.dim[1].label = 'k,n,t'
        time.sleep(0.01)                     # not skipped: 1 ms after the last event at most
        spin_until(ex, lambda: malformed.get_subscription_count() >= 2)   # live, listener
        # and the live node's reader has matched it too: a writer that sees the
        # reader first can send before the reader knows it (lost under load)
        live_records = next(sub for sub in live.subscriptions
                            if sub.topic_name == EVENT_RECORD.topic)
        spin_until(ex, lambda: live_records.get_publisher_count() >= 2)   # controller, it
        malformed.publish(bad)
        rows = sum(len(r) for _, r in records)
        spin_until(ex, lambda: live.rejected == 1 and
                   len(client.messages['/live/samples']) == rows and
                   len(client.messages['/live/cycle_metrics']) == 1 and
                   len(client.messages['/live/event']) == 2)
    finally:
        client.close()
    for (header, rows), event in zip(records, client.messages['/live/event']):
        assert set(event) == set(EVENT_RECORD.header.fields) | set(EVENT_RECORD.samples.fields)
        for i, name in enumerate(EVENT_RECORD.header.fields):
            assert _same(event[name], header[i])
        for i, name in enumerate(EVENT_RECORD.samples.fields):
            assert len(event[name]) == len(rows)
            assert all(_same(x, row[i]) for x, row in zip(event[name], rows))
    samples = client.messages['/live/samples']
    sent = [(h[0], h[1]) + row for h, rows in records for row in rows]
    assert len(samples) == len(sent)
    for s, w in zip(samples, sent):
        assert all(_same(s[name], x) for name, x in
                   zip(('cycle', 'event') + EVENT_RECORD.samples.fields, w))
    (cycle,) = client.messages['/live/cycle_metrics']
    assert all(_same(cycle[name], x) for name, x in zip(CYCLE_METRICS.fields, figures))
    assert cycle['contact_velocity'] is None                       # NaN: none
    assert live.status()['rejected'] == 1


def test_events_sooner_than_max_rate_are_skipped_unread(ros_context):
    live = LiveNode(context=ros_context, parameter_overrides=[
        Parameter('port', value=0), Parameter('max_rate', value=1e-3)])
    writer = Node('writer', context=ros_context)
    pub = writer.create_publisher(Float64MultiArray, EVENT_RECORD.topic, EMV_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (live, writer):
        ex.add_node(n)
    spin_until(ex, lambda: pub.get_subscription_count() == 1)
    row = (0.0,) * len(EVENT_RECORD.samples.fields)
    rest = (0.0,) * (len(EVENT_RECORD.header.fields) - 1)
    for cycle in range(3):
        pub.publish(wire.pack(EVENT_RECORD, (cycle,) + rest, [row]))
    spin_until(ex, lambda: live.skipped == 2)
    assert live.view.sent['/live/event'] == 1 and live.status()['skipped_events'] == 2
    live.destroy_node()


def test_the_shipped_layout_is_the_generated_one_and_plots_existing_fields():
    assert LAYOUT.read_text() == layout().to_json() + '\n'
    paths = re.findall(r'"value":"(/live/[a-z_]+)\.([a-z_]+)(?:\[:\])?"', LAYOUT.read_text())
    assert len(paths) >= 10
    for channel, name in paths:
        scalars, arrays = CHANNELS[channel]
        assert name in scalars + arrays


@pytest.mark.slow
def test_run_testbench_live_serves_the_runs_events(tmp_path, ros_domain):
    """``run_testbench.sh --live``: a client that connects while the run starts
    gets its events, each equal to the bagged record of its cycle."""
    with socket.socket() as s:             # a port free now
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    out = tmp_path / 'run'
    p = subprocess.Popen(['bash', str(SCRIPT), '--cycles', '6', '--no-ilc', '--live-port',
                          str(port), '--out', str(out)],
                         env=dict(os.environ, ROS_DOMAIN_ID=str(ros_domain)),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline, client = time.monotonic() + 120, None
    try:
        while client is None and time.monotonic() < deadline and p.poll() is None:
            try:
                client = LiveClient(port)
            except OSError:
                time.sleep(0.1)
        text, _ = p.communicate(timeout=300)
    finally:
        if client is not None:
            client.close()
    assert p.returncode == 0 and client is not None, text
    bagged = {int(h[0]): (h, rows) for h, rows in load(out / 'bag').records}
    events = client.messages['/live/event']
    assert events, text
    for event in events:
        header, rows = bagged[int(event['cycle'])]
        assert all(_same(x, row[EVENT_RECORD.samples.i_y]) for x, row in zip(event['y'], rows))
        assert len(event['y']) == len(rows)
    assert len(client.messages['/live/cycle_metrics']) >= len(events) - 1
