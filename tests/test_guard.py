"""The guard (emv_plant.guard) without ROS: the driver's parameters from its
command line, the safe state's writes, when to trip, and the process itself
around a stand-in driver (a few lines beating the heartbeat as driver_node
does), for every end: exit, death by a signal, a stall, a stop, a dead guard."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from emv_plant.guard import EXIT, Monitor, SafeState, end_reason, main, outputs
from emv_plant.ros_args import ros_parameters
from emv_plant.sysfs import read_attr, write_attr

PWM = 'sys/class/pwm/pwmchip0'
GPIO = 'sys/class/gpio'
# a driver's stand-in: both channels on (and line 5 active), a heartbeat every
# 2 ms until SIGINT (then off, exit 0); MODE exit1: exits 1 after 50 beats,
# stall: stops beating after 250, deaf: ignores SIGINT
STANDIN = textwrap.dedent("""
    import signal, sys, threading, time
    from emv_plant.heartbeat import GuardLost, Link
    from emv_plant.sysfs import write_attr
    root, mode = sys.argv[1], sys.argv[2]
    link = Link.from_environment()
    files = [(f'{root}/sys/class/pwm/pwmchip0/pwm{ch}/{name}', on)
             for ch in (0, 1) for name, on in (('duty_cycle', 25000), ('enable', 1))]
    for path, on in files + [(f'{root}/sys/class/gpio/gpio5/value', 1)]:
        write_attr(path, on)
    stop = []
    threading.Thread(target=time.sleep, args=(60,), daemon=True).start()   # as DDS's threads
    signal.signal(signal.SIGINT, signal.SIG_IGN if mode == 'deaf' else lambda *_: stop.append(1))
    n = 0
    try:
        while not stop:
            link.beat()
            time.sleep(0.002)
            n += 1
            if n == 50 and mode == 'exit1':   # as driver_node after an error: link closed
                link.close()
                sys.exit(1)
            if n == 250 and mode == 'stall':
                time.sleep(60)
    except GuardLost as err:
        print(f'standin: {err}', flush=True)
    for path, _ in files:
        write_attr(path, 0)
    link.close()
