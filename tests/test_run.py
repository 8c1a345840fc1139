"""emv_bringup.run: the loop without DDS equals the node graph's lock-step run."""

import math

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from emv_bringup.run import RunConfig, node_parameters, run
from emv_controller.controller_node import ControllerNode
from emv_ilc.ilc_supervisor_node import SupervisorNode
from emv_plant.plant_node import PlantNode

pytestmark = pytest.mark.slow


def through_the_nodes(context, cfg):
    """The same configuration through plant_node, controller_node and
    ilc_supervisor in one process (the wire, lock-step)."""
    p = node_parameters(cfg)
    nodes = [cls(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in p[name].items()])
        for cls, name in ((PlantNode, 'plant_node'), (ControllerNode, 'controller_node'),
                          (SupervisorNode, 'ilc_supervisor'))]
    ex = SingleThreadedExecutor(context=context)
    for n in nodes:
        ex.add_node(n)
    try:
        while not nodes[2].sup.done:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
    return nodes[2].sup.results


@pytest.mark.parametrize('cfg', [
    RunConfig(cycles=8, noise=True, seed=4, gas_force_step=4.0, gas_force_sign=-1.0,
              supervisor={'gas_force_every': 2}),
    RunConfig(controller='posflux', model='peterson2006', cycles=6, ilc_settings='svd'),
], ids=['lqr-best-noise-gas', 'posflux-svd'])
def test_event_by_event_equal_to_the_node_graph(ros_context, cfg):
    nodes = through_the_nodes(ros_context, cfg)
    alone = run(cfg)
    assert [r['cycle'] for r in alone] == [r['cycle'] for r in nodes] == list(range(cfg.cycles))
    for a, b in zip(alone, nodes):
        assert a['event'] == b['event'] and a['landed'] == b['landed']
        for key in ('contact_velocity', 'travel_time', 'switch_time', 'coil_energy'):
            if a[key] is None or b[key] is None:
                assert a[key] is b[key] is None, key
            else:
                assert math.isclose(a[key], b[key], rel_tol=0.0, abs_tol=1e-9), key
        assert a['gas_force_peak'] == b['gas_force_peak']
