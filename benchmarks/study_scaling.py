"""Study throughput: runs per minute of the same short study on a local Dask
cluster of 1 and of 2 worker processes, measured beside each other in one
run (issue target: 2 workers >= 1.7x 1 worker), and the CPU time of one
200-cycle lqr + ILC run on hoffmann2003 beside it.

Run: ``scripts/with_env.sh python benchmarks/study_scaling.py [--runs N] [--cycles C]``
"""

import argparse
import tempfile
import time

from emv_bringup.study import execute, grid, run_study


def runs_per_minute(configs, workers):
    with tempfile.TemporaryDirectory() as out:
        t0 = time.monotonic()
        run_study(configs, out, workers=workers, progress=lambda _: None)
        return len(configs) / (time.monotonic() - t0) * 60.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--runs', type=int, default=16)
    ap.add_argument('--cycles', type=int, default=200)
    a = ap.parse_args()
    configs = grid(['lqr'], ['hoffmann2003'], ['best'], cycles=a.cycles,
                   scales={'mass': [0.8 + 0.4 * k / max(a.runs - 1, 1) for k in range(a.runs)]})
    one = runs_per_minute(configs, 1)
    two = runs_per_minute(configs, 2)
    print(f'study of {a.runs} runs x {a.cycles} cycles (lqr + ILC best, hoffmann2003): '
          f'1 worker {one:.1f} runs/min, 2 workers {two:.1f} runs/min, ratio {two / one:.2f} '
          f'(target >= 1.7)')
    cfg = grid(['lqr'], ['hoffmann2003'], ['best'], cycles=200)[0]
    execute(grid(['lqr'], ['hoffmann2003'], ['none'], cycles=2)[0])   # imports, kernels loaded
    cpu = execute(cfg)['cpu_s']
    print(f'one 200-cycle run of lqr + ILC on hoffmann2003: {cpu:.1f} s CPU (target < 2 s)')


if __name__ == '__main__':
    main()
