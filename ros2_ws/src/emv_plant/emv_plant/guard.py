"""guard: a process outside the driver that switches the coils off when the
driver dies or its sampling loop stalls (pure Python, no ROS: it cannot hang
in DDS).

``guard [options] [--] COMMAND...`` starts COMMAND (``driver_node``) as its
child, in a process group of its own, and reads from COMMAND's
``--ros-args`` (``--params-file FILE``, ``-p [node:]name:=value``, in order)
the outputs the driver drives: ``root``, ``pwm_chip``, ``pwm_channel_l`` /
``_u``, ``direction`` and ``direction_line_l`` / ``_u`` (``gpio_chip``), and
its ``sample_time``.  The child gets the write end of a heartbeat pipe and
a robust mutex (:mod:`emv_plant.heartbeat`): it beats the pipe every sample,
and its sampling thread holds the mutex, whose release by the kernel when
that thread dies wakes the guard within about a millisecond (a SIGKILLed
process's exit follows only once the kernel has freed its memory: 15-40 ms
for driver_node).  The guard trips on

=====================  ===============================================  ====
trip                   condition                                        exit
=====================  ===============================================  ====
``driver_error``       the driver exited with a code other than 0       3
``driver_killed``      the driver died by a signal (SIGKILL, SIGSEGV,   4
                       the out-of-memory killer)
``heartbeat_stalled``  no heartbeat for ``--stall-limit`` (default 3    5
                       sample periods + 5 ms) once the first came
``stop_timeout``       the driver still runs ``--stop-timeout`` after   6
                       a stop signal or the end of its heartbeat
=====================  ===============================================  ====

At once it writes the safe state: per channel ``duty_cycle 0`` then
``enable 0`` (the order the kernel accepts), then the direction lines
inactive, every step tried even if one fails; it kills a driver that still
runs (its whole process group), waits for it, reads every ``enable`` back
(rewriting the safe state if one is not 0 or a step failed), logs one line
``GUARD TRIP <kind>: <why>; <what it wrote>`` and exits with the code above;
7 if a channel still reads enabled then.  A driver that exits 0 (its run
ended, or a forwarded stop) ends the guard with 0 after the same checks.

SIGINT, SIGTERM and SIGHUP to the guard are forwarded to the driver (a
Ctrl-C reaches the guard only: the driver's group is not the terminal's);
the guard stays until the driver has exited and the channels read disabled.
A signal to the driver alone never reaches the guard.  If the guard dies,
the driver's next heartbeat fails and the driver goes to its safe state and
stops (trip ``guard_lost``).

The guard asks for ``SCHED_FIFO`` (``--priority``, default 60) and locked
memory, and once the driver beats puts its sampling thread (the lock's
holder) at ``--driver-priority`` (default 50) and its other threads one
below; where that is not permitted they run as they are, and the
guard's lines say what they got.  ``guard --verify COMMAND...`` only checks
that the channels read disabled (waiting ``--wait`` s), writes the safe
state if not, and exits 0 or 7.  Exit 1: an error inside the guard (safe
state written, driver killed); 2: bad options or parameters.
"""

import argparse
import ctypes
import fcntl
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from functools import partial

from emv_common.parameters import ParameterError, check_specs
from emv_plant.driver_parameters import PARAMETERS
from emv_plant.gpio import line_off
from emv_plant.heartbeat import ENV, PIPE_SIZE
from emv_plant.pwm import PwmChannel
from emv_plant.robust_lock import RobustLock
from emv_plant.ros_args import ros_parameters
from emv_plant.safety import attempt
from emv_plant.sysfs import write_attr

__all__ = ['EXIT', 'Monitor', 'SafeState', 'end_reason', 'main', 'outputs']

EXIT = {'clean': 0, 'guard_error': 1, 'usage': 2, 'driver_error': 3, 'driver_killed': 4,
        'heartbeat_stalled': 5, 'stop_timeout': 6, 'unsafe': 7}
