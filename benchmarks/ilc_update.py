"""Benchmark of the SVD ILC (emv_ilc.learning): per-cycle update and design time.

Run ``scripts/with_env.sh python benchmarks/ilc_update.py [--json PATH]
[--updates N] [--repeats R]`` (the installed packages).  A few seconds.

For each size (N window samples, M inputs; the default (20, 50) first, then
up to N, M = 200) the learner is designed around the seed 000 LQR loop on
hoffmann2003 (``LQRObserverController.closed_loop()``):

* design: ``ILCLearner(...)`` as a whole (lifted model from python-control's
  impulse and initial responses, the SVD, the law, the scaling), best of
  ``repeats``; the SVD alone is also given.
* update: ``ILCLearner.update(cycle)`` on a landed cycle whose positions
  come from the lifted linear model (so every call takes the learning path:
  desired trajectory, error, applied input, two mat-vec products, the next
  feedforward lists); median and 99th percentile of ``updates`` calls.
* reference, same run: the two bare mat-vec products ``A_u @ u + A_e @ e``
  the update cannot beat, and the 0.1 ms sample period of the inner loop.

BLAS runs on one thread (set before numpy loads, unless the environment says
otherwise).  The p99 column is at the mercy of the machine's load (printed).
"""

import argparse
import json
import os
import statistics
import sys
import time

# one BLAS thread: the matrices are small, threads only add latency (and on a
# loaded 2-core machine, 10-100x outliers); a bench computer would pin it too
for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(var, '1')

import numpy as np  # noqa: E402

from emv_controller.lqr_observer import LQRObserverController  # noqa: E402
from emv_ilc.learning import DEFAULT_SIZES, CycleData, ILCLearner  # noqa: E402
from emv_ilc.lifted import paper_time_constant  # noqa: E402
from emv_plant.models import make_model  # noqa: E402

SAMPLE_TIME = 1.0e-4
SIZES = (DEFAULT_SIZES, (50, 100), (100, 150), (100, 200), (150, 200), (190, 200))


def _cycle(learner, k_fb=34):
    # positions of the lifted linear model for the current feedforward
    u_pre, y_r = learner.feedforward()
    n, n_pre = learner.n_out, learner.n_pre
    y_d = learner.desired(-3.7e-3, -1.1, k_fb)
    u_l = [u_pre[min(max(k, 0), len(u_pre) - 1)] for k in range(k_fb - n_pre, k_fb)]
    ref = [y_r[min(j, len(y_r) - 1)] for j in range(n)] if y_r else list(y_d)
    u = np.concatenate([np.array(u_l) - learner.u_eq, np.array(ref) - learner.y_eq])
    y = learner.y_eq + learner.lifted.P @ u + 1e-5
    return CycleData([-3.7e-3] + y.tolist(), k_fb, -3.7e-3, -1.1, -0.05, True, None, k_fb + 1)


def measure(n_out, n_in, updates, repeats):
    model = make_model('hoffmann2003')
    core = LQRObserverController(model, SAMPLE_TIME, 200.0)
    cl = core.closed_loop()
    kw = dict(y_seat=model.y_seat, u_eq=core.u_eq, supply=200.0, after_contact='measured')
    tr = paper_time_constant(model)
    design = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        learner = ILCLearner(cl, SAMPLE_TIME, n_out, n_in, tr, **kw)
        design.append(time.perf_counter() - t0)
    p = learner.lifted.P
    svd = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.linalg.svd(p)
        svd.append(time.perf_counter() - t0)
    per_update, fell_back = [], 0
    for _ in range(updates):
        cycle = _cycle(learner)
        t0 = time.perf_counter()
        _, info = learner.update(cycle)
        per_update.append(time.perf_counter() - t0)
        fell_back += info['fell_back']
    u, e = np.zeros(n_in), np.zeros(n_out)
    a_u, a_e = learner._a_u, learner._a_e
    bare = []
    for _ in range(updates):
        t0 = time.perf_counter()
        a_u @ u + a_e @ e
        bare.append(time.perf_counter() - t0)
    q = statistics.quantiles(per_update, n=100)
    return {'N': n_out, 'M': n_in, 'design_ms': 1e3 * min(design), 'svd_ms': 1e3 * min(svd),
            'update_us_median': 1e6 * statistics.median(per_update), 'update_us_p99': 1e6 * q[98],
            'matvec_us_median': 1e6 * statistics.median(bare), 'fell_back': fell_back,
            'rank': learner.report.rank}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--updates', type=int, default=2000, help='timed updates per size')
    ap.add_argument('--repeats', type=int, default=5, help='designs per size (best taken)')
    ap.add_argument('--json', help='write the figures to this file')
    args = ap.parse_args(argv)
    rows = [measure(n, m, args.updates, args.repeats) for n, m in SIZES]
    print(f'SVD ILC, seed 000 LQR loop on hoffmann2003, {args.updates} updates per size; '
          f'inner-loop sample period {SAMPLE_TIME * 1e6:.0f} us; load average '
          f'{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs')
    head = ('N', 'M', 'rank', 'design ms', 'SVD ms', 'update us p50', 'update us p99',
            'bare mat-vec us', 'update / mat-vec')
    print(' | '.join(head))
    print(' | '.join('---' for _ in head))
    for r in rows:
        print(f"{r['N']} | {r['M']} | {r['rank']} | {r['design_ms']:.1f} | {r['svd_ms']:.2f} | "
              f"{r['update_us_median']:.0f} | {r['update_us_p99']:.0f} | "
              f"{r['matvec_us_median']:.1f} | {r['update_us_median'] / r['matvec_us_median']:.0f}")
    if any(r['fell_back'] for r in rows):
        print('warning: some timed updates fell back (not the learning path)')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump({'sizes': rows, 'updates': args.updates}, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
