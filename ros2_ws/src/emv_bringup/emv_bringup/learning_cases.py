"""``learning_cases [--out docs/cases]``: issue 4's three cases, both ILC settings.

Each case runs plant, controller and ILC supervisor through the wire in one
process (lock-step, default plant, 100 cycles: the same figures as separate
processes, since lock-step does not depend on the machine), once with
``ilc_settings:=paper`` and once with ``best``.  Writes per case and setting
a per-cycle table (``<case>_<settings>.md``) and a learning curve
(``<case>_<settings>.png``), and ``README.md`` with the side-by-side table
of the targets.  ``tests/test_learning_cases.py`` judges the same runs.
"""

import argparse
import os
import sys
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

from emv_bringup.plots import plot_learning_curve
from emv_controller.controller_node import ControllerNode
from emv_ilc.ilc_supervisor_node import SupervisorNode
from emv_plant.plant_node import PlantNode

__all__ = ['CASES', 'judge', 'learn', 'main']

CYCLES = 100
#: case -> (what it is, plant / supervisor options)
CASES = {
    'case1': ('no gas force, no sensor noise', {}),
    'case2+': ('gas-force ramp 2 N / 10 cycles, opposing the opening',
               {'gas_force_step': 2.0, 'gas_force_sign': 1.0}),
    'case2-': ('gas-force ramp 2 N / 10 cycles, aiding the opening',
               {'gas_force_step': 2.0, 'gas_force_sign': -1.0}),
    'case3': ('seed 000 position-sensor noise', {'sensor_noise': True}),
}


def learn(context, case, settings='best', controller='lqr', cycles=CYCLES):
    """Run ``case`` through the three nodes in ``context``; the supervisor's results."""
    opts = dict(CASES[case][1])
    noise = opts.pop('sensor_noise', False)

    def p(d):
        return [Parameter(k, value=v) for k, v in d.items()]
    nodes = (PlantNode(context=context, parameter_overrides=p({'sensor_noise': noise})),
             ControllerNode(context=context, parameter_overrides=p(
                 {'controller': controller, 'wait_for_supervisor': True})),
             SupervisorNode(context=context, parameter_overrides=p(
                 dict(opts, controller=controller, cycles=cycles, ilc_settings=settings))))
    ex = SingleThreadedExecutor(context=context)
    for n in nodes:
        ex.add_node(n)
    sup = nodes[2].sup
    try:
        while not sup.done:
            ex.spin_once(timeout_sec=0.05)
    finally:
        ex.shutdown()
        for n in nodes:
            n.destroy_node()
    return sup.results


def _soft(results, v_max, first=20):
    later = results[first:]
    return sum(r['contact_velocity'] is not None and abs(r['contact_velocity']) < v_max
               for r in later) / max(len(later), 1)


def judge(case, results):
    """``(met, text)``: issue 4's target for ``case`` against ``results``."""
    misses = sum(not r['landed'] for r in results)
    if case == 'case1':
        ok = [r['contact_velocity'] is not None and abs(r['contact_velocity']) < 0.05
              and r['travel_time'] is not None and r['travel_time'] <= 4.5e-3 for r in results]
        first = next((c for c in range(20) if all(ok[c:])), None)
        tail = [r for r in results[20:] if r['contact_velocity'] is not None]
        worst = max((abs(r['contact_velocity']) for r in tail), default=float('nan'))
        longest = max((r['travel_time'] for r in tail if r['travel_time']), default=float('nan'))
        return first is not None, (
            f'{"met from cycle " + str(first + 1) if first is not None else "not met"}; '
            f'cycles 21-{len(results)}: max |V_c| {worst:.3f} m/s, max travel '
            f'{longest * 1e3:.2f} ms, {misses} misses')
    share = _soft(results, 0.1)
    need_no_miss = case.startswith('case2')
    met = share >= 0.9 and (misses == 0 or not need_no_miss)
    return met, (f'{"met" if met else "not met"}: {share:.0%} of cycles 21-{len(results)} '
                 f'below 0.1 m/s, {misses} misses')


def _row(r):
    v, tt = r['contact_velocity'], r['travel_time']
    return (f"| {r['cycle']} | {r['event']} | {'yes' if r['landed'] else 'MISS'} | "
            f"{'-' if v is None else f'{v:+.4f}'} | {'-' if tt is None else f'{tt * 1e3:.3f}'} | "
            f"{r['gas_force_peak']:+.0f} | {r.get('ilc', {}).get('reason', '') or ''} |")


def write_case(out, case, settings, results):
    """``<case>_<settings>.md`` (per-cycle table) and ``.png`` (learning curve)."""
    stem = out / f'{case}_{settings}'
    met, text = judge(case, results)
    lines = [f'# {case} ({CASES[case][0]}), ilc_settings:={settings}', '', text, '',
             '| cycle | event | landed | V_c (m/s) | travel (ms) | F_gas (N) | ILC note |',
             '| --- | --- | --- | --- | --- | --- | --- |'] + [_row(r) for r in results]
    stem.with_suffix('.md').write_text('\n'.join(lines) + '\n')
    plot_learning_curve({'cycles': results, 'controller': f'lqr + ILC ({settings})',
                         'model': f'hoffmann2003, {case}'}, stem.with_suffix('.png'))
    return met, text


def main(argv=None):
    """Entry point of the ``learning_cases`` executable."""
    ap = argparse.ArgumentParser(prog='learning_cases', description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='docs/cases', help='folder for tables and plots')
    ap.add_argument('--cases', nargs='*', default=list(CASES), help='subset of the cases')
    ap.add_argument('--cycles', type=int, default=CYCLES)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    domain = int(os.environ.get('ROS_DOMAIN_ID', '0')) or 160
    summary = {}
    for case in a.cases:
        for settings in ('paper', 'best'):
            context = Context()
            rclpy.init(context=context, domain_id=domain)
            try:
                results = learn(context, case, settings, cycles=a.cycles)
            finally:
                rclpy.try_shutdown(context=context)
            summary[case, settings] = write_case(out, case, settings, results)
            print(f'{case} {settings}: {summary[case, settings][1]}', flush=True)
    lines = ['| case | target | `ilc_settings:=paper` | `ilc_settings:=best` |',
             '| --- | --- | --- | --- |']
    for case in a.cases:
        cells = [f'[{summary[case, s][1]}]({case}_{s}.md) ![]({case}_{s}.png)'
                 for s in ('paper', 'best')]
        lines.append(f'| {case} | {CASES[case][0]} | ' + ' | '.join(cells) + ' |')
    (out / 'README.md').write_text('# Learning cases (issue 4), lqr + ILC on hoffmann2003, '
                                   f'{a.cycles} cycles\n\n' + '\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