OUTPUTS = ('root', 'pwm_chip', 'pwm_channel_l', 'pwm_channel_u', 'pwm_period', 'direction',
           'direction_line_l', 'direction_line_u', 'gpio_chip', 'sample_time')
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
READ_EVERY = 1.0e-3   # s: the heartbeat pipe is read at most this often (wake-ups)
STALL_MARGIN = 5.0e-3  # s beyond 3 sample periods: the default stall limit
# s the guard may oversleep a wait before the excess counts as its own pause
# (normal wake-up latency at SCHED_FIFO 60: tens of us)
FREEZE = 1.0e-3


# -- the driver's outputs ----------------------------------------------------------

def outputs(values):
    """The parameters of ``OUTPUTS`` from ``values`` (others ignored: the
    driver checks them), checked against driver_node's specs, defaults filled."""
    return check_specs([s for s in PARAMETERS if s.name in OUTPUTS],
                       {k: v for k, v in values.items() if k in OUTPUTS})


# -- the safe state --------------------------------------------------------------

class SafeState:
    """The driver's two PWM channels and direction lines, from :func:`outputs`."""

    def __init__(self, p, write=write_attr):
        self.pwm = [PwmChannel(p['root'], p['pwm_chip'], p[f'pwm_channel_{side}'],
                               p['pwm_period'], write=write) for side in ('l', 'u')]
        self.lines = [] if p['direction'] == 'none' else \
            [p['direction_line_l'], p['direction_line_u']]
        self._line_off = partial(line_off, p['direction'], p['root'], p['gpio_chip'],
                                 write=write)
        self.chip = p['pwm_chip']

    def write(self):
        """Duty 0 then disabled, channel by channel (exported ones: the others
        are off), then the direction lines inactive; returns the errors."""
        steps = [s for ch in self.pwm if os.path.isdir(ch.path) for s in ch.off_steps()]
        return attempt(steps + [partial(self._line_off, line) for line in self.lines])

    def enabled(self):
        """The channels whose ``enable`` does not read 0 (unreadable counts)."""
        def on(ch):
            try:
                return ch.is_enabled()
            except OSError:
                return True
        return [ch for ch in self.pwm if on(ch)]

    def name(self, channels=None):
        """``pwmchip0 pwm0, pwm1`` (of ``channels``, default both)."""
        chs = self.pwm if channels is None else channels
        return f"pwmchip{self.chip} {', '.join(f'pwm{c.channel}' for c in chs)}"

    def report(self, errors):
        """What the safe state is now, for the end line."""
        text = f'{self.name()} disabled'
        if self.lines:
            text += f", direction lines {', '.join(map(str, self.lines))} inactive"
        return text + (f' (errors on the way: {"; ".join(errors)})' if errors else '')


# -- when to trip -----------------------------------------------------------------

class Monitor:
    """When to trip, from the instants (s, monotonic) of heartbeats, stop
    requests and the end of the heartbeat; no I/O.

    The stall limit holds from the first heartbeat until the heartbeat
    ends; a stop request or the end of the heartbeat gives the driver
    ``stop_timeout`` to exit.  Time the guard itself was paused is not
    counted against the driver (:meth:`woke`).
    """

    def __init__(self, stall_limit, stop_timeout):
        self.stall_limit, self.stop_timeout = stall_limit, stop_timeout
        self.last_beat = None
        self.ended = False
        self.stop_by = math.inf
        #: the guard's own pauses: how many, and the longest (s)
        self.pauses, self.longest_pause = 0, 0.0

    def beat(self, now):
        self.last_beat = now

    def woke(self, now, expected):
        """The guard woke at ``now`` from a wait meant to end at ``expected``.
        Oversleeping by more than :data:`FREEZE` means the machine paused the
        guard (a virtual machine's hypervisor pauses every CPU at once, for up
        to 9 ms measured here): the driver was paused too, or could not be
        watched, so the stall clock does not run for that time."""
        late = now - expected
        if late > FREEZE and self.last_beat is not None and not self.ended:
            self.last_beat += late
            self.pauses += 1
            self.longest_pause = max(self.longest_pause, late)

    def stop(self, now):
        self.stop_by = min(self.stop_by, now + self.stop_timeout)

    def end(self, now):
        """The heartbeat ended (the driver closed it, or died)."""
        self.ended = True
        self.stop(now)

    def _stall_at(self):
        watching = self.last_beat is not None and not self.ended
        return self.last_beat + self.stall_limit if watching else math.inf

    def deadline(self):
        """The next instant :meth:`due` may trip (inf: none)."""
        return min(self._stall_at(), self.stop_by)

    def due(self, now):
        """``'heartbeat_stalled'``, ``'stop_timeout'`` or None at ``now``."""
        if now >= self._stall_at():
            return 'heartbeat_stalled'
        return 'stop_timeout' if now >= self.stop_by else None


