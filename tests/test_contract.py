"""The wire contract's layouts serve the ROS-free cores without ROS."""

import subprocess
import sys
import textwrap
from types import SimpleNamespace

import pytest

from emv_plant import contract

# a process in which rclpy and the message packages cannot be imported, as in a
# venv without them
_WITHOUT_ROS = textwrap.dedent('''
    import importlib.abc, sys

    class Hide(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split('.')[0] in {'rclpy', 'std_msgs', 'diagnostic_msgs',
                                      'rosgraph_msgs', 'builtin_interfaces'}:
                raise ImportError(f'{name} is hidden')

    sys.meta_path.insert(0, Hide())
''')


def test_the_ros_free_cores_import_without_rclpy():
    code = _WITHOUT_ROS + textwrap.dedent('''
        import emv_ilc.supervisor, emv_ilc.learners, emv_bringup.analysis
        from emv_plant.contract import MEASUREMENT
        assert 'rclpy' not in sys.modules and 'std_msgs' not in sys.modules
        print(MEASUREMENT.label)
    ''')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == 'n,t,y,i_l,i_u,phi_l,phi_u'


def test_unpack_takes_any_float64multiarray_shaped_object():
    """A bag reader's message is not rclpy's class: unpack reads data and layout."""
    dim = SimpleNamespace(label=contract.VOLTAGE_COMMAND.label, size=3, stride=3)
    msg = SimpleNamespace(data=[4.0, 12.5, 0.0], layout=SimpleNamespace(dim=[dim]))
    assert contract.VOLTAGE_COMMAND.unpack(msg) == (4.0, 12.5, 0.0)
    msg.data[1] = float('nan')
    with pytest.raises(contract.FieldError, match='non-finite'):
        contract.VOLTAGE_COMMAND.unpack(msg)


def test_the_qos_profiles_are_built_once_on_first_use():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    assert contract.EMV_QOS is contract.EMV_QOS
    assert contract.EMV_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert contract.EMV_QOS.durability == DurabilityPolicy.VOLATILE
    assert contract.READY_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    with pytest.raises(AttributeError, match='NO_SUCH_QOS'):
        contract.NO_SUCH_QOS  # noqa: B018
