"""driver_node on the wire against a fake sysfs / IIO tree: measurements,
commands, the emergency-stop topic, parameter errors, shutdown (SIGINT,
SIGTERM, an exception); and the hardware-free loop: realtime_loop (driver
and controller in one process) on fake_device, judged by the device's truth.
(A controller_node over DDS beside driver_node lands only now and then: a
round trip per sample is longer than a sample, docs/realtime.md.)"""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Bool, Float64MultiArray

from emv_common import wire
from emv_common.schema import (EMERGENCY_STOP, EVENT_RECORD, MEASUREMENT, VALVE_COMMAND,
                               VOLTAGE_COMMAND)
from emv_common.wire import EMV_QOS
from emv_plant.calibration import load_calibration
from emv_plant.driver_node import DriverNode
from emv_plant.fake_device import READY, make_tree
from emv_plant.sysfs import read_attr, write_attr

CONFIG = os.path.join(os.path.dirname(__file__), '..', 'ros2_ws', 'src', 'emv_plant', 'config')
CAL = os.path.abspath(os.path.join(CONFIG, 'calibration_example.yaml'))
PWM = 'sys/class/pwm/pwmchip0'
IIO = 'sys/bus/iio/devices/iio:device0'


_started = []   # processes of the running test


@pytest.fixture(autouse=True)
def _reap():
    """A failed test leaves no process behind (a driver left running holds a core)."""
    yield
    while _started:
        proc = _started.pop()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.fixture
def root():
    """A fake tree on a tmpfs where there is one (replaced files cost no disk)."""
    base = '/dev/shm' if os.path.isdir('/dev/shm') else None
    path = tempfile.mkdtemp(prefix='emv-driver-', dir=base)
    yield path
    shutil.rmtree(path, ignore_errors=True)


def static_tree(root):
    """Exported channels; armature mid-way, no current, 180 V supply."""
    scale = make_tree(root, load_calibration(CAL), exported=True) * 1e-3
    for ch, volts in ((0, 1.65), (1, 1.65), (2, 1.65), (3, 1.8)):
        write_attr(f'{root}/{IIO}/in_voltage{ch}_raw', round(volts / scale))


def enabled(root):
    return [read_attr(f'{root}/{PWM}/pwm{ch}/enable') for ch in (0, 1)]


class Client(Node):
    def __init__(self, context):
        super().__init__('test_client', context=context)
        self.meas = []
        self.cmds = []
        self.records = []
        self.per_sample = [
            self.create_subscription(Float64MultiArray, MEASUREMENT.topic, self.meas.append,
                                     EMV_QOS),
            self.create_subscription(Float64MultiArray, VOLTAGE_COMMAND.topic, self.cmds.append,
                                     EMV_QOS)]
        self.create_subscription(Float64MultiArray, EVENT_RECORD.topic,
                                 lambda m: self.records.append(EVENT_RECORD.unpack(m)), EMV_QOS)
        self.cmd = self.create_publisher(Float64MultiArray, VOLTAGE_COMMAND.topic, EMV_QOS)
        self.stop = self.create_publisher(Bool, EMERGENCY_STOP, EMV_QOS)
        self.valve = self.create_publisher(Float64MultiArray, VALVE_COMMAND.topic, EMV_QOS)

    def last_n(self):
        return int(self.meas[-1].data[MEASUREMENT.i_n])

    def send(self, data, label=VOLTAGE_COMMAND.label):
        msg = wire.message(VOLTAGE_COMMAND)
        msg.layout.dim[0].label = label
        msg.data = [float(x) for x in data]
        self.cmd.publish(msg)


def spin_until(executor, done, timeout=20.0):
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)
    assert done(), 'timed out'


def spin_for(executor, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.02)