def end_reason(code, stop_signal=None):
    """``(kind, text)`` of a driver that ended with exit code ``code``
    (negative: killed by that signal); dying of the stop signal the guard
    forwarded is a clean end."""
    if code == 0:
        return 'clean', 'exited 0'
    if code > 0:
        return 'driver_error', f'exited with code {code}'
    try:
        name = signal.Signals(-code).name
    except ValueError:
        name = f'signal {-code}'
    if stop_signal is not None and -code == stop_signal:
        return 'clean', f'ended by the forwarded {name}'
    return 'driver_killed', f'killed by {name}'


# -- the process ------------------------------------------------------------------

def guard_realtime(priority):
    """SCHED_FIFO ``priority`` and locked memory for the guard (0: neither);
    returns what it got, in words."""
    if not priority:
        return 'SCHED_OTHER (--priority 0)'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        got = f'SCHED_FIFO {priority}'
    except OSError as err:
        got = f'SCHED_OTHER (SCHED_FIFO refused: {err.strerror})'
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(1 | 2) == 0:   # MCL_CURRENT | MCL_FUTURE: no page faults when tripping
        return got + ', memory locked'
    return got + f', memory not locked ({os.strerror(ctypes.get_errno())})'


def driver_realtime(pid, priority, loop_tid=None):
    """SCHED_FIFO ``priority`` for the sampling thread ``loop_tid`` of process
    ``pid`` and one below it for every other thread (0: none); returns what
    it got, in words.  The loop must be the driver's highest: threads of one
    FIFO priority never preempt each other, and the driver's start-up work
    (Python, DDS discovery) would then hold the loop's core for tens of ms.
    The other threads stay real-time because they take Python's lock (GIL)
    too: preempted by ordinary load while holding it, they would stall the
    loop.  Called once the driver beats: its start-up (a second of imports)
    at real-time priority would starve the machine, and the kernel's
    real-time throttling would then stall the sampling loop for tens of ms."""
    if not priority:
        return 'driver left as it is (--driver-priority 0)'
    others = max(priority - 1, 1)
    done = 0
    try:
        for tid in map(int, os.listdir(f'/proc/{pid}/task')):
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO,
                                      os.sched_param(priority if tid == loop_tid else others))
                done += 1
            except ProcessLookupError:   # a thread that has just ended
                pass
    except OSError as err:
        return f'driver at SCHED_OTHER (SCHED_FIFO refused: {err.strerror})'
    rest = done - bool(loop_tid)
    return (f"sampling thread {loop_tid or 'unknown'} at SCHED_FIFO {priority}, {rest} other "
            f"thread{'s' * (rest != 1)} at {others}")


