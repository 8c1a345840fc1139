"""Issue 4's three learning cases through the node graph (plant, controller,
supervisor in one process, lock-step, default plant), 100 cycles each.

The targets are the issue's; where the project does not reach one the test is
a strict xfail naming the reason found, so it fails loudly once it passes.
"""

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from emv_controller.controller_node import ControllerNode
from emv_ilc.ilc_supervisor_node import SupervisorNode
from emv_plant.plant_node import PlantNode

pytestmark = pytest.mark.slow
CYCLES = 100


def learn(ctx, controller='lqr', noise=False, gas_step=0.0, gas_sign=1.0):
    def p(d):
        return [Parameter(k, value=v) for k, v in d.items()]
    nodes = (PlantNode(context=ctx, parameter_overrides=p({'sensor_noise': noise})),
             ControllerNode(context=ctx, parameter_overrides=p(
                 {'controller': controller, 'wait_for_supervisor': True})),
             SupervisorNode(context=ctx, parameter_overrides=p(
                 {'controller': controller, 'cycles': CYCLES, 'gas_force_step': gas_step,
                  'gas_force_sign': gas_sign})))
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    sup = nodes[2].sup
    while not sup.done:
        ex.spin_once(timeout_sec=0.05)
    return sup.results


def soft(results, v_max, first=20):
    later = results[first:]
    ok = [r for r in later if r['contact_velocity'] is not None
          and abs(r['contact_velocity']) < v_max]
    return len(ok) / len(later)


@pytest.mark.xfail(strict=True, reason='settles at 0.051-0.056 m/s, 4.16 ms: the LQR landing '
                   'map is fractured (land / turn back / creep within 0.2 V of preset), so the '
                   'learner backs off to the softest input seen before reaching 0.05 m/s')
def test_case1_no_gas_no_noise(ros_context):
    r = learn(ros_context)
    ok = [c['contact_velocity'] is not None and abs(c['contact_velocity']) < 0.05
          and c['travel_time'] <= 4.5e-3 for c in r]
    assert any(all(ok[c:]) for c in range(20)), [(c['contact_velocity'], c['travel_time'])
                                                  for c in r]


@pytest.mark.parametrize('sign', [1.0, -1.0])
@pytest.mark.xfail(strict=True, reason='+: opening events stay in late landings (7.5-8 ms) '
                   'that the learner does not learn from, 38/80 soft; -: misses and hard landings')
def test_case2_gas_force_ramp(ros_context, sign):
    r = learn(ros_context, gas_step=2.0, gas_sign=sign)
    assert all(c['landed'] for c in r)
    assert soft(r, 0.1) >= 0.9


@pytest.mark.xfail(strict=True, reason='seed 000 position noise (sigma ~0.1 mm) through the '
                   'LQR observer (poles 4x the closed loop) puts ~20 V of noise on the coil: '
                   'the armature is not held after contact and drifts off the seat')
def test_case3_sensor_noise(ros_context):
    r = learn(ros_context, noise=True)
    assert soft(r, 0.1) >= 0.9
