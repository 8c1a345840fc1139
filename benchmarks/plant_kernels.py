"""Benchmark of the compiled plant sample (emv_plant.kernels) beside the pure-Python one.

Run ``scripts/with_env.sh python benchmarks/plant_kernels.py [--json PATH]
[--events N]`` (the installed packages).  Half a minute on 2 cores.

For each model of ``emv_plant.models.MODELS`` and ``chung2007`` with eddy
currents, at 0.1 ms and 0.05 ms samples: ``events`` (20) free-flight valve
events as in benchmarks/plant_loop.py (a new ``Simulator`` on the upper seat
without holding flux, 40 ms of the lower coil at ``LANDING_U_L``, u_u = 0:
flight, landing, seated), stepped by ``Simulator(..., compiled=True)`` and by
the pure-Python simulator, events alternating between the two so both see the
same machine load.  Every ``step`` call is timed: p50 / p99 (us) and
samples/s (samples over the summed step time); ``kernel %`` is the share of
samples the kernel did (seat events included; the rest, stiff ones, are
Python's Radau whatever ``compiled`` says).  An untimed check compares the two simulators'
final states (exit code 1 if they differ by more than a relative 1e-12).
Construction, compilation and cache loading are outside the timings (the
kernel compiles or loads at the first ``compiled=True`` construction).
"""

import argparse
import json
import math
import os
import statistics
import sys
import time

from emv_plant.models import MODELS, make_model
from emv_plant.simulator import Simulator

#: lower-coil voltage (V) that lands each model within the event (plant_loop.py's)
LANDING_U_L = {'hoffmann2003': 110.0, 'hoffmann2003_printed': 200.0,
               'peterson2006': 60.0, 'chung2007': 20.0}
CASES = [(name, {}) for name in MODELS] + [('chung2007', {'eddy_currents': True})]
SAMPLE_TIMES = (1.0e-4, 5.0e-5)
EVENT_TIME = 0.04


def _event(model, sample_time, u_l, compiled, times):
    """One valve event; appends each step's seconds to ``times``; returns the simulator."""
    sim = Simulator(model, sample_time, compiled=compiled)
    clock = time.perf_counter
    step = sim.step
    for _ in range(round(EVENT_TIME / sample_time)):
        t0 = clock()
        step(u_l, 0.0)
        times.append(clock() - t0)
    return sim


class _Counted:
    """A simulator's kernel whose samples are counted (the untimed share run)."""

    def __init__(self, kernel):
        self.kernel, self.calls, self.samples = kernel, 0, 0

    def step(self, sim, u_l, u_u):
        out = self.kernel.step(sim, u_l, u_u)
        self.calls += 1
        self.samples += out[0] > 0
        return out


def _kernel_share(model, sample_time, u_l):
    """Share of one event's samples the kernel did (untimed; compiles or loads it)."""
    sim = Simulator(model, sample_time, compiled=True)
    counted = sim._kernel = _Counted(sim._kernel)
    for _ in range(round(EVENT_TIME / sample_time)):
        sim.step(u_l, 0.0)
    return counted.samples / counted.calls


def measure(name, options, sample_time, events):
    """p50 / p99 / samples/s of compiled and Python stepping, same run."""
    model = make_model(name, **options)
    u_l = LANDING_U_L[name]
    share = _kernel_share(model, sample_time, u_l)
    times = {True: [], False: []}
    final = {}
    for _ in range(events):
        for compiled in (True, False):
            final[compiled] = _event(model, sample_time, u_l, compiled, times[compiled])
    same = (len(final[True].state) == len(final[False].state) and all(
        math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
        for a, b in zip(final[True].state, final[False].state)))
    out = {'model': name + (' eddy' if options else ''), 'sample_time_s': sample_time,
           'samples': len(times[True]), 'events': events, 'u_l_V': u_l,
           'kernel_share': share, 'equal': same}
    for compiled, key in ((True, 'compiled'), (False, 'python')):
        q = statistics.quantiles(times[compiled], n=100)
        out[key] = {'p50_us': 1e6 * q[49], 'p99_us': 1e6 * q[98],
                    'samples_per_s': len(times[compiled]) / sum(times[compiled])}
    out['speedup_p50'] = out['python']['p50_us'] / out['compiled']['p50_us']
    return out


def report(results):
    lines = [f"{'model':<22}{'T ms':>6}{'kernel %':>9}"
             f"{'compiled p50/p99 us':>21}{'samples/s':>11}"
             f"{'python p50/p99 us':>19}{'samples/s':>11}{'p50 x':>7}"]
    for r in results:
        c, p = r['compiled'], r['python']
        lines.append(f"{r['model']:<22}{1e3 * r['sample_time_s']:>6.2f}"
                     f"{100 * r['kernel_share']:>9.1f}"
                     f"{c['p50_us']:>13.2f} /{c['p99_us']:>6.1f}{c['samples_per_s']:>11,.0f}"
                     f"{p['p50_us']:>11.2f} /{p['p99_us']:>6.1f}{p['samples_per_s']:>11,.0f}"
                     f"{r['speedup_p50']:>7.1f}" + ('' if r['equal'] else '   NOT EQUAL'))
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', metavar='PATH', help='also write the figures as JSON here')
    ap.add_argument('--events', type=int, default=20, help='valve events per model and T')
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    Simulator(make_model('hoffmann2003'), compiled=True)
    compile_s = time.perf_counter() - t0
    results = [measure(name, options, ts, args.events)
               for name, options in CASES for ts in SAMPLE_TIMES]
    print(f'{args.events} free-flight valve events of {1e3 * EVENT_TIME:.0f} ms per model '
          f'and sample time T, compiled and Python alternating; load average '
          f'{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; first compiled '
          f'construction (numba import, compile or cache load) {compile_s:.1f} s')
    print(report(results))
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'results': results, 'first_construction_s': compile_s}, f, indent=2)
            f.write('\n')
    return 0 if all(r['equal'] for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
