"""The composed single-process mode: the same lock-step run as separate processes,
to the last bit (summary.json and every recorded command, record and metric)."""

import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from emv_common.schema import (CYCLE_METRICS, EVENT_RECORD, FEEDFORWARD, MEASUREMENT, PLANT_CONTACT,
                               PLANT_TRUTH, VALVE_COMMAND, VOLTAGE_COMMAND)

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'run_testbench.sh'
# every message on these topics is part of the run's result
EXACT = (EVENT_RECORD.topic, FEEDFORWARD.topic, VALVE_COMMAND.topic, CYCLE_METRICS.topic,
         PLANT_CONTACT.topic)
# the plant re-publishes its current sample while it waits (discovery, or a command lost
# under load) and the controller answers a repeat with its last command again: compared
# per sample n, a repeat equal to the first
PER_SAMPLE = (MEASUREMENT.topic, PLANT_TRUTH.topic, VOLTAGE_COMMAND.topic)


def _bits(values):
    return tuple(struct.pack('<d', float(x)) for x in values)     # NaN-safe equality


def _messages(bag):
    """``{topic: [(labels, data bits), ...]}`` in recorded order."""
    out = {}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic in EXACT + PER_SAMPLE]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append(
                (tuple((d.label, d.size, d.stride) for d in msg.layout.dim), _bits(msg.data)))
    for topic in PER_SAMPLE:
        samples = {}
        for labels, data in out.get(topic, []):
            assert samples.setdefault(data[0], data) == data    # a re-publish repeats it
        out[topic] = sorted(samples.items())
    return out


def _run(tmp_path, domain, *extra):
    out = tmp_path / ('composed' if extra else 'processes')
    r = subprocess.run(['bash', str(SCRIPT), '--cycles', '20', '--gas-force-ramp', '20',
                        '--out', str(out), *extra],
                       env=dict(os.environ, ROS_DOMAIN_ID=str(domain)), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / 'summary.json').read_text()), _messages(out / 'bag')


@pytest.mark.slow
def test_composed_run_is_bit_identical_to_the_multi_process_run(tmp_path, ros_domain):
    # ILC on, and a gas-force step at the 10th opening, cycle 18 (a parameter
    # service call between events)
    summary, bag = _run(tmp_path, ros_domain)
    summary_c, bag_c = _run(tmp_path, ros_domain, '--composed')
    assert len(summary['cycles']) == 20
    assert all(c['landed'] or c['recovered'] for c in summary['cycles'])
    assert json.dumps(summary_c['cycles']) == json.dumps(summary['cycles'])
    for topic in EXACT + PER_SAMPLE:
        assert bag[topic], topic
        assert bag_c[topic] == bag[topic], topic
    # the learner changed the feedforward between cycles, and the gas force came
    assert len({ff for _, ff in bag[FEEDFORWARD.topic]}) > 1
    assert {data[PLANT_TRUTH.i_f_gas] for _, data in bag[PLANT_TRUTH.topic]} > {_bits([0.0])[0]}


def _composed(domain, *args):
    return subprocess.run([sys.executable, '-m', 'emv_bringup.composed', *args],
                          env=dict(os.environ, ROS_DOMAIN_ID=str(domain)), capture_output=True,
                          text=True, timeout=60)


def test_bad_parameter_exits_2_naming_it(ros_domain):
    r = _composed(ros_domain, '--ros-args', '-p', 'model:=nonsense')
    assert r.returncode == 2
    assert 'model' in r.stderr and 'Traceback' not in r.stderr


def test_unknown_node_is_refused(ros_domain):
    r = _composed(ros_domain, '--nodes', 'plant_node,recorder_node')
    assert r.returncode == 2 and 'recorder_node' in r.stderr
