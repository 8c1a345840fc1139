"""startup_check: no event lost at start-up, one cycle numbering, on a loaded machine.

Starts ``scripts/run_testbench.sh --cycles N`` for every built-in controller
on a model of its paper, ``--runs K`` times each, with ``--load L`` busy
processes beside it (the way a CI gate would), and checks each run's
``summary.json``: cycles numbered 0 .. N-1 in order, alternating from the
initial seat, half of them per direction.  A controller that designs slowly
(pi: 0.2-0.4 s, longer under load) once lost the first event to a
supervisor that started on discovery alone (docs/faults.md, start-up).

Run: ``scripts/startup_check.sh [--runs 5] [--load 2] [--json FILE]`` (exit 1 if
any run failed).
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

from emv_bringup.load import Load

#: each built-in on a model of its paper; the ILC runs where seed 000's design exists
CASES = {'lqr': ('hoffmann2003', True), 'posflux': ('peterson2006', True),
         'clf': ('peterson2006', False), 'flatness': ('chung2007', False),
         'pi': ('chung2007', False)}


def check(summary, cycles):
    """Problems of one run's summary (empty: every event ran, numbered once)."""
    got = [c['cycle'] for c in summary.get('cycles', [])]
    events = [c['event'] for c in summary.get('cycles', [])]
    problems = []
    if got != list(range(cycles)):
        problems.append(f'cycles {got}, not 0..{cycles - 1}')
    if any(a == b for a, b in zip(events, events[1:])):
        problems.append(f'events do not alternate: {events}')
    if events.count('open') != cycles // 2 or events.count('close') != cycles - cycles // 2:
        problems.append(f"{events.count('open')} openings and {events.count('close')} "
                        f'closings of {cycles}')
    return problems


def run_one(script, controller, out, cycles, timeout):
    """One run_testbench run; its problems (empty if it passed)."""
    model, ilc = CASES[controller]
    cmd = ['bash', str(script), '--controller', controller, '--model', model,
           '--cycles', str(cycles), '--out', str(out)] + ([] if ilc else ['--no-ilc'])
    out.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix('.log'), 'w') as log:
        try:
            rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT,
                                timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            return [f'not finished after {timeout} s']
    try:
        summary = json.loads((out / 'summary.json').read_text())
    except (OSError, ValueError) as err:
        return [f'exit {rc}, no summary.json ({err})']
    return ([f'exit {rc}'] if rc else []) + check(summary, cycles)


def main(argv=None):
    """Entry point (exit 1 if any run failed)."""
    ap = argparse.ArgumentParser(prog='startup_check', description=__doc__.split('\n')[0])
    ap.add_argument('--controllers', default=','.join(CASES),
                    help=f"comma-separated, of {', '.join(CASES)}")
    ap.add_argument('--runs', type=int, default=5, help='runs of every controller')
    ap.add_argument('--cycles', type=int, default=6, help='valve events per run (even)')
    ap.add_argument('--load', type=int, default=2,
                    help='busy processes beside the runs (2 load both cores here)')
    ap.add_argument('--out', default='out/startup_check', help='runs and their logs')
    ap.add_argument('--timeout', type=float, default=300.0, help='seconds per run')
    ap.add_argument('--json', help='also write every run to this JSON file')
    ap.add_argument('--script', default='scripts/run_testbench.sh',
                    help="the bench's start script (default: the checkout's, from its root)")
    a = ap.parse_args(argv)
    names = [c.strip() for c in a.controllers.split(',') if c.strip()]
    unknown = set(names) - set(CASES)
    if unknown:
        ap.error(f'unknown controller(s) {sorted(unknown)}; choose from {list(CASES)}')
    if a.runs < 1 or a.load < 0 or a.cycles < 2 or a.cycles % 2:
        ap.error('--runs needs >= 1, --load >= 0, --cycles an even number >= 2')
    results = {name: [] for name in names}
    with Load(a.load):
        for name in names:
            for k in range(a.runs):
                out = Path(a.out) / f'{name}-{k}'
                problems = run_one(a.script, name, out, a.cycles, a.timeout)
                results[name].append(problems)
                print(f'startup_check: {name} run {k + 1} of {a.runs}, load {a.load}: '
                      + ('ok' if not problems else 'FAILED: ' + '; '.join(problems)),
                      flush=True)
    for name, runs in results.items():
        print(f'{name}: {sum(not p for p in runs)} of {len(runs)} runs with all '
              f'{a.cycles} events numbered 0..{a.cycles - 1}')
    if a.json:
        Path(a.json).write_text(json.dumps({'load': a.load, 'cycles': a.cycles,
                                            'runs': results}, indent=1))
    return 0 if not any(p for runs in results.values() for p in runs) else 1


if __name__ == '__main__':
    sys.exit(main())
