"""``scorecard``: how a controller core does on the bench's standard scenarios.

In-process, no ROS graph (:func:`emv_bringup.run.run` and
:func:`emv_controller.survey.compare`), for any registered core or
``package.module:Class`` (docs/writing_a_controller.md), on every model it
can design itself for:

* ``release``: one event per direction from a release at zero flux (the
  papers' idealisation), ``held``: from a seat held at the holding flux (as
  every event on the bench starts); the tables of docs/controllers.md;
* the inner loop alone (no learning, unless ``--ilc``) over ``--cycles``
  cycles from a held seat: ``nominal``; ``noise`` (seed 000's sensor noise);
  ``gas+`` / ``gas-`` (a gas-force ramp of 2 N per opening up to 20 N,
  opposing / aiding the opening); ``rig`` (a plant off its design: mass
  x1.2, damping x2, coil resistance x1.1, seed 000's experimental finding and
  a warm coil; the core still designs on the nominal model).

Prints Markdown tables; ``--out DIR`` also writes ``scorecard.md``,
``scorecard.json`` and ``scorecard.png`` (every landing's |v_c| per scenario).
"""

import argparse
import json
import statistics
import sys
from pathlib import Path

from emv_bringup.plots import plot_scorecard
from emv_bringup.run import RunConfig, run
from emv_controller.registry import builtins, find_core, make_controller
from emv_controller.survey import compare, markdown
from emv_plant.models import MODELS, make_model

__all__ = ['RUNS', 'SOFT', 'TABLES', 'main', 'run_scenarios', 'score']

SOFT = 0.1   # m/s: a soft landing (seed 000's target)
#: single-event tables -> compare() options and whether cores that cannot be
#: designed for a model get a row; opening rows only (the bench mirrors
#: closing onto opening, so without gas force a closing is the same event)
TABLES = {'release': ({'held': False, 'samples': 150}, True),
          'held': ({'held': True, 'samples': 200}, False)}
#: scenario -> RunConfig options on top of (controller, model, cycles, ilc)
RUNS = {
    'nominal': {},
    'noise': {'noise': True},
    'gas+': {'gas_force_step': 2.0, 'gas_force_sign': 1.0, 'supervisor': {'gas_force_every': 1}},
    'gas-': {'gas_force_step': 2.0, 'gas_force_sign': -1.0,
             'supervisor': {'gas_force_every': 1}},
    'rig': {'plant': {'mass_scale': 1.2, 'damping_scale': 2.0, 'resistance_scale': 1.1}},
}


def score(cycles):
    """Figures of one run's per-cycle metrics: events, soft landings, misses,
    median and max |v_c|, median travel, max peak voltage, median coil
    energy (None where nothing landed), and every landing's |v_c|."""
    hits = [c for c in cycles if c['landed'] and c['contact_velocity'] is not None]
    speeds = [abs(c['contact_velocity']) for c in hits]
    travels = [c['travel_time'] for c in hits if c['travel_time'] is not None]

    def median(xs):
        return statistics.median(xs) if xs else None
    return {'events': len(cycles), 'soft': sum(v < SOFT for v in speeds),
            'misses': sum(not c['landed'] for c in cycles),
            'median_speed': median(speeds), 'max_speed': max(speeds, default=None),
            'median_travel': median(travels),
            'peak_voltage': max((c['peak_voltage'] for c in cycles), default=None),
            'median_energy': median([c['coil_energy'] for c in cycles]), 'speeds': speeds}


def designable(controller, models):
    """``{model: None or the design error}`` of ``controller`` on ``models``."""
    out = {}
    for name in models:
        model = make_model(name)
        try:
            make_controller(controller, model, 1.0e-4, model.default_supply)
            out[name] = None
        except (ValueError, ArithmeticError, NotImplementedError) as err:
            out[name] = str(err)
    return out


def run_scenarios(controller, model, cycles, ilc, scenarios=tuple(RUNS), progress=None):
    """``{scenario: score}`` of the run-based scenarios."""
    out = {}
    for name in scenarios:
        options = dict(RUNS[name])
        cfg = RunConfig(controller=controller, model=model, cycles=cycles, ilc=ilc,
                        ilc_settings='best', **options)
        out[name] = score(run(cfg))
        if progress:
            progress(f'{controller} on {model}: {name} done')
    return out