def driver_and_client(ctx, root):
    """A driver_node on a static fake tree (5 s watchdog) and a Client, one executor."""
    static_tree(root)
    node = DriverNode(context=ctx, parameter_overrides=[
        Parameter('root', value=root), Parameter('calibration_file', value=CAL),
        Parameter('model', value='peterson2006'), Parameter('flux_source', value='none'),
        Parameter('sample_time', value=0.002), Parameter('watchdog_timeout', value=5.0)])
    client = Client(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(client)
    return node, client, ex


def test_measurements_commands_and_emergency_stop_on_the_wire(ros_context, root):
    node, client, ex = driver_and_client(ros_context, root)
    try:
        spin_until(ex, lambda: len(client.meas) >= 3)
        m = client.meas[-1]
        assert m.layout.dim[0].label == MEASUREMENT.label
        n, t, y, i_l, i_u, phi_l, phi_u = m.data
        # t: the instant the sample was taken (a skipped slot shows), never early
        assert t >= n * 0.002 - 1e-3
        ts = [msg.data[1] for msg in client.meas[-3:]]
        assert ts == sorted(ts) and len(set(ts)) == 3
        assert abs(y) < 1e-5 and abs(i_l) < 1e-2 and abs(i_u) < 1e-2
        assert math.isnan(phi_l) and math.isnan(phi_u)   # no flux sensor: NaN
        # a good command reaches the PWM (duty = u / measured 180 V supply)
        client.send((client.last_n(), 90.0, 0.0))
        spin_until(ex, lambda: enabled(root) == ['1', '1'])
        duty = int(read_attr(f'{root}/{PWM}/pwm0/duty_cycle'))
        assert duty == pytest.approx(0.5 * 50000, abs=2)
        # malformed ones do not
        client.send((client.last_n() + 1, math.nan, 0.0))
        client.send((client.last_n() + 1, 10.0, 0.0), label='n,u_u,u_l')
        client.send((client.last_n() + 1, 10.0))
        spin_until(ex, lambda: sum(node.driver.rejected.values()) >= 3)
        assert node.driver.rejected == {'non_finite': 1, 'label': 1, 'field_count': 1}
        assert int(read_attr(f'{root}/{PWM}/pwm0/duty_cycle')) == duty
        # the emergency stop latches: a later command changes nothing
        client.stop.publish(Bool(data=True))
        spin_until(ex, lambda: enabled(root) == ['0', '0'])
        client.stop.publish(Bool(data=False))
        client.send((client.last_n(), 90.0, 90.0))
        spin_for(ex, 0.2)
        assert enabled(root) == ['0', '0']
        status = node.status()
        assert status['trips'] == {'emergency_stop': 1}
        assert status['fault'].startswith('emergency_stop')
        assert math.isfinite(status['achieved_period_s'])   # reported (its value: README)
    finally:
        node.shutdown()
        node.destroy_node()
        client.destroy_node()


def test_a_burst_of_100corrupt_commands_never_reaches_the_pwm(ros_context, root):
    """Issue 8's rogue publisher: the fault drill's 100 corrupt voltage commands."""
    from emv_bringup.fault_drill import corrupt_commands
    node, client, ex = driver_and_client(ros_context, root)
    try:
        spin_until(ex, lambda: len(client.meas) >= 3)
        client.send((client.last_n(), 90.0, 0.0))
        spin_until(ex, lambda: enabled(root) == ['1', '1'])
        duty = read_attr(f'{root}/{PWM}/pwm0/duty_cycle')
        for msg in corrupt_commands():
            client.cmd.publish(msg)
        spin_until(ex, lambda: sum(node.driver.rejected.values()) >= 100)
        spin_for(ex, 0.1)
        assert sum(node.driver.rejected.values()) == 100
        assert read_attr(f'{root}/{PWM}/pwm0/duty_cycle') == duty
        assert read_attr(f'{root}/{PWM}/pwm1/duty_cycle') == '0'
    finally:
        node.shutdown()
        node.destroy_node()
        client.destroy_node()


def _env(domain):
    return dict(os.environ, ROS_DOMAIN_ID=str(domain))


def _driver(root, domain, *params):
    args = [sys.executable, '-m', 'emv_plant.driver_node', '--ros-args',
            '-p', f'root:={root}', '-p', f'calibration_file:={CAL}', *params]
    proc = subprocess.Popen(args, env=_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    _started.append(proc)
    return proc


@pytest.mark.parametrize('param, name', [('sample_time:=0.5', 'sample_time'),
                                         ('mode:=lockstep', 'mode'),
                                         ('calibration_file:=nonexistent.yaml',
                                          'calibration_file')])
def test_bad_parameter_exits_2_naming_it(root, ros_domain, param, name):
    static_tree(root)
    proc = _driver(root, ros_domain, '-p', param)
    out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 2, out
    assert f"parameter '{name}'" in out and 'Traceback' not in out
    assert out.strip().count('\n') == 0   # one line


def _drive_and_enable(root, domain, ros_context):
    """A driver_node process with both coils enabled by a command."""
    proc = _driver(root, domain, '-p', 'sample_time:=0.005', '-p', 'watchdog_timeout:=10.0')
    client = Client(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(client)
    spin_until(ex, lambda: client.meas or proc.poll() is not None)
    assert proc.poll() is None, proc.communicate()[0]
    client.send((client.last_n(), 20.0, 20.0))
    spin_until(ex, lambda: enabled(root) == ['1', '1'])
    return proc, client, ex


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_shutdown_by_signal_disables_the_pwm(root, ros_context, sig):
    static_tree(root)
    proc, client, _ = _drive_and_enable(root, ros_context.get_domain_id(), ros_context)
    try:
        proc.send_signal(sig)
        out = proc.communicate(timeout=20)[0]
    finally:
        client.destroy_node()
    assert proc.returncode == 0, out
    assert enabled(root) == ['0', '0']
    assert [read_attr(f'{root}/{PWM}/pwm{ch}/duty_cycle') for ch in (0, 1)] == ['0', '0']
    assert 'PWM disabled' in out


def test_an_exception_disables_the_pwm_and_is_logged(root, ros_context):
    static_tree(root)
    proc, client, _ = _drive_and_enable(root, ros_context.get_domain_id(), ros_context)
    try:
        write_attr(f'{root}/{IIO}/in_voltage1_raw', 'EIO')   # a current ADC fails
        out = proc.communicate(timeout=20)[0]
    finally:
        client.destroy_node()
    assert proc.returncode != 0
    assert 'SAFETY TRIP exception: ValueError' in out
    assert enabled(root) == ['0', '0']


@pytest.mark.slow
def test_the_realtime_loop_on_the_fake_device_is_judged_by_its_truth(root, ros_context):
    """fake_device <- files -> realtime_loop (driver and posflux in one process, one loop,
    2 ms, two events of its own): every event ends on a seat, every impact the
    sensors tell agrees with the device's true one (10 % or 0.02 m/s) and the
    others are unknown, never a soft figure for a hard impact; the coils end
    disabled and the loop's statistics are in its shutdown line."""
    from emv_bringup.analysis import arrivals
    from emv_ilc.metrics import IMPACT_SHARE, IMPACT_TOLERANCE, measured_impact
    tree, summary = os.path.join(root, 'bench'), os.path.join(root, 'device.json')
    domain = ros_context.get_domain_id()
    _started.append(subprocess.Popen(
        [sys.executable, '-m', 'emv_plant.fake_device', '--root', tree, '--calibration', CAL,
         '--model', 'peterson2006', '--direction-lines', '0', '1', '--summary', summary,
         '--priority', '50'],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
    end = time.monotonic() + 30
    while not os.path.exists(f'{tree}/{READY}') and time.monotonic() < end:
        time.sleep(0.02)
    loop = subprocess.Popen(
        [sys.executable, '-m', 'emv_controller.realtime_node', '--ros-args', '--params-file',
         os.path.join(CONFIG, 'driver.yaml'), '-p', 'hardware:=driver', '-p', f'root:={tree}',
         '-p', f'calibration_file:={CAL}', '-p', 'model:=peterson2006',
         '-p', 'controller:=posflux', '-p', 'sample_time:=0.002', '-p', 'direction:=sysfs',
         '-p', 'current_limit:=24.0', '-p', 'watchdog_timeout:=0.25', '-p', 'auto_cycles:=2',
         '-p', 'auto_interval:=0.05', '-p', 'priority:=50'],
        env=_env(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _started.append(loop)
    client = Client(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(client)
    try:
        spin_until(ex, lambda: len(client.records) >= 2 or loop.poll() is not None, timeout=90)
    finally:
        client.destroy_node()
    for proc in _started[::-1]:
        proc.send_signal(signal.SIGINT)
    outs = [proc.communicate(timeout=30)[0] for proc in _started]
    assert len(client.records) == 2, outs[1]
    assert enabled(tree) == ['0', '0']
    assert 'missed deadlines' in outs[1]        # the loop's statistics at shutdown
    with open(summary) as f:
        device = json.load(f)
    todo = iter(arrivals(device['contacts'], 1))
    h = EVENT_RECORD.header
    for header, rows in client.records:
        event, seat = int(header[h.i_event]), int(header[h.i_seat])
        assert seat in (-1, 1), outs[1]          # the loop's log says why
        # the record's seat is the sensors' (the recovery holds an armature it
        # finds near a seat): one the device never saw arrive has no truth,
        # and then the sensors' figure must be unknown
        arrival = next(todo, None) if seat == event else None
        true = None if arrival is None else arrival['v']
        impact = measured_impact(header, rows, 4.0e-3, sample_time=0.002)
        # what to look at when it fails (the device's clock is its own: events
        # and arrivals are matched in order)
        s = EVENT_RECORD.samples
        near = [(r[s.i_t], r[s.i_y], r[s.i_v_hat], r[s.i_phase]) for r in rows
                if 4.0e-3 - event * r[s.i_y] < 1.0e-3][:8]
        why = (f'event {event}, seat {seat}, sensors {impact}, device arrivals '
               f"{arrivals(device['contacts'], 1)}, (t, y, v_hat, phase) near the seat {near}")
        if impact and impact[0][1] is not None:
            assert true is not None, why
            assert abs(impact[0][1] - true) <= max(IMPACT_TOLERANCE, IMPACT_SHARE * abs(true)), why
