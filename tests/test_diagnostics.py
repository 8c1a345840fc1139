"""/diagnostics (every node's health) and the real-time plant's command watchdog (issue 8)."""

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from emv_common.diagnostics import ERROR, OK, WARN, flatten, health, node_of
from emv_common.schema import DIAGNOSTICS
from test_plant_node import make_graph, spin_until


def test_levels_follow_faults_warnings_and_new_rejections():
    v = flatten({'sample': 3, 'rejected': {'non_finite': 2, 'stale': 1}})
    assert v == {'sample': 3, 'rejected.non_finite': 2, 'rejected.stale': 1}
    level, text = health(v)
    assert level == WARN and 'non_finite: 2' in text and text.startswith('3 ')
    assert health(v, previous=v) == (OK, 'ok')             # nothing new since the last report
    assert health(dict(v, warning='2 cycles skipped'), v) == (WARN, '2 cycles skipped')
    assert health(dict(v, fault='no measurement'), v) == (ERROR, 'no measurement')


def test_plant_reports_rejected_commands_on_diagnostics(ros_context):
    plant, client, ex = make_graph(ros_context, None, model='hoffmann2003')
    got = []
    client.create_subscription(DiagnosticArray, DIAGNOSTICS, got.append, 10)
    plant.diagnostics._timer.cancel()      # published on demand here, not every second
    end = time.monotonic() + 10
    while client.pub.get_subscription_count() == 0 and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    for bad in ([0.0, float('nan'), 0.0], [0.5, 1.0, 1.0], [0.0, 1.0]):
        client.send(bad)
    spin_until(ex, lambda: sum(plant.plant.rejected.values()) == 3)
    assert plant.diagnostics.publish()[0] == WARN
    assert plant.diagnostics.publish()[0] == OK
    spin_until(ex, lambda: len(got) == 2)
    (first,), (second,) = got[0].status, got[1].status
    assert first.level == DiagnosticStatus.WARN and second.level == DiagnosticStatus.OK
    assert first.name == 'plant_node: health' and first.hardware_id == 'plant_node'
    assert node_of(first.name) == 'plant_node' and node_of('plant_node: other') is None
    values = {kv.key: kv.value for kv in first.values}
    assert values['rejected.non_finite'] == '1' and values['rejected.bad_index'] == '1'
    assert values['rejected.field_count'] == '1'


def test_realtime_plant_releases_both_coils_when_commands_stop(ros_context):
    plant, client, ex = make_graph(ros_context, None, model='hoffmann2003', mode='realtime',
                                   sample_time=2e-3, command_timeout=0.1)
    spin_until(ex, lambda: plant.plant.sim.n >= 5)
    client.send([float(plant.plant.sim.n), 0.0, 50.0])
    spin_until(ex, lambda: plant.plant.held == (0.0, 50.0))
    spin_until(ex, lambda: plant.plant.held == (0.0, 0.0), timeout=5.0)
    assert plant.plant.watchdog_trips == 1
    client.send([float(plant.plant.sim.n), 0.0, 60.0])      # commands again: applied again
    spin_until(ex, lambda: plant.plant.held == (0.0, 60.0))
    assert plant.status()['watchdog_trips'] == 1
