"""A sampled loop on absolute wall-clock deadlines, and its statistics.

Like ros2_control's controller_manager: sample ``k`` is due at ``t0 + k T``;
the loop sleeps until ``spin`` before that instant and busy-waits the rest
(``time.sleep`` overshoots by 50-100 us here, a whole period at 10 kHz), then
reads, updates and writes.  A sample whose work ends after its deadline (the
next sample's due instant) is a *missed deadline*; slots that passed during
an overrun are *skipped* and counted, never made up in a burst: the loop
goes on at the next slot still ahead.  Written by hand: neither rclpy nor a
kept library has a wall-clock loop with these rules (rclpy timers drift with
the executor and catch up in bursts).

The statistics (:class:`LoopStats`) are those controller_manager reports:
achieved period p50 / p99 / max, missed deadlines (count and share), and the
time of each part of a sample (read, update, write, publish).
"""

import ctypes
import math
import os
import time
from collections import Counter

__all__ = ['Deadlines', 'LoopStats', 'PARTS', 'Timing', 'pin_to_cpu', 'precise_sleep',
           'run_loop']

#: the parts of one sample, in order
PARTS = ('read', 'update', 'write', 'publish')
# the last stretch (s) before a deadline that is busy-waited, not slept: a sleep
# overshoots by about 6 us (p99 13 us) here once the timer slack is 1 ns
SPIN = 3.0e-5
_PR_SET_TIMERSLACK = 29


def precise_sleep():
    """Set the calling thread's timer slack to 1 ns (Linux ``prctl``): a short
    ``time.sleep`` then overshoots by about 6 us instead of the default 50 us
    slack plus wake-up (76 us for a 20 us sleep measured here).  Returns
    whether it was set (False off Linux)."""
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def pin_to_cpu(cpu):
    """Run the calling thread on CPU ``cpu`` only (Linux affinity; -1: leave it).
    Raises ``OSError`` (or ``ValueError`` for a CPU this machine does not
    have) when it cannot."""
    if cpu < 0:
        return
    if cpu >= os.cpu_count():
        raise ValueError(f'CPU {cpu}: this machine has CPUs 0-{os.cpu_count() - 1}')
    os.sched_setaffinity(0, {cpu})     # pid 0: the calling thread


class Timing:
    """Mean, standard deviation, worst, median and 99th percentile of a series
    of durations (s) over the whole run.

    The percentiles come from bins 1 % wide (a figure is its bin's upper
    edge, so it is at most 1 % high): adding is a counter increment and a
    report scans a few hundred bins, where sorting a window of samples held
    the GIL for milliseconds and cost a real-time loop its deadlines.
    """

    _FLOOR = 1.0e-7                 # s: durations below count in the first bin
    _WIDTH = math.log(1.01)

    def __init__(self, name):
        self.name = name
        self.count, self.total, self.squares, self.worst = 0, 0.0, 0.0, 0.0
        self.bins = Counter()

    def add(self, d):
        """Record duration ``d``."""
        self.count += 1
        self.total += d
        self.squares += d * d
        self.worst = max(self.worst, d)
        self.bins[int(math.log(d / self._FLOOR) / self._WIDTH) if d > self._FLOOR else 0] += 1

    def _quantile(self, q):
        need, seen = q * self.count, 0
        for b in sorted(self.bins):
            seen += self.bins[b]
            if seen >= need:
                return min(self._FLOOR * math.exp((b + 1) * self._WIDTH), self.worst)
        return self.worst

    def figures(self):
        """``<name>_s`` (mean), ``_jitter_s``, ``_max_s``, ``_p50_s``, ``_p99_s``
        (NaN before the first)."""
        n = self.name
        keys = [f'{n}_s', f'{n}_jitter_s', f'{n}_max_s', f'{n}_p50_s', f'{n}_p99_s']
        if not self.count:
            return dict.fromkeys(keys, math.nan)
        mean = self.total / self.count
        return dict(zip(keys, (mean, max(self.squares / self.count - mean * mean, 0.0) ** 0.5,
                               self.worst, self._quantile(0.5), self._quantile(0.99))))


