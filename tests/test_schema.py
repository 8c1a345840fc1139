"""The contract's schema serves the ROS-free cores without ROS, ROS is
imported only where the graph meets the wire, and every row is built from
the schema."""

import ast
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import pytest

from emv_common import schema

_ROS = {'rclpy', 'std_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces',
        'rcl_interfaces'}
# a process in which rclpy and the message packages cannot be imported, as in a
# venv without them
_WITHOUT_ROS = textwrap.dedent(f'''
    import importlib.abc, sys

    class Hide(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name.split('.')[0] in {sorted(_ROS)!r}:
                raise ImportError(f'{{name}} is hidden')

    sys.meta_path.insert(0, Hide())
''')


def test_the_ros_free_cores_import_without_rclpy():
    code = _WITHOUT_ROS + textwrap.dedent('''
        import emv_ilc.supervisor, emv_ilc.learners, emv_bringup.analysis
        from emv_common.schema import MEASUREMENT
        assert 'rclpy' not in sys.modules and 'std_msgs' not in sys.modules
        print(MEASUREMENT.label)
    ''')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == 'n,t,y,i_l,i_u,phi_l,phi_u'


_SRC = Path(__file__).resolve().parents[1] / 'ros2_ws' / 'src'
#: the modules besides the nodes (``*_node.py``) that run on the wire, and why
NODE_TOOLS = {
    'emv_bringup.composed': 'runs plant, controller and supervisor nodes in one process',
    'emv_bringup.fault_drill': 'starts, watches and disturbs a running graph',
    'emv_bringup.learning_cases': 'runs the learning cases through the nodes',
    'emv_bringup.replay': 'publishes a bag on the wire again',
    'emv_controller.sample_publisher': "the real-time loop's publishing process",
}


def _modules():
    """(module name, path) of every package module outside emv_common."""
    return sorted(('.'.join(p.relative_to(pkg).with_suffix('').parts), p)
                  for pkg in _SRC.iterdir() if pkg.name != 'emv_common'
                  for p in (pkg / pkg.name).rglob('*.py'))


def _imported(path):
    """Names of the modules ``path`` imports (anywhere in it, absolute imports)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level:
            yield node.module


def test_only_nodes_and_node_tools_import_ros_outside_emv_common():
    imports = {name: set(_imported(path)) for name, path in _modules()}
    ros = {name for name, mods in imports.items() if any(m.split('.')[0] in _ROS for m in mods)}
    allowed = {name for name in imports if name.endswith('_node')} | set(NODE_TOOLS)
    assert ros - allowed == set()
    for tool in NODE_TOOLS:               # each named tool really meets the wire
        assert tool in ros or any(m.endswith('_node') for m in imports[tool]), tool


def test_every_core_module_imports_without_rclpy():
    """Everything but the nodes and node tools, in one process with ROS hidden."""
    cores = [name for name, _ in _modules() if not name.endswith(('_node', '__init__'))
             and name not in NODE_TOOLS]
    assert len(cores) > 40
    code = _WITHOUT_ROS + textwrap.dedent(f'''
        import importlib
        for name in {cores!r}:
            importlib.import_module(name)
        assert 'rclpy' not in sys.modules
    ''')
    p = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]


def test_unpack_takes_any_float64multiarray_shaped_object():
    """A bag reader's message is not rclpy's class: unpack reads data and layout."""
    dim = SimpleNamespace(label=schema.VOLTAGE_COMMAND.label, size=3, stride=3)
    msg = SimpleNamespace(data=[4.0, 12.5, 0.0], layout=SimpleNamespace(dim=[dim]))
    assert schema.VOLTAGE_COMMAND.unpack(msg) == (4.0, 12.5, 0.0)
    msg.data[1] = float('nan')
    with pytest.raises(schema.FieldError, match='non-finite'):
        schema.VOLTAGE_COMMAND.unpack(msg)


def test_the_wire_module_holds_the_qos_and_builds_what_unpack_reads():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

    from emv_common import wire
    assert wire.EMV_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert wire.EMV_QOS.durability == DurabilityPolicy.VOLATILE
    assert wire.EMV_QOS.depth >= 10                       # CONTRACT.md
    assert wire.READY_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    row = schema.MEASUREMENT.row(n=3.0, t=3e-4, y=4e-3, i_l=0.0, i_u=1.5, phi_l=0.0, phi_u=0.2)
    assert schema.MEASUREMENT.unpack(wire.pack(schema.MEASUREMENT, row)) == row
    rec = schema.EVENT_RECORD
    header = rec.header.row(**{f: float(i) for i, f in enumerate(rec.header.fields)})
    samples = [rec.samples.row(**dict.fromkeys(rec.samples.fields, float(k))) for k in range(3)]
    assert rec.unpack(wire.pack(rec, header, samples)) == (header, samples)
    with pytest.raises(schema.FieldError, match='needs 3 values'):
        wire.pack(schema.VOLTAGE_COMMAND, (1.0, 2.0))


def test_rows_take_the_schema_field_order():
    """A row built by keywords lands on the wire in the layout's order."""
    row = schema.VOLTAGE_COMMAND.row(u_u=2.0, n=7.0, u_l=1.0)
    assert row == (7.0, 1.0, 2.0) and row[schema.VOLTAGE_COMMAND.i_u_u] == 2.0
    with pytest.raises(TypeError, match='u_u'):
        schema.VOLTAGE_COMMAND.row(n=7.0, u_l=1.0)
    with pytest.raises(TypeError):
        schema.VOLTAGE_COMMAND.row(7.0, 1.0, 2.0)          # by position: refused
    truth = schema.PLANT_TRUTH
    assert truth.row(**{f: i for i, f in enumerate(reversed(truth.fields))}) == tuple(
        range(truth.size - 1, -1, -1))


def test_the_sample_paths_take_the_measurement_fields():
    """What reads a measurement by position names its fields as the schema does."""
    import inspect

    from emv_controller.base import Sample
    from emv_controller.valve_event import ValveEventRunner
    fields = schema.MEASUREMENT.fields
    assert tuple(inspect.signature(ValveEventRunner.step).parameters)[1:] == fields
    assert Sample._fields == ('k',) + fields[1:]