class _Run:
    """One guarded driver: the child, its pipes and lock, the watching loop."""

    def __init__(self, command, p, a, log):
        self.safe = SafeState(p)
        self.node, self.log, self.driver_priority = a.node, log, a.driver_priority
        self.monitor = Monitor(a.stall_limit or 3.0 * p['sample_time'] + STALL_MARGIN,
                               a.stop_timeout)
        self.stop_signal = None
        self.errors = None           # of the first safe-state write; None: not written yet
        self.written_in = math.nan   # s from noticing the end to the safe state
        self._writing = threading.Lock()
        self.lock = RobustLock.create()
        self.died, self._died_w = os.pipe()
        self.beats, beats_w = os.pipe()
        fcntl.fcntl(self.beats, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
        self.wake, wake_w = os.pipe()
        for fd in (self.wake, wake_w):
            os.set_blocking(fd, False)
        signal.set_wakeup_fd(wake_w)
        for sig in STOP_SIGNALS:
            signal.signal(sig, lambda *_: None)   # the wake-up fd says which
        try:
            self.proc = subprocess.Popen(
                command, env=dict(os.environ, **{ENV: f'{beats_w},{self.lock.fd}'}),
                pass_fds=(beats_w, self.lock.fd), process_group=0, stdin=subprocess.DEVNULL)
        finally:
            os.close(beats_w)   # only the driver holds it: its end is our end of file
        self.pidfd = os.pidfd_open(self.proc.pid)

    def write_safe(self, noticed):
        """The safe state at once (the first time); ``noticed``: when the end was seen."""
        with self._writing:
            if self.errors is None:
                self.errors = self.safe.write()
                self.written_in = time.monotonic() - noticed

    def _await_death(self):
        """(thread) The driver's sampling thread holds the lock: its end wakes us."""
        self.lock.acquire()
        self.write_safe(time.monotonic())
        os.write(self._died_w, b'.')

    def _first_beat(self):
        threading.stack_size(1 << 18)   # locked memory: no 8 MiB stack
        threading.Thread(target=self._await_death, daemon=True).start()
        self.log(f'guard: {self.node} beats; '
                 f'{driver_realtime(self.proc.pid, self.driver_priority, self.lock.owner())}')

    def kill(self, timeout=5.0):
        """SIGKILL the driver's process group; wait (at most ``timeout``) for it."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        select.select([self.pidfd], [], [], timeout)

    def watch(self):
        """Until the driver ends or a trip; returns ``(kind, now)``: the trip kind
        (None: the driver ended) and when it was seen."""
        full, quiet = select.poll(), select.poll()
        for poller in (full, quiet):
            for fd in (self.pidfd, self.wake, self.died):
                poller.register(fd, select.POLLIN)
        full.register(self.beats, select.POLLIN)
        reading, quiet_until = True, 0.0
        m = self.monitor
        while True:
            now = time.monotonic()
            kind = m.due(now)
            if kind:
                return kind, now
            listen = reading and now >= quiet_until
            until = m.deadline() if listen or not reading else min(m.deadline(), quiet_until)
            timeout = None if until == math.inf else max(0.0, (until - now) * 1e3)
            events = dict((full if listen else quiet).poll(timeout))
            now = time.monotonic()
            m.woke(now, until)
            if self.pidfd in events:
                self.write_safe(now)
                return None, now
            if self.wake in events:
                for sig in os.read(self.wake, 64):
                    if sig in STOP_SIGNALS and self.stop_signal is None:
                        self.stop_signal = sig
                        os.kill(self.proc.pid, sig)
                        m.stop(now)
            if self.died in events:   # the sampling thread ended: safe state written
                os.read(self.died, 1)
                m.end(now)
            if self.beats in events:
                if os.read(self.beats, PIPE_SIZE):
                    if m.last_beat is None:
                        self._first_beat()
                    m.beat(now)
                    quiet_until = now + READ_EVERY
                else:   # end of file: the driver closed its heartbeat, or died
                    reading = False
                    m.end(now)
                    self.write_safe(now)

    def finish(self, kind, seen):
        """Kill a driver that still runs, reap it, confirm the safe state; log
        the end line; return the exit code.  ``kind``, ``seen``: of :meth:`watch`."""
        m = self.monitor
        if kind == 'heartbeat_stalled':
            why = (f'no heartbeat for {(seen - m.last_beat) * 1e3:.1f} ms (limit '
                   f'{m.stall_limit * 1e3:.1f} ms); killed')
        elif kind == 'stop_timeout':
            why = f'still running {m.stop_timeout:g} s after the stop; killed'
        if kind is not None:
            self.write_safe(seen)
            self.kill()
        code = self.proc.wait()
        if kind is None:
            kind, why = end_reason(code, self.stop_signal)
        errors = self.errors
        if errors or self.safe.enabled():
            errors = errors + self.safe.write()
        left = self.safe.enabled()
        if left:
            kind = 'unsafe'
            state = f'{self.safe.name(left)} STILL ENABLED ({"; ".join(errors)})'
        else:
            state = f'{self.safe.report(errors)} {self.written_in * 1e3:.2f} ms after the ' \
                    f'end was seen'
        head = 'guard:' if kind == 'clean' else f'GUARD TRIP {kind}:'
        paused = (f'; the guard itself was paused {m.pauses} times (longest '
                  f'{m.longest_pause * 1e3:.1f} ms; not counted as stalls)' if m.pauses else '')
        self.log(f'{head} {self.node} (pid {self.proc.pid}) {why}; {state}{paused}; '
                 f'exit {EXIT[kind]}')
        return EXIT[kind]


def _run(command, p, a, log):
    run = _Run(command, p, a, log)
    try:
        lines = run.safe.lines
        log(f"guard: watching {a.node} (pid {run.proc.pid}): {run.safe.name()}"
            f"{', direction lines ' + ', '.join(map(str, lines)) if lines else ''} under "
            f"{p['root']}; stall limit {run.monitor.stall_limit * 1e3:.1f} ms; "
            f"{guard_realtime(a.priority)}")
        return run.finish(*run.watch())
    except BaseException as err:   # the guard itself failed: leave nothing energized
        run.write_safe(time.monotonic())
        run.kill()
        log(f'GUARD TRIP guard_error: {type(err).__name__}: {err}; {run.safe.report(run.errors)}'
            f', {a.node} killed; exit {EXIT["guard_error"]}')
        return EXIT['guard_error']


def verify(p, wait, log):
    """Exit code 0 when both channels read disabled within ``wait`` s; else
    write the safe state, say what was left enabled, 7."""
    for sig in STOP_SIGNALS:   # a check that must finish
        signal.signal(sig, signal.SIG_IGN)
    safe = SafeState(p)
    end = time.monotonic() + wait
    while (left := safe.enabled()) and time.monotonic() < end:
        time.sleep(0.01)
    if not left:
        log(f"guard: {safe.name()} disabled under {p['root']}")
        return 0
    errors = safe.write()
    still = safe.enabled()
    now = f'{safe.name(still)} STILL ENABLED' if still else safe.report(errors)
    log(f"guard: UNSAFE: {safe.name(left)} still enabled {wait:g} s after the end under "
        f"{p['root']}; safe state written: now {now}")
    return EXIT['unsafe']


def _positive(text):
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and x > 0.0):
        raise argparse.ArgumentTypeError(f'{text!r}: a finite number of seconds > 0')
    return x


def _priority(text):
    if not (text.isdigit() and int(text) <= 99):
        raise argparse.ArgumentTypeError(f'{text!r}: an integer in [0, 99] (0: leave as is)')
    return int(text)


def main(argv=None):
    """Entry point of the ``guard`` executable."""
    ap = argparse.ArgumentParser(prog='guard', description=__doc__.split('\n')[0])
    ap.add_argument('--stall-limit', type=_positive, default=None,
                    help='s without a heartbeat that trip (default 3 sample periods + 5 ms)')
    ap.add_argument('--stop-timeout', type=_positive, default=5.0,
                    help='s a stopping driver has to exit before it is killed (default 5)')
    ap.add_argument('--priority', type=_priority, default=60, help='SCHED_FIFO of the guard')
    ap.add_argument('--driver-priority', type=_priority, default=50,
                    help='SCHED_FIFO of the driver\'s sampling thread; its other threads '
                         'one below (0: leave the driver as it is)')
    ap.add_argument('--node', default='driver_node', help='node name of the driver\'s parameters')
    ap.add_argument('--verify', action='store_true',
                    help='only check that the channels read disabled (safe state if not)')
    ap.add_argument('--wait', type=_positive, default=2.0, help='--verify: s to wait')
    ap.add_argument('command', nargs=argparse.REMAINDER, help='the driver and its arguments')
    a = ap.parse_args(argv)
    command = a.command[1:] if a.command[:1] == ['--'] else a.command
    log = partial(print, file=sys.stderr, flush=True)
    if not command:
        ap.error('no driver command given')
    try:
        p = outputs(ros_parameters(command, a.node))
    except ParameterError as err:
        log(f'guard: {err}')
        return EXIT['usage']
    if a.verify:
        return verify(p, a.wait, log)
    try:
        return _run(command, p, a, log)
    except OSError as err:   # the command cannot be started
        log(f'guard: cannot start {command[0]!r}: {err}')
        return EXIT['usage']


if __name__ == '__main__':
    sys.exit(main())