""")


def tree(tmp_path, lines=(5, 6)):
    """A fake tree: exported channels 0 and 1 (period set), sysfs lines."""
    root = str(tmp_path)
    for ch in (0, 1):
        os.makedirs(f'{root}/{PWM}/pwm{ch}')
        for name, text in (('period', '50000'), ('duty_cycle', '0'), ('enable', '0')):
            write_attr(f'{root}/{PWM}/pwm{ch}/{name}', text)
    for line in lines:
        os.makedirs(f'{root}/{GPIO}/gpio{line}')
        write_attr(f'{root}/{GPIO}/gpio{line}/value', 0)
    return root


def driver_args(root):
    return ['--ros-args', '-p', f'root:={root}', '-p', 'direction:=sysfs', '-p',
            'direction_line_l:=5', '-p', 'direction_line_u:=6', '-p', 'sample_time:=0.002']


def state(root):
    return ([read_attr(f'{root}/{PWM}/pwm{ch}/{n}') for ch in (0, 1) for n in ('duty_cycle',
                                                                           'enable')],
            read_attr(f'{root}/{GPIO}/gpio5/value'))


OFF = (['0', '0', '0', '0'], '0')


# -- parameters ------------------------------------------------------------------

def test_parameters_come_from_the_params_files_and_rules_in_order(tmp_path):
    params = tmp_path / 'driver.yaml'
    params.write_text(textwrap.dedent("""
        /**:
          ros__parameters: {pwm_chip: 1, pwm_channel_u: 4}
        driver_node:
          ros__parameters: {pwm_chip: 2, pwm_channel_l: 3, sample_time: 1e-3,
                            nested: {a: 1}}
        plant_node:
          ros__parameters: {pwm_chip: 9}
        """))
    argv = ['driver_node', '-p', 'ignored:=1', '--ros-args', '--params-file', str(params),
            '-r', '__ns:=/x', '-p', 'pwm_channel_l:=7', '-p', 'plant_node:pwm_chip:=8',
            '--param', 'driver_node:direction:=sysfs', '--', '-p', 'after:=1']
    values = ros_parameters(argv)
    assert values == {'pwm_chip': 2, 'pwm_channel_u': 4, 'pwm_channel_l': 7,
                      'sample_time': 1.0e-3, 'nested.a': 1, 'direction': 'sysfs'}
    p = outputs(dict(values, root=str(tmp_path), model='unchecked here'))
    assert p['pwm_chip'] == 2 and p['direction_line_l'] == 0 and p['pwm_period'] == 50000
    assert set(p) == {'root', 'pwm_chip', 'pwm_channel_l', 'pwm_channel_u', 'pwm_period',
                      'direction', 'direction_line_l', 'direction_line_u', 'gpio_chip',
                      'sample_time'}


@pytest.mark.parametrize('argv, name', [
    (['-p', 'pwm_channel_l:=-1'], "parameter 'pwm_channel_l'"),
    (['-p', 'sample_time:=1.0'], "parameter 'sample_time'"),
    (['-p', 'pwm_chip'], 'expected [node:]name:=value'),
    (['--params-file', '/nonexistent.yaml'], '/nonexistent.yaml')])
def test_a_bad_parameter_exits_2_naming_it(capsys, argv, name):
    assert main(['driver_node', '--ros-args', *argv]) == EXIT['usage']
    err = capsys.readouterr().err
    assert name in err and err.count('\n') == 1


# -- the safe state --------------------------------------------------------------

def test_safe_state_writes_duty_then_enable_per_channel_then_the_lines(tmp_path):
    root = tree(tmp_path)
    writes = []

    def write(path, value):
        if path.endswith('pwm0/duty_cycle'):
            raise OSError(22, 'Invalid argument')   # every step is tried anyway
        writes.append((os.path.relpath(path, root), str(value)))
        write_attr(path, value)
    safe = SafeState(outputs(ros_parameters(['x', *driver_args(root)])), write)
    errors = safe.write()
    assert len(errors) == 1 and 'Invalid argument' in errors[0]
    assert writes == [(f'{PWM}/pwm0/enable', '0'), (f'{PWM}/pwm1/duty_cycle', '0'),
                      (f'{PWM}/pwm1/enable', '0'), (f'{GPIO}/gpio5/value', '0'),
                      (f'{GPIO}/gpio6/value', '0')]
    write_attr(f'{root}/{PWM}/pwm1/enable', 1)
    assert [ch.channel for ch in safe.enabled()] == [1]


def test_unexported_outputs_are_left_alone(tmp_path):
    root = str(tmp_path)
    writes = []
    safe = SafeState(outputs(ros_parameters(['x', *driver_args(root)])),
                     lambda *a: writes.append(a))
    assert safe.write() == [] and writes == [] and safe.enabled() == []


# -- when to trip ----------------------------------------------------------------

def test_monitor_trips_on_a_stall_only_between_first_beat_and_end():
    m = Monitor(stall_limit=0.011, stop_timeout=5.0)
    assert m.due(100.0) is None and m.deadline() == float('inf')   # not armed yet
    m.beat(1.0)
    assert m.due(1.0109) is None and m.deadline() == pytest.approx(1.011)
    assert m.due(1.011) == 'heartbeat_stalled'
    m.beat(1.011)
    m.end(1.012)                      # the driver closed its heartbeat
    assert m.due(2.0) is None and m.deadline() == pytest.approx(6.012)
    assert m.due(6.013) == 'stop_timeout'


def test_a_pause_of_the_guard_itself_is_not_counted_as_a_stall():
    """A virtual machine pauses every CPU at once: the guard waking 9 ms late
    must not blame the driver, which was paused too."""
    m = Monitor(stall_limit=0.011, stop_timeout=5.0)
    m.beat(1.0)
    m.woke(1.0105, expected=1.0005)           # a wait of 0.5 ms took 10.5 ms
    assert m.due(1.0115) is None and m.deadline() == pytest.approx(1.021)
    m.woke(1.0212, expected=1.021)            # on time (0.2 ms late): counted
    assert m.due(1.0212) == 'heartbeat_stalled'
    assert (m.pauses, m.longest_pause) == (1, pytest.approx(0.010))


def test_monitor_gives_a_stopping_driver_stop_timeout_to_exit():
    m = Monitor(stall_limit=0.011, stop_timeout=5.0)
    m.beat(0.0)
    m.stop(0.005)
    m.stop(3.0)                       # a second stop does not extend it
    m.beat(5.0)                       # beating on: it did not stop
    assert m.due(5.004) is None and m.due(5.006) == 'stop_timeout'


@pytest.mark.parametrize('code, stop, kind, text', [
    (0, None, 'clean', 'exited 0'), (1, None, 'driver_error', 'exited with code 1'),
    (-9, None, 'driver_killed', 'killed by SIGKILL'),
    (-2, signal.SIGINT, 'clean', 'ended by the forwarded SIGINT'),
    (-2, None, 'driver_killed', 'killed by SIGINT'), (-40, None, 'driver_killed', 'signal 40')])
def test_end_reasons(code, stop, kind, text):
    assert end_reason(code, stop)[0] == kind and text in end_reason(code, stop)[1]


# -- the process around a stand-in driver --------------------------------------------

def guard(root, mode, *options):
    return subprocess.Popen([sys.executable, '-m', 'emv_plant.guard', *options, '--',
                             sys.executable, '-c', STANDIN, root, mode, *driver_args(root)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def beating(proc, root):
    """The stand-in's pid once it beats with its outputs on."""
    end = time.monotonic() + 20
    while state(root) != (['25000', '1', '25000', '1'], '1') and time.monotonic() < end:
        time.sleep(0.01)
    time.sleep(0.1)
    children = subprocess.run(['pgrep', '-P', str(proc.pid)], capture_output=True, text=True)
    return int(children.stdout.split()[0])


def ended(proc, code, text):
    out = proc.communicate(timeout=20)[0]
    assert proc.returncode == code, out
    assert text in out, out
    return out


def test_a_stop_signal_is_forwarded_and_a_clean_end_exits_0(tmp_path):
    root = tree(tmp_path)
    proc = guard(str(root), 'run')
    beating(proc, root)
    proc.send_signal(signal.SIGINT)
    out = ended(proc, 0, 'exited 0; pwmchip0 pwm0, pwm1 disabled, direction lines 5, 6 inactive')
    assert state(root) == OFF and out.count('\n') == 3   # start-up, first beat, end


def test_the_beating_thread_is_the_drivers_highest_priority(tmp_path):
    """Threads of one SCHED_FIFO priority never preempt each other: the
    sampling thread must be above the driver's others (which stay real-time:
    they take the GIL too)."""
    root = tree(tmp_path)
    proc = guard(str(root), 'run', '--driver-priority', '40')
    pid = beating(proc, root)   # the stand-in beats from its main thread: tid = pid
    priorities = {int(tid): os.sched_getparam(int(tid)).sched_priority
                  for tid in os.listdir(f'/proc/{pid}/task')}
    proc.send_signal(signal.SIGINT)
    out = ended(proc, 0, f'sampling thread {pid} at SCHED_FIFO 40, 1 other thread at 39')
    assert priorities == {pid: 40, **{t: 39 for t in priorities if t != pid}}, out
    assert len(priorities) == 2


def test_a_driver_error_exit_is_a_trip(tmp_path):
    root = tree(tmp_path)
    ended(guard(root, 'exit1'), EXIT['driver_error'], 'GUARD TRIP driver_error')
    assert state(root) == OFF


def test_a_killed_driver_is_switched_off_and_a_group_signal_spares_the_guard(tmp_path):
    root = tree(tmp_path)
    proc = guard(root, 'run')
    os.kill(beating(proc, root), signal.SIGKILL)
    ended(proc, EXIT['driver_killed'], 'killed by SIGKILL')
    assert state(root) == OFF
    proc = guard(root, 'run')
    os.killpg(beating(proc, root), signal.SIGTERM)   # the driver's group: not the guard's
    ended(proc, EXIT['driver_killed'], 'killed by SIGTERM')
    assert state(root) == OFF


def test_a_stalled_heartbeat_trips_and_the_driver_is_killed(tmp_path):
    root = tree(tmp_path)
    proc = guard(root, 'stall')
    pid = beating(proc, root)
    ended(proc, EXIT['heartbeat_stalled'], '(limit 11.0 ms); killed')
    assert state(root) == OFF
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


def test_a_driver_deaf_to_the_stop_is_killed_after_the_stop_timeout(tmp_path):
    root = tree(tmp_path)
    proc = guard(root, 'deaf', '--stop-timeout', '0.3')
    beating(proc, root)
    proc.send_signal(signal.SIGINT)
    ended(proc, EXIT['stop_timeout'], 'still running 0.3 s after the stop; killed')
    assert state(root) == OFF


def test_a_dead_guard_stops_the_driver(tmp_path):
    root = tree(tmp_path)
    proc = guard(root, 'run')
    pid = beating(proc, root)
    proc.kill()
    proc.communicate(timeout=20)
    end = time.monotonic() + 10
    while time.monotonic() < end:   # the stand-in switches off and exits
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.01)
    assert state(root)[0] == OFF[0]


def test_verify_says_disabled_or_switches_off_and_exits_7(tmp_path):
    root = tree(tmp_path)
    argv = [sys.executable, '-m', 'emv_plant.guard', '--verify', '--wait', '0.1', 'driver_node',
            *driver_args(root)]
    ok = subprocess.run(argv, capture_output=True, text=True)
    assert ok.returncode == 0 and 'pwmchip0 pwm0, pwm1 disabled' in ok.stderr
    write_attr(f'{root}/{PWM}/pwm1/enable', 1)
    left = subprocess.run(argv, capture_output=True, text=True)
    assert left.returncode == EXIT['unsafe']
    assert 'UNSAFE: pwmchip0 pwm1 still enabled 0.1 s' in left.stderr
    assert state(root) == OFF


def test_the_guard_loads_no_ros():
    code = ('import sys, emv_plant.guard; '
            'print(sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "rpyutils")))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert out.stdout.strip() == '[]', out.stderr
