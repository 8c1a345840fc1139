"""plant_node parameters: every bad value fails with its name and range."""

import os
import subprocess
from pathlib import Path

import pytest

from emv_common.parameters import ParameterError

from emv_plant.parameters import check

ROOT = Path(__file__).resolve().parents[1]
PLANT = ROOT / 'ros2_ws/install/emv_plant/lib/emv_plant/plant_node'


def test_defaults_follow_the_contract():
    p = check({})
    assert (p['model'], p['sample_time'], p['mode'], p['initial_state']) == \
        ('hoffmann2003', 1e-4, 'lockstep', 'closed')
    assert p['supply_voltage'] == 200.0
    assert check({'model': 'chung2007'})['supply_voltage'] == 42.0
    assert check({'model': 'peterson2006', 'supply_voltage': 150})['supply_voltage'] == 150.0


@pytest.mark.parametrize('name, value', [
    ('model', 'nope'), ('sample_time', 0.0), ('sample_time', float('nan')), ('mode', 'fast'),
    ('seed', -1), ('initial_state', 'half'), ('initial_hold_voltage', -5.0),
    ('initial_hold_voltage', 500.0), ('supply_voltage', -1.0), ('gas_force_peak', float('inf')),
    ('restitution', 1.0), ('pwm_bits', 40), ('sensor_noise', 'yes'), ('eddy_currents', True),
])
def test_bad_values_name_the_parameter(name, value):
    with pytest.raises(ParameterError, match=f"'{name}'"):
        check({name: value})


def test_unknown_parameter():
    with pytest.raises(ParameterError, match='modle'):
        check({'modle': 'x'})


def test_installed_node_exits_nonzero_with_the_message(tmp_path, ros_domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
    r = subprocess.run([str(PLANT), '--ros-args', '-p', 'model:=bogus'], env=env,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "parameter 'model'" in r.stderr and 'peterson2006' in r.stderr


_CONFIGS = ROOT / 'ros2_ws' / 'src' / 'emv_bringup' / 'config'


@pytest.mark.parametrize('config', sorted(p.name for p in _CONFIGS.glob('*.yaml')))
def test_a_command_line_p_outranks_the_configuration(ros_domain, config):
    """run_testbench and the benchmarks give ``-p name:=value`` after the
    configuration file: it must win over the node's section there (a ``/**``
    block in the file made rcl rank a node's own section above every ``-p``;
    benchmarks/run_all's lock-step runs then waited for a supervisor forever)."""
    import rclpy
    from rclpy.context import Context

    from emv_controller.controller_node import ControllerNode
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain, args=[
        'test', '--ros-args', '--params-file', str(_CONFIGS / config),
        '-p', 'wait_for_supervisor:=false', '-p', 'initial_state:=open'])
    try:
        node = ControllerNode(context=ctx)
        assert node.loop.params['wait_for_supervisor'] is False
        assert node.loop.params['initial_state'] == 'open'
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