class Deadlines:
    """Absolute deadlines ``t0 + k period`` on ``clock`` (see the module docstring)."""

    def __init__(self, period, clock=time.monotonic, sleep=time.sleep, spin=SPIN):
        self.period = float(period)
        self.clock, self.sleep, self.spin = clock, sleep, spin
        self.due = None
        self.missed = 0
        self.skipped = 0
        #: index of the slot due next (0 first; skipped slots count)
        self.slot = 0

    def wait(self, stop=None):
        """Block until the next sample is due; return the instant it starts
        (``None`` when ``stop()`` became true while waiting)."""
        now = self.clock()
        if self.due is None:
            self.due = now
        while now < self.due:
            if stop is not None and stop():
                return None
            if self.due - now > self.spin:
                self.sleep(self.due - now - self.spin)
            now = self.clock()
        return now

    def finish(self, end):
        """The sample started last ended at ``end``: count a missed deadline and
        skip the slots already passed.  Returns True if it missed."""
        self.due += self.period
        self.slot += 1
        missed = end > self.due
        if missed:
            self.missed += 1
            behind = math.floor((end - self.due) / self.period) + 1
            self.skipped += behind
            self.due += behind * self.period
            self.slot += behind
        return missed


class LoopStats:
    """Achieved period, missed deadlines and per-part times of a sampled loop."""

    def __init__(self, deadlines):
        self.deadlines = deadlines
        self.samples = 0
        self.period = Timing('period')
        self.parts = {part: Timing(part) for part in PARTS}
        self._last_start = None

    def add(self, start, marks):
        """One sample that started at ``start``; ``marks`` are the instants each
        of :data:`PARTS` ended."""
        self.samples += 1
        if self._last_start is not None:
            self.period.add(start - self._last_start)
        self._last_start = start
        for part, begin, end in zip(PARTS, (start,) + tuple(marks), marks):
            self.parts[part].add(end - begin)

    def figures(self):
        """Flat dict for /diagnostics and the summary (s; NaN where unmeasured)."""
        d = self.deadlines
        out = {'samples': self.samples, 'sample_time_s': d.period,
               'missed_deadlines': d.missed, 'skipped_slots': d.skipped,
               'missed_share': d.missed / self.samples if self.samples else math.nan}
        for timing in (self.period, *self.parts.values()):
            out.update({k: v for k, v in timing.figures().items()
                        if not k.endswith(('_jitter_s',))})
        return out

    def line(self):
        """One line for the log."""
        f = self.figures()
        us = 1e6
        parts = ', '.join(f"{p} {f[f'{p}_p50_s'] * us:.0f}/{f[f'{p}_p99_s'] * us:.0f}"
                          for p in PARTS)
        return (f"{f['samples']} samples at T = {f['sample_time_s'] * us:.0f} us: period p50 "
                f"{f['period_p50_s'] * us:.1f} us, p99 {f['period_p99_s'] * us:.1f} us, max "
                f"{f['period_max_s'] * us:.1f} us; missed deadlines {f['missed_deadlines']} "
                f"({f['missed_share'] * 100:.2f} %), skipped slots {f['skipped_slots']}; "
                f'p50/p99 us: {parts}')


def run_loop(read, update, write, publish, deadlines, stop, stats=None, clock=time.monotonic):
    """Run samples until ``stop()``: ``m = read(start, slot)`` (``slot``: the
    index of this slot, skipped ones counted; None: nothing this slot),
    ``out = update(m)``, ``write(m, out, now)``, ``publish(m, out)``.

    Returns the :class:`LoopStats` (``stats``, or new ones), kept up to date
    while it runs.  An exception ends the loop (the caller makes the
    hardware safe).
    """
    stats = stats or LoopStats(deadlines)
    precise_sleep()
    while True:
        start = deadlines.wait(stop)
        if start is None:
            return stats
        m = read(start, deadlines.slot)
        if m is None:
            deadlines.finish(clock())
            continue
        t_read = clock()
        out = update(m)
        t_update = clock()
        write(m, out, t_update)
        t_write = clock()
        publish(m, out)
        t_publish = clock()
        stats.add(start, (t_read, t_update, t_write, t_publish))
        deadlines.finish(t_publish)
