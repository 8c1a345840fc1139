"""``learning_cases [--out docs/cases]``: the soft-landing cases, both ILC settings.

Each case runs plant, controller and ILC supervisor through the wire in one
process (lock-step: the same figures as separate processes, since lock-step
does not depend on the machine), 200 cycles (100 learning iterations per
direction), once with ``ilc_settings:=paper`` and once with ``best``.
Writes per case and setting a per-cycle table (``<case>_<settings>.md``) and
a learning curve (``<case>_<settings>.png``), and ``README.md`` with the
side-by-side table of the targets.  ``tests/test_learning_cases.py`` judges
the same configurations (through :func:`emv_bringup.run.run`, tested equal
to the node graph's run event by event).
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
from emv_bringup.run import RunConfig, node_parameters
from emv_common import domains
from emv_controller.base import hold_voltage
from emv_controller.controller_node import ControllerNode
from emv_ilc.ilc_supervisor_node import SupervisorNode
from emv_plant.models import make_model
from emv_plant.plant_node import PlantNode

__all__ = ['CASES', 'config', 'judge', 'learn', 'main']

CYCLES = 200
_RAMP = {'gas_force_step': 2.0}
#: the posflux runs start, like every later event, from a seat held at the
#: hold voltage (the configuration's default is the papers' release at zero flux)
_HELD = {'initial_hold_voltage': round(hold_voltage(make_model('peterson2006')), 4)}
#: case -> (what it is, RunConfig options, target: (share soft, from iteration,
#: no misses, travel limit or None, all soft from iteration 20 below v))
CASES = {
    'case1': ('no gas force, no sensor noise', {}, (1.0, 21, False, 4.5e-3, 0.05)),
    'case2+': ('gas-force ramp 2 N / 10 openings to 20 N, opposing the opening',
               dict(_RAMP, gas_force_sign=1.0), (0.9, 21, True, None, None)),
    'case2-': ('gas-force ramp 2 N / 10 openings to 20 N, aiding the opening',
               dict(_RAMP, gas_force_sign=-1.0), (0.9, 21, True, None, None)),
    'case3': ('seed 000 sensor noise', {'noise': True}, (0.9, 21, False, None, None)),
    'case4': ('seed 000 sensor noise and the gas-force ramp, opposing',
              dict(_RAMP, gas_force_sign=1.0, noise=True), (0.8, 21, False, None, None)),
    'case5': ('posflux on peterson2006 from a held seat', {
        'controller': 'posflux', 'model': 'peterson2006', 'plant': _HELD},
        (0.9, 21, False, 4.5e-3, None)),
}
#: the plant's deviations from the design model, under seed 000's noise: name ->
#: (what it is, plant parameters); the warm-up's rate spreads +10 % over the
#: plant time a 200-cycle run takes (lqr on hoffmann2003: 2.26 s, posflux on
#: peterson2006: 3.9 s, measured)
DEVIATIONS = {
    'rig': ("seed 000's rig: mass x1.1, damping x2", {'mass_scale': 1.1, 'damping_scale': 2.0}),
    'hot': ('hot coil: resistance x1.05', {'resistance_scale': 1.05}),
    'cold': ('cold coil: resistance x0.95', {'resistance_scale': 0.95}),
    'magnetic': ('magnetic spread: inductance x1.02, stiffness x1.05',
                 {'inductance_scale': 1.02, 'stiffness_scale': 1.05}),
    'warmup': ('warm-up: resistance +10 % over the run', {}),
}
_WARMUP_S = {'lqr': 2.26, 'posflux': 3.9}
for _loop, _model in (('lqr', 'hoffmann2003'), ('posflux', 'peterson2006')):
    for _name, (_what, _plant) in DEVIATIONS.items():
        _plant = dict(_plant) or {'resistance_drift': 10.0 / _WARMUP_S[_loop]}
        if _loop == 'posflux':
            _plant.update(_HELD)
        CASES[f'{_name}-{_loop}'] = (f'{_what}; {_loop} on {_model}, noise', {
            'controller': _loop, 'model': _model, 'noise': True, 'plant': _plant},
            (0.9, 21, False, 4.5e-3, None))


def config(case, settings='best', cycles=CYCLES):
    """The :class:`~emv_bringup.run.RunConfig` of ``case``."""
    return RunConfig(cycles=cycles, ilc_settings=settings, **CASES[case][1])


def learn(context, case, settings='best', cycles=CYCLES):
    """Run ``case`` through the three nodes in ``context``; the supervisor's results."""
    p = node_parameters(config(case, settings, cycles))

    def over(node):
        return [Parameter(k, value=v) for k, v in p[node].items()]
    nodes = (PlantNode(context=context, parameter_overrides=over('plant_node')),
             ControllerNode(context=context, parameter_overrides=over('controller_node')),
             SupervisorNode(context=context, parameter_overrides=over('ilc_supervisor')))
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


def _iterations(results, event, first):
    """One direction's cycles from learning iteration ``first`` (counted from 1) to 100."""
    return [r for r in results if r['event'] == event][first - 1:100]