def runs_markdown(rows):
    """``[(controller, model, scenario, score), ...]`` as a Markdown table."""
    def fmt(x, spec, scale=1.0):
        return '-' if x is None else f'{x * scale:{spec}}'
    out = ['| controller | model | scenario | events | soft (< 0.1 m/s) | misses | abs(v_c) '
           'median / max (m/s) | travel median (ms) | peak (V) | coil energy median (J) |',
           '|' + ' --- |' * 10]
    for c, m, s, f in rows:
        out.append(f"| {c} | {m} | {s} | {f['events']} | {f['soft']} | {f['misses']} | "
                   f"{fmt(f['median_speed'], '.4f')} / {fmt(f['max_speed'], '.4f')} | "
                   f"{fmt(f['median_travel'], '.3f', 1e3)} | {fmt(f['peak_voltage'], '.1f')} | "
                   f"{fmt(f['median_energy'], '.3f')} |")
    return '\n'.join(out)


def main(argv=None):
    """Entry point of the ``scorecard`` executable."""
    ap = argparse.ArgumentParser(prog='scorecard', description=__doc__.split('\n')[0])
    ap.add_argument('--controller', required=True,
                    help="comma-separated names or package.module:Class; 'builtins' = the five")
    ap.add_argument('--models', help=f"comma-separated (default all: {', '.join(sorted(MODELS))})")
    ap.add_argument('--cycles', type=int, default=20, help='cycles per run scenario (default 20)')
    ap.add_argument('--ilc', action='store_true', help='learning on (the energy loop, best)')
    ap.add_argument('--scenarios', default=','.join((*TABLES, *RUNS)),
                    help='comma-separated subset (default all)')
    ap.add_argument('--out', help='also write scorecard.md and scorecard.json here')
    a = ap.parse_args(argv)
    controllers = builtins() if a.controller == 'builtins' else a.controller.split(',')
    models = a.models.split(',') if a.models else sorted(MODELS)
    scenarios = a.scenarios.split(',')
    unknown = set(scenarios) - {*TABLES, *RUNS}
    if unknown or a.cycles < 2:
        ap.error(f"unknown scenario(s) {', '.join(sorted(unknown))}" if unknown else
                 '--cycles must be at least 2')
    try:
        for c in controllers:
            find_core(c)
        design = {c: designable(c, models) for c in controllers}
    except ValueError as err:   # an unknown or broken core: one line naming it
        print(f'scorecard: {err}', file=sys.stderr)
        return 2
    sections, data = [], {'controllers': controllers, 'models': models, 'cycles': a.cycles,
                          'ilc': a.ilc}
    for name, (options, designs) in TABLES.items():
        if name in scenarios:
            rows = [r for r in compare(controllers, models, **options)
                    if r[2] == 'open' or (designs and r[2] == '-')]
            sections.append(f'## {name}\n\n{markdown(rows)}')
            data[name] = rows
    runs = [s for s in scenarios if s in RUNS]
    if runs:
        run_rows = [(c, m, s, f) for c in controllers for m in models if design[c][m] is None
                for s, f in run_scenarios(c, m, a.cycles, a.ilc, runs,
                                          lambda line: print(line, file=sys.stderr)).items()]
        sections.append(f"## runs ({a.cycles} cycles, {'ILC' if a.ilc else 'no learning'})"
                        f'\n\n{runs_markdown(run_rows)}')
        data['runs'] = [dict(controller=c, model=m, scenario=s, **f) for c, m, s, f in run_rows]
    text = '\n\n'.join(sections)
    print(text)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / 'scorecard.md').write_text(text + '\n')
        (out / 'scorecard.json').write_text(json.dumps(data, indent=1) + '\n')
        if runs:
            plot_scorecard(run_rows, SOFT, out / 'scorecard.png')
    return 0


if __name__ == '__main__':
    sys.exit(main())
