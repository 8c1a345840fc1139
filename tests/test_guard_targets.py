"""The guard's targets on the fake device (issue 18), with the real
driver_node: 20 SIGKILLs of the driver while a coil is energized (hold,
preset, feedback) disable every PWM channel within 20 ms (p99), and the
fake's coil currents then decay; a stalled sampling loop (SIGSTOP) is caught
within 3 sample periods + 10 ms; no channel is enabled after any end of
``run_testbench.sh --driver`` (the guarded realtime_loop): Ctrl-C, SIGTERM, a driver
crash, a guard crash.

A start whose sampling loop the machine stalls before the test's own fault
(the guard trips ``heartbeat_stalled`` on a healthy driver: this 2-vCPU
virtual machine pauses a CPU for up to 9 ms under load) is counted, printed
and started again, at most :data:`MACHINE_STALLS` times per test: the
targets are the latencies after the fault.

Latency = the instant the fake device saw both channels disabled (its
line per change, real-time clock, taken after it read the files: an upper
bound by its poll period, 0.3 ms; it runs at SCHED_FIFO as physics never
waits for a CPU) minus the instant of the signal, so this test's own
scheduling under load does not enter the figure.  (The ``enable`` files'
modification times cannot serve: tmpfs stamps many writes with the last
timer tick, up to 4 ms before the write.)
"""

import os
import random
import signal
import re
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.schema import VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS
from emv_plant.calibration import load_calibration
from emv_plant.fake_device import READY
from emv_plant.guard import EXIT, STALL_MARGIN
from emv_plant.iio import SysfsAdc
from emv_plant.sysfs import read_attr
from test_driver_node import CAL, PWM

pytestmark = pytest.mark.slow

T = 0.002    # s, the bench's sample time
# (u_l, u_u) V; what the outputs show: duty of pwm0, pwm1 (ns), the lower line;
# (coil, current) the fake's ADC shows once it has integrated the voltage
PHASES = {'hold': ((0.0, 1.9), (0, 528), '0', (1, 0.2)),        # posflux holds at 1.91 V
          'preset': ((180.0, 0.0), (50000, 0), '0', (0, 0.5)),  # a pulse at full supply
          'feedback': ((-60.0, 30.0), (16667, 8333), '1', (0, -0.5))}   # H-bridge reversed
KILLS = 20
STOPS = 5
MACHINE_STALLS = 8   # pre-fault stall trips a test tolerates (and prints): 2 in 12 starts seen
FAKE_PRIORITY = 55   # SCHED_FIFO of the fake: above the driver (50), below the guard (60)


class Fake:
    """A running fake_device: its tree's ``root`` and the channel changes it saw."""

    CHANGE = re.compile(r'fake_device: pwm(\d+) (enabled|disabled) at real time (\d+) ns')

    def __init__(self, root, proc):
        self.root, self.proc = root, proc
        self.changes = []   # (channel, enabled, real-time ns)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            m = self.CHANGE.match(line)
            if m:
                self.changes.append((int(m[1]), m[2] == 'enabled', int(m[3])))

    def disabled_after(self, t_ns, timeout=2.0):
        """Real-time instant (ns) the fake saw the last of both channels
        disabled after ``t_ns`` (waits up to ``timeout`` for its lines)."""
        end = time.monotonic() + timeout
        while True:
            seen = {ch: t for ch, on, t in list(self.changes) if not on and t >= t_ns}
            if len(seen) == 2 or time.monotonic() > end:
                assert len(seen) == 2, f'the fake saw {seen} disabled after the signal'
                return max(seen.values())
            time.sleep(0.01)


