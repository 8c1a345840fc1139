"""scripts/run_testbench.sh end to end: exit code, summary.json against the
contract, the bag against summary.json, the plots; and an interrupted run."""

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import sys

import pytest

from emv_bringup.analysis import load
from emv_bringup.compare import main as compare_main
from emv_bringup.replay import offline_ilc
from emv_bringup.startup_check import check
from emv_common.schema import PLANT_CONTACT, PLANT_TRUTH
from emv_common.wire import EMV_QOS

pytestmark = pytest.mark.slow
SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'run_testbench.sh'


def env(domain):
    return dict(os.environ, ROS_DOMAIN_ID=str(domain))


def test_short_run_writes_bag_summary_and_plots(tmp_path, ros_domain):
    out = tmp_path / 'run'
    r = subprocess.run(['bash', str(SCRIPT), '--cycles', '4', '--out', str(out)],
                       env=env(ros_domain), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert '(4 of 4)' in r.stdout                               # progress shown live
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['model'] == 'hoffmann2003' and summary['controller'] == 'lqr'
    assert [c['cycle'] for c in summary['cycles']] == [0, 1, 2, 3]
    assert [c['event'] for c in summary['cycles']] == ['open', 'close', 'open', 'close']
    for c in summary['cycles']:
        assert set(c) >= {'cycle', 'event', 'landed', 'contact_velocity', 'travel_time'}
        assert c['landed'] and 0.0 < c['travel_time'] < 0.01
    # the controller's last report of the coils: the design's, as their holds measure them
    coils = summary['coil_resistance']
    assert coils['design'] == 50.0 and coils['compensation'] is True
    assert coils['lower'] == pytest.approx(50.0, rel=1e-3)
    assert coils['upper'] == pytest.approx(50.0, rel=1e-3)
    # the bag holds every topic, and its contacts are the summary's impacts
    run = load(out / 'bag')
    for topic in ('/clock', '/emv/measurement', '/emv/plant_truth', '/emv/plant_contact',
                  '/emv/voltage_command', '/emv/event_record', '/emv/valve_command',
                  '/emv/feedforward', '/emv/cycle_metrics'):
        assert run.counts.get(topic, 0) > 0, topic
    meta = (out / 'bag' / 'metadata.yaml').read_text()
    assert 'version: 9' in meta and 'ros_distro: jazzy' in meta and 'mcap' in meta
    impacts = {round(v, 12) for t, v, seat in run.contacts}
    assert {round(c['contact_velocity'], 12) for c in summary['cycles']} <= impacts
    assert len(run.live_metrics) == 4
    for name in ('learning_curve.png', 'cycles.png', 'impact_histogram.png'):
        assert (out / name).stat().st_size > 1000
    assert PLANT_CONTACT.label == 't,v,seat'
    # offline, the ILC core over the recorded events commands what the live run did
    rows = offline_ilc(out / 'bag', 'lqr', 'hoffmann2003')
    assert len(rows) == 4 and rows[0][2] is not None
    for cycle, event, live, offline, _ in rows:
        if live is not None:
            assert offline == pytest.approx(live, rel=1e-12)
    assert compare_main([str(out), str(out), '--out', str(tmp_path / 'c.png')]) == 0
    assert (tmp_path / 'c.png').stat().st_size > 1000
    # online replay: every recorded truth sample reaches a subscriber again
    assert replayed_count(out / 'bag', PLANT_TRUTH.topic, ros_domain) == run.counts[PLANT_TRUTH.topic]


def replayed_count(bag, topic, domain):
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import Float64MultiArray
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('replay_listener', context=ctx)
    got = []
    node.create_subscription(Float64MultiArray, topic, got.append, EMV_QOS)
    from rclpy.executors import SingleThreadedExecutor
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    p = subprocess.Popen([sys.executable, '-m', 'emv_bringup.replay', str(bag), '--rate', '0',
                          '--topics', topic], env=env(domain))
    try:
        while p.poll() is None:
            ex.spin_once(timeout_sec=0.05)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    assert p.returncode == 0
    return len(got)


def test_sigint_midway_leaves_a_readable_bag(tmp_path, ros_domain):
    out = tmp_path / 'run'
    p = subprocess.Popen(['bash', str(SCRIPT), '--cycles', '400', '--out', str(out)],
                         env=env(ros_domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         text=True, start_new_session=True)
    deadline = time.monotonic() + 240
    log = out / 'logs' / 'supervisor.log'
    # two records past the three the bag must hold: a record whose first sending
    # the recorder missed (its shared-memory queue full under load) is sent again
    # when a later one shows the gap; the last one before the signal may be lost
    # with its publisher (seen in a fresh-clone run: 2 records after '(3 of 400)')
    while time.monotonic() < deadline:
        if log.exists() and '(5 of 400)' in log.read_text():
            break
        time.sleep(0.2)
    os.killpg(p.pid, signal.SIGINT)
    text, _ = p.communicate(timeout=120)
    assert p.returncode == 130, text
    assert (out / 'bag' / 'metadata.yaml').exists(), text
    run = load(out / 'bag')
    assert run.counts['/emv/plant_truth'] > 100
    assert len(run.records) >= 3
    assert json.loads((out / 'summary.json').read_text())['cycles']


def test_the_startup_check_finds_a_lost_first_event_and_a_second_numbering():
    """The issue's failing run (pi on chung2007): cycle 0 lost to a timeout,
    the supervisor's numbering ahead of the controller's, two openings in a row."""
    ok = [{'cycle': k, 'event': ('open', 'close')[k % 2]} for k in range(6)]
    assert check({'cycles': ok}, 6) == []
    lost = [{'cycle': k, 'event': e} for k, e in
            zip(range(1, 6), ('close', 'open', 'open', 'close', 'open'))]
    problems = check({'cycles': lost}, 6)
    assert len(problems) == 3 and problems[0] == 'cycles [1, 2, 3, 4, 5], not 0..5'
