"""Child processes and CPU accounting of the benchmarks.

``start_process`` / ``stop_process`` run a node executable whose log goes to
a file and which gets SIGINT if the benchmark dies (PR_SET_PDEATHSIG: ctypes,
as the standard library has no prctl); ``OtherLoad`` is the share of the
machine's CPU other processes used meanwhile, from /proc.
"""

import ctypes
import math
import os
import signal
import subprocess
import sys
import time

__all__ = ['INSTALL', 'OtherLoad', 'ROOT', 'cpu_s', 'percentile', 'read_log', 'start_process',
           'stop_process']

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
INSTALL = os.path.join(ROOT, 'ros2_ws', 'install')

try:   # loaded here, not in the forked child (no dlopen between fork and exec)
    _PRCTL = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith('linux') else None
except (OSError, AttributeError):
    _PRCTL = None


def _pdeathsig():
    """In the child: get SIGINT if the benchmark process dies (PR_SET_PDEATHSIG)."""
    _PRCTL(1, signal.SIGINT)


def start_process(cmd, env, log):
    return subprocess.Popen(cmd, env=env, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT,
                            preexec_fn=_pdeathsig if _PRCTL is not None else None)


def stop_process(proc, timeout=10.0):
    """SIGINT, wait; escalate only if the process does not exit.  Returns its code."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return proc.returncode


def read_log(log):
    log.flush()
    log.seek(0)
    return log.read().decode(errors='replace')


def percentile(sorted_xs, q):
    if not sorted_xs:
        return math.nan
    i = min(len(sorted_xs) - 1, max(0, math.ceil(q / 100.0 * len(sorted_xs)) - 1))
    return sorted_xs[i]


def cpu_s(pid):
    """User + system CPU time (s) of process ``pid`` so far (Linux), or NaN."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return math.nan


def _machine_busy_s():
    """CPU seconds all processes of the machine used so far (/proc/stat), or NaN."""
    try:
        with open('/proc/stat') as f:
            ticks = [int(x) for x in f.readline().split()[1:8]]
    except (OSError, ValueError):
        return math.nan
    user, nice, system, _idle, _iowait, irq, softirq = ticks
    return (user + nice + system + irq + softirq) / os.sysconf('SC_CLK_TCK')


class OtherLoad:
    """Share of the machine's CPU that processes other than ours used meanwhile."""

    def __init__(self, pids=()):
        self.pids = list(pids)
        self._t = time.monotonic()
        self._busy = _machine_busy_s()
        self._ours = self._ours_s()

    def _ours_s(self):
        return time.process_time() + sum(cpu_s(pid) for pid in self.pids)

    def share(self):
        """Other processes' CPU / (wall time x CPUs) since construction, 0..1."""
        wall = time.monotonic() - self._t
        other = (_machine_busy_s() - self._busy) - (self._ours_s() - self._ours)
        return max(0.0, other / (wall * (os.cpu_count() or 1))) if wall > 0 else math.nan