@pytest.fixture
def fake(tmp_path):
    """fake_device (peterson2006, direction lines 0 and 1) on a tmpfs tree."""
    base = '/dev/shm' if os.path.isdir('/dev/shm') else str(tmp_path)
    root = os.path.join(base, f'emv-guard-{os.getpid()}')
    proc = subprocess.Popen([sys.executable, '-m', 'emv_plant.fake_device', '--root', root,
                             '--calibration', CAL, '--model', 'peterson2006',
                             '--direction-lines', '0', '1', '--priority', str(FAKE_PRIORITY)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    end = time.monotonic() + 30
    while not os.path.exists(f'{root}/{READY}') and time.monotonic() < end:
        time.sleep(0.02)
    yield Fake(root, proc)
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=20)
    subprocess.run(['rm', '-rf', root], check=False)


def guarded_driver(root, domain):
    """guard -- driver_node on the fake tree: the bench's parameters, a watchdog
    and a current limit that leave the commanded coil on until the kill."""
    return subprocess.Popen(
        [sys.executable, '-m', 'emv_plant.guard', '--', sys.executable, '-m',
         'emv_plant.driver_node', '--ros-args', '-p', f'root:={root}',
         '-p', f'calibration_file:={CAL}', '-p', 'model:=peterson2006',
         '-p', f'sample_time:={T}', '-p', 'direction:=sysfs', '-p', 'current_limit:=1000.0',
         '-p', 'watchdog_timeout:=10.0'],
        env=dict(os.environ, ROS_DOMAIN_ID=str(domain)), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True)


def outputs(root):
    """Duty (ns) of each enabled channel (None: disabled, '': being written)
    and the lower coil's direction line ('' before it is exported)."""
    def read(path):   # not exported yet: ''
        return read_attr(f'{root}/{path}') if os.path.exists(f'{root}/{path}') else ''

    def duty(ch):
        if read(f'{PWM}/pwm{ch}/enable') != '1':
            return None
        text = read(f'{PWM}/pwm{ch}/duty_cycle')
        return int(text) if text else ''
    return (duty(0), duty(1)), read('sys/class/gpio/gpio0/value')


def currents(root, cal):
    """(i_l, i_u) A as the fake's ADC files say."""
    v = SysfsAdc(root, [(cal[q].device, cal[q].channel) for q in ('current_l', 'current_u')])
    return tuple(cal[q].calibration(x) for q, x in zip(('current_l', 'current_u'), v.read()))


def decay(root, cal, timeout=2.0):
    """Coil currents every 20 ms from now until both are below 5 % of their
    peak (or 50 mA): ``[(t, i_l, i_u), ...]``, t from the first.  (With the
    coils off the flux only falls, but the current follows the gap too,
    i = flux (k_b + gap) / k_a: it rises while a coil's gap opens.)"""
    t0 = time.monotonic()
    trace = [(0.0, *currents(root, cal))]

    def decayed():
        peaks = [max(abs(x[k]) for x in trace) for k in (1, 2)]
        return all(abs(trace[-1][k]) <= max(0.05 * peak, 0.05) for k, peak in zip((1, 2), peaks))
    while not decayed() and trace[-1][0] < timeout:
        time.sleep(0.02)
        trace.append((time.monotonic() - t0, *currents(root, cal)))
    return trace


@pytest.fixture
def commands(ros_context):
    """``(domain, context)`` for :func:`energize`'s command publishers."""
    return ros_context.get_domain_id(), ros_context


def energize(root, commands, phase, timeout=60.0):
    """A guarded driver with ``phase``'s command applied; returns the guard's
    process.  The command is for sample 0, sent until the outputs show it
    (the driver rejects it until it has measured sample 0, and applies it late
    after that), by a publisher that is all this test runs of ROS: a reader
    of the per-sample measurements would load the machine and slow the
    driver's publish."""
    domain, ctx = commands
    proc = guarded_driver(root, domain)
    u, duty, line, _ = PHASES[phase]

    def applied():   # the duty to within the supply's ADC rounding
        pwm, value = outputs(root)
        return value == line and all(isinstance(a, int) and abs(a - b) <= 3
                                     for a, b in zip(pwm, duty))
    node = rclpy.create_node('guard_targets', context=ctx)
    try:
        pub = node.create_publisher(Float64MultiArray, VOLTAGE_COMMAND.topic, EMV_QOS)
        end = time.monotonic() + timeout
        while not applied():
            if proc.poll() is not None:
                return stalled(proc)
            if time.monotonic() > end:
                proc.send_signal(signal.SIGINT)
                raise AssertionError(f'{phase}: outputs {outputs(root)}, not {duty}, {line} '
                                     f'{timeout} s after the start; {proc.communicate()[0]}')
            pub.publish(wire.pack(VOLTAGE_COMMAND, (0.0, *u)))
            time.sleep(0.05)
    finally:
        node.destroy_node()
    return proc


_STALLS = []   # this test's pre-fault stall trips


@pytest.fixture(autouse=True)
def _stall_count():
    _STALLS.clear()


def stalled(proc):
    """None after a guard that tripped ``heartbeat_stalled`` (counted, at most
    :data:`MACHINE_STALLS` per test); any other end fails the test."""
    out = proc.communicate()[0]
    assert proc.returncode == EXIT['heartbeat_stalled'], out
    _STALLS.append(out.strip().splitlines()[-1])
    print(f'machine stall before the fault ({len(_STALLS)}): {_STALLS[-1]}')
    assert len(_STALLS) <= MACHINE_STALLS, '\n'.join(_STALLS)
    return None


def signal_driver(pid, sig):
    try:
        os.kill(pid, sig)
    except ProcessLookupError:   # the guard tripped and killed it just before
        pass


def driver_pid(guard):
    """The guarded driver's pid; None when the guard has already killed it."""
    pids = subprocess.run(['pgrep', '-P', str(guard.pid)], capture_output=True, text=True)
    return int(pids.stdout.split()[0]) if pids.stdout.split() else None


def percentile(xs, q):
    ranked = sorted(xs)
    return ranked[min(len(ranked) - 1, int(q * len(ranked)))]


def test_sigkill_of_the_driver_disables_every_channel_within_20ms(fake, commands):
    cal = load_calibration(CAL)
    rng = random.Random(18)
    latencies, decays = [], []
    k = 0
    while k < KILLS:
        phase = list(PHASES)[k % len(PHASES)]
        proc = energize(fake.root, commands, phase)
        if proc is None:
            continue
        coil, current = PHASES[phase][3]
        end = time.monotonic() + 10   # the fake lags the outputs when the machine is loaded
        while currents(fake.root, cal)[coil] / current < 1.0 and time.monotonic() < end \
                and proc.poll() is None:
            time.sleep(0.005)
        time.sleep(rng.uniform(0.0, 0.01 if phase == 'preset' else 0.05))
        before = currents(fake.root, cal)
        if proc.poll() is not None:   # a machine stall tripped it while the current rose
            stalled(proc)
            continue
        assert before[coil] / current >= 1.0, (phase, before)
        pid = driver_pid(proc)
        if pid is None:   # the guard tripped just now
            stalled(proc)
            continue
        t_kill = time.time_ns()
        signal_driver(pid, signal.SIGKILL)
        if proc.wait(timeout=30) == EXIT['heartbeat_stalled']:   # tripped just before the kill
            stalled(proc)
            continue
        out = proc.communicate(timeout=30)[0]
        assert proc.returncode == EXIT['driver_killed'], out
        assert 'GUARD TRIP driver_killed' in out and 'SIGKILL' in out, out
        assert outputs(fake.root) == ((None, None), '0')
        latencies.append((fake.disabled_after(t_kill) - t_kill) * 1e-9)
        trace = decay(fake.root, cal)
        decays.append((phase, trace))
        peak = [max((x[j] for x in trace), key=abs) for j in (1, 2)]
        print(f'kill {k} ({phase}): safe state after {latencies[-1] * 1e3:.2f} ms; coil '
              f'currents {before[0]:+.3f} / {before[1]:+.3f} A at the kill, peak '
              f'{peak[0]:+.3f} / {peak[1]:+.3f} A, {trace[-1][1]:+.3f} / {trace[-1][2]:+.3f} A '
              f'{trace[-1][0]:.2f} s later')
        k += 1
    p50, p99 = percentile(latencies, 0.5), percentile(latencies, 0.99)
    print(f'{KILLS} kills: latency p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms, max '
          f'{max(latencies) * 1e3:.2f} ms; load '
          f'{os.getloadavg()}')
    assert p99 <= 0.020
    for phase, trace in decays:   # to 5 % of the peak within 2 s
        assert trace[-1][0] < 2.0, (phase, trace)


def test_a_stalled_sampling_loop_is_caught_within_3_periods_plus_10ms(fake, commands):
    limit = 3 * T + 0.010
    detections = []
    while len(detections) < STOPS:
        proc = energize(fake.root, commands, 'hold')
        if proc is None:
            continue
        t_on = time.time_ns()   # both channels on: the next disable is the trip's
        time.sleep(0.05)
        pid = driver_pid(proc)
        if pid is None or proc.poll() is not None:
            stalled(proc)
            continue
        t_stop = time.time_ns()
        signal_driver(pid, signal.SIGSTOP)
        proc.wait(timeout=30)
        if fake.disabled_after(t_on) < t_stop:   # a machine stall tripped it just before
            stalled(proc)
            continue
        out = proc.communicate(timeout=30)[0]
        assert proc.returncode == EXIT['heartbeat_stalled'], out
        assert 'GUARD TRIP heartbeat_stalled' in out, out
        assert outputs(fake.root) == ((None, None), '0')
        detections.append((fake.disabled_after(t_stop) - t_stop) * 1e-9)
        print(f'stop {len(detections) - 1}: safe state {detections[-1] * 1e3:.2f} ms after '
              'SIGSTOP')
    print(f'{STOPS} stops: detection max {max(detections) * 1e3:.2f} ms (limit '
          f'{(3 * T + STALL_MARGIN) * 1e3:.1f} ms, target {limit * 1e3:.1f} ms); load '
          f'{os.getloadavg()}')
    assert max(detections) <= limit


def _children(pid, pattern):
    found = subprocess.run(['pgrep', '-P', str(pid), '-f', pattern], capture_output=True,
                           text=True).stdout.split()
    return int(found[0]) if found else None


@pytest.mark.parametrize('end, code', [('ctrl-c', 130), ('sigterm', 130), ('driver crash', 1),
                                       ('guard crash', 1)])
def test_no_channel_is_enabled_after_any_end_of_run_testbench(tmp_path, ros_domain, end, code):
    """run_testbench.sh --driver --fake-device, ended once a coil is on."""
    root = f'/dev/shm/emv-guard-run-{os.getpid()}' if os.path.isdir('/dev/shm') else \
        str(tmp_path / 'tree')
    script = os.path.join(os.path.dirname(__file__), '..', 'scripts', 'run_testbench.sh')
    proc = subprocess.Popen(['bash', script, '--driver', '--fake-device', '--sysfs-root', root,
                             '--model', 'peterson2006', '--controller', 'posflux', '--no-ilc',
                             '--cycles', '400', '--out', str(tmp_path / 'run')],
                            env=dict(os.environ, ROS_DOMAIN_ID=str(ros_domain)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        enable = f'{root}/{PWM}/pwm1/enable'
        deadline = time.monotonic() + 120
        while not (os.path.exists(enable) and read_attr(enable) == '1'):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0]
            time.sleep(0.05)
        guard = _children(proc.pid, 'lib/emv_plant/guard')
        if end == 'ctrl-c':
            os.killpg(proc.pid, signal.SIGINT)   # what a terminal's Ctrl-C sends
        elif end == 'sigterm':
            proc.send_signal(signal.SIGTERM)
        else:
            # the guarded driver is the real-time loop (driver and controller in one process)
            os.kill(_children(guard, 'realtime_loop') if end == 'driver crash' else guard,
                    signal.SIGKILL)
        out = proc.communicate(timeout=120)[0]
        enabled = [read_attr(f'{root}/{PWM}/pwm{ch}/enable') for ch in (0, 1)]
    finally:
        subprocess.run(['rm', '-rf', root], check=False)
    assert proc.returncode == code, out
    assert f'run_testbench: guard: pwmchip0 pwm0, pwm1 disabled under {root}' in out, out
    assert enabled == ['0', '0']
    log = (tmp_path / 'run' / 'logs' / 'loop.log').read_text()
    assert {'driver crash': 'GUARD TRIP driver_killed: realtime_loop',
            'guard crash': 'SAFETY TRIP guard_lost: the guard has died'}.get(
                end, 'exited 0; pwmchip0 pwm0, pwm1 disabled') in log, log
