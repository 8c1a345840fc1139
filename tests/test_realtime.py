"""The real-time loop's deadlines and statistics (emv_plant.realtime), on a
synthetic clock: no timing of this machine is asserted."""

import math
import os
import threading

import pytest

from emv_plant.realtime import PARTS, Deadlines, pin_to_cpu, run_loop


TICK = 1e-7     # s each reading of the clock takes (a busy-wait moves on)


class FakeClock:
    """A clock that moves when the loop sleeps, works or reads it."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        self.t += TICK
        return self.t

    def sleep(self, d):
        self.t += d


def loop(work, samples, period=1e-4):
    """Run ``samples`` samples whose update takes ``work(k)`` seconds."""
    clock = FakeClock()
    d = Deadlines(period, clock=clock, sleep=clock.sleep, spin=2e-5)
    starts, k = [], [0]
    d.slots = []

    def read(now, slot):
        starts.append(now)
        d.slots.append(slot)
        return k[0]

    def update(m):
        clock.t += work(m)
        k[0] += 1
        return m

    stats = run_loop(read, update, lambda m, out, now: None, lambda m, out: None, d,
                     lambda: k[0] >= samples, clock=clock)
    return stats, starts, d


def test_samples_start_on_absolute_deadlines():
    stats, starts, d = loop(lambda k: 3e-5, 50)
    assert all(math.isclose(b - a, 1e-4, rel_tol=0.011) for a, b in zip(starts, starts[1:]))
    assert d.missed == 0 and d.skipped == 0 and stats.samples == 50
    f = stats.figures()
    assert math.isclose(f['period_p50_s'], 1e-4, rel_tol=0.011)
    assert math.isclose(f['update_p50_s'], 3e-5, rel_tol=0.011)
    assert set(f) >= {f'{p}_p99_s' for p in PARTS} | {'missed_share', 'skipped_slots'}


def test_an_overrun_is_counted_and_never_made_up_in_a_burst():
    # sample 10 takes 3.5 periods: it misses its deadline, the 3 slots it ran
    # through are skipped, and the next sample starts on the next slot ahead
    stats, starts, d = loop(lambda k: 3.5e-4 if k == 10 else 2e-5, 30)
    assert d.missed == 1 and d.skipped == 3
    gaps = [b - a for a, b in zip(starts, starts[1:])]
    assert math.isclose(gaps[10], 4e-4, rel_tol=0.011)          # no sample squeezed in
    assert all(math.isclose(g, 1e-4, rel_tol=0.011) for i, g in enumerate(gaps) if i != 10)
    assert all(abs((s - starts[0]) / 1e-4 - round((s - starts[0]) / 1e-4)) < 0.01
               for s in starts)                                # still on the grid
    assert math.isclose(stats.figures()['missed_share'], 1 / 30)
    assert 'missed deadlines 1 (3.33 %), skipped slots 3' in stats.line()
    # read is told each sample's slot: the skipped ones leave a gap
    assert d.slots == list(range(11)) + list(range(14, 33))


def test_a_sample_that_ends_within_its_period_is_not_missed():
    _, starts, d = loop(lambda k: 0.99e-4, 10)
    assert d.missed == 0 and d.skipped == 0
    assert math.isclose(starts[-1] - starts[0], 9e-4, rel_tol=0.011)


def test_pin_to_cpu_moves_only_the_calling_thread_and_refuses_a_missing_cpu():
    before = os.sched_getaffinity(0)
    cpu = max(before)
    seen = []

    def pinned():
        pin_to_cpu(cpu)
        seen.append(os.sched_getaffinity(0))
    t = threading.Thread(target=pinned)
    t.start()
    t.join()
    assert seen == [{cpu}] and os.sched_getaffinity(0) == before
    pin_to_cpu(-1)                            # leaves it
    assert os.sched_getaffinity(0) == before
    with pytest.raises(ValueError, match='this machine has CPUs'):
        pin_to_cpu(os.cpu_count())