def _soft(r, v_max=0.1):
    return r['landed'] and r['contact_velocity'] is not None and abs(r['contact_velocity']) < v_max


def _median(values):
    """The median (upper, of an even count) of ``values``, NaN of none."""
    vs = sorted(values)
    return vs[len(vs) // 2] if vs else float('nan')


def judge(case, results):
    """``(met, text)``: the issue's target for ``case`` against ``results``, each
    direction on its own."""
    share, first, no_miss, travel, v_all = CASES[case][2]
    texts, met = [], True
    for event in ('open', 'close'):
        its = _iterations(results, event, first)
        soft = [r for r in its if _soft(r) and (travel is None or (
            r['travel_time'] is not None and r['travel_time'] <= travel))]
        misses = [r for r in results if r['event'] == event and not r['landed']]
        unrecovered = [r for r in misses if not r.get('recovered')]
        ok = len(soft) >= share * len(its) and not (no_miss and misses) and not unrecovered
        if v_all is not None:
            ok = ok and all(_soft(r, v_all) for r in _iterations(results, event, 20))
        median = _median(abs(r['contact_velocity']) for r in its
                         if r['contact_velocity'] is not None)
        travel_ms = 1e3 * _median(r['travel_time'] for r in its if r['travel_time'] is not None)
        texts.append(f"{event} {len(soft)}/{len(its)} soft{' on time' if travel else ''}, "
                     f'median abs V_c {median:.3f} m/s, travel {travel_ms:.2f} ms, '
                     f'{len(misses)} misses ({len(misses) - len(unrecovered)} recovered)')
        met = met and ok
    return met, f"{'met' if met else 'not met'}: " + '; '.join(texts)


def _row(r):
    v, tt = r['contact_velocity'], r['travel_time']
    note = (r.get('ilc', {}).get('reason', '') or '') + (' recovered' if r.get('recovered') else '')
    return (f"| {r['cycle']} | {r['event']} | {'yes' if r['landed'] else 'MISS'} | "
            f"{'-' if v is None else f'{v:+.4f}'} | {'-' if tt is None else f'{tt * 1e3:.3f}'} | "
            f"{r['gas_force_peak']:+.0f} | {note.strip()} |")


def _settings(case):
    """The soft-landing cases run with both settings, a plant deviation with best."""
    return ('paper', 'best') if case.startswith('case') else ('best',)


def write_case(out, case, settings, results):
    """``<case>_<settings>.md`` (per-cycle table) and ``.png`` (learning curve)."""
    stem = out / f'{case}_{settings}'
    met, text = judge(case, results)
    opts = CASES[case][1]
    lines = [f'# {case} ({CASES[case][0]}), ilc_settings:={settings}', '', text, '',
             '| cycle | event | landed | V_c (m/s) | travel (ms) | F_gas (N) | ILC note |',
             '| --- | --- | --- | --- | --- | --- | --- |'] + [_row(r) for r in results]
    stem.with_suffix('.md').write_text('\n'.join(lines) + '\n')
    plot_learning_curve({'cycles': results,
                         'controller': f"{opts.get('controller', 'lqr')} + ILC ({settings})",
                         'model': f"{opts.get('model', 'hoffmann2003')}, {case}"},
                        stem.with_suffix('.png'))
    return met, text


def main(argv=None):
    """Entry point of the ``learning_cases`` executable."""
    ap = argparse.ArgumentParser(prog='learning_cases', description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='docs/cases', help='folder for tables and plots')
    ap.add_argument('--cases', nargs='*', default=list(CASES),
                    help='subset of the cases (a plant deviation runs with best only)')
    ap.add_argument('--cycles', type=int, default=CYCLES)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for case in a.cases:
        for settings in _settings(case):
            domain = int(os.environ.get('ROS_DOMAIN_ID', '0')) or domains.claim()
            context = Context()
            rclpy.init(context=context, domain_id=domain)
            try:
                results = learn(context, case, settings, cycles=a.cycles)
            except ValueError as err:       # no design of this setting for the loop
                results = None
                summary[case, settings] = (False, f'no design: {err}')
            finally:
                rclpy.try_shutdown(context=context)
            if results is not None:
                summary[case, settings] = write_case(out, case, settings, results)
            print(f'{case} {settings}: {summary[case, settings][1]}', flush=True)
    lines = ['| case | what | `ilc_settings:=paper` | `ilc_settings:=best` |',
             '| --- | --- | --- | --- |']
    for case in a.cases:
        cells = [('-' if (case, s) not in summary else
                  f'[{summary[case, s][1]}]({case}_{s}.md) ![]({case}_{s}.png)'
                  if (out / f'{case}_{s}.md').exists() else summary[case, s][1])
                 for s in ('paper', 'best')]
        lines.append(f'| {case} | {CASES[case][0]} | ' + ' | '.join(cells) + ' |')
    (out / 'README.md').write_text('# Learning cases, through the node graph, '
                                   f'{a.cycles} cycles ({a.cycles // 2} iterations per '
                                   'direction)\n\n' + '\n'.join(lines) + '\n')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
