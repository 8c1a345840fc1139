"""What the live view costs the loop: lock-step samples/s with and without it.

Run ``scripts/with_env.sh python benchmarks/live_view.py [--runs 3] [--cycles 100]``;
about a minute per pair of runs on 2 cores.

Each pair runs benchmarks/run_all.py's lock-step loop (``plant_node`` +
``controller_node`` as two processes, ``lqr`` on ``hoffmann2003``, ``cycles``
automatic events, rate = sample index advance / wall time between event
records) once alone (the reference) and once beside ``live_view`` with a
WebSocket client (emv_bringup.live_view.LiveClient) subscribed to every
channel; the pairs alternate so that a drifting machine load hits both.
Printed: each run's samples/s, the medians, their ratio and the messages the
client got.  Target: the loop slows by at most 5 %.
"""

import argparse
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time

import run_all
from processes import INSTALL, ROOT, read_log, stop_process

LIVE_VIEW = os.path.join(INSTALL, 'emv_bringup', 'lib', 'emv_bringup', 'live_view')
TARGET_SLOWDOWN = 0.05


def with_live_view(domain, cycles, port):
    """One loop run beside live_view and a subscribed client: (figures, messages got)."""
    from emv_bringup.live_view import LiveClient
    log = tempfile.TemporaryFile()
    # no preexec_fn: this process already has DDS threads
    proc = subprocess.Popen([LIVE_VIEW, '--ros-args', '-p', f'port:={port}'],
                            env=run_all._env(domain), cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=log, stderr=subprocess.STDOUT)
    client, deadline = None, time.monotonic() + 30.0
    try:
        while client is None:
            try:
                client = LiveClient(port)
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f'live_view did not serve: {read_log(log)[-300:]}')
                time.sleep(0.1)
        figures = run_all.lockstep_run('processes', domain, cycles)
        return figures, {topic: len(m) for topic, m in client.messages.items()}
    finally:
        if client is not None:
            client.close()
        stop_process(proc)
        log.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--runs', type=int, default=3, help='pairs of runs')
    ap.add_argument('--cycles', type=int, default=100, help='valve events per run')
    ap.add_argument('--port', type=int, default=18765, help="the live view's port")
    args = ap.parse_args(argv)
    domain = random.randint(100, 200)
    alone, beside, problems = [], [], []
    for i in range(args.runs):
        print(f'pair {i + 1} of {args.runs} ...', file=sys.stderr)
        ref = run_all.lockstep_run('processes', domain, args.cycles)
        live, got = with_live_view(domain + 1, args.cycles, args.port)
        domain += 2
        alone.append(ref['samples_per_s'])
        beside.append(live['samples_per_s'])
        problems += ref['problems'] + live['problems']
        print(f"  alone {alone[-1]:8.0f} samples/s   beside the live view {beside[-1]:8.0f} "
              f"samples/s   client got {got}")
    a, b = statistics.median(alone), statistics.median(beside)
    slowdown = 1.0 - b / a
    verdict = 'met' if slowdown <= TARGET_SLOWDOWN else 'MISSED'
    print(f'\nlock-step loop, median of {args.runs}: alone {a:.0f} samples/s (reference), '
          f'beside the live view {b:.0f} samples/s: slowdown {100 * slowdown:+.1f} % '
          f'(target <= {100 * TARGET_SLOWDOWN:.0f} %: {verdict})')
    for p in problems:
        print('PROBLEM:', p)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
