"""Studies: many runs of :func:`emv_bringup.run.run` on Dask, from a laptop to
a cluster (``scripts/sweep.sh``).

A study is a grid of run configurations (plain dicts: controller, model,
ILC settings, cycles, gas ramp and sign, noise and seed, plant scales).
Each run executes on a ``dask.distributed`` worker: by default an embedded
:class:`distributed.LocalCluster` of ``workers`` processes, or the cluster
behind a scheduler's address (one started by ``dask scheduler`` /
``dask worker``, dask-jobqueue on SLURM/PBS, dask-kubernetes) with no change
here.  Each result is stored as soon as it arrives under a key of its
configuration (``DIR/runs/KEY.json``): a re-run skips what is done, and an
interrupted study loses nothing finished.  A run that fails is retried once
(Dask's ``retries``; a worker that dies takes its runs to another), then
recorded with its error (``DIR/runs/KEY.error.json``) and tried again by the
next re-run.

Outputs in ``DIR`` (:func:`write_outputs`): ``runs.csv`` (a row per run:
its configuration and figures), ``events.csv`` (a row per event) and the
plots of :mod:`emv_bringup.study_plots`.
"""

import argparse
import csv
import hashlib
import itertools
import json
import statistics
import sys
import time
from pathlib import Path

from emv_bringup.run import RunConfig, run
from emv_ilc.learners import SETTINGS

__all__ = ['SCALES', 'SOFT', 'execute', 'figures', 'grid', 'key', 'load', 'main', 'run_study',
           'write_outputs']

SOFT = 0.1   # m/s: a soft landing
#: plant parameters a study may scale (plant_node's ``<name>_scale``)
SCALES = ('mass', 'damping', 'stiffness', 'resistance', 'inductance')
#: learning iterations per direction judged (from the 21st, as the learning cases)
FIRST_JUDGED = 21
_CONFIG_FIELDS = ('controller', 'model', 'ilc_settings', 'cycles', 'gas_force_step',
                  'gas_force_sign', 'noise', 'seed') + tuple(f'{s}_scale' for s in SCALES)
_FIGURES = ('median_speed', 'soft_share', 'misses', 'recoveries', 'median_travel')


def grid(controllers, models, ilc_settings=('best',), cycles=200, ramps=(0.0,), signs=(1.0,),
         noise=False, seeds=1, scales=None):
    """Every combination, as run configurations.  ``ilc_settings`` may hold
    ``'none'`` (no learning); a controller given as ``NAME@SETTING`` runs with
    that setting only (``clf@none`` beside ``lqr``); ``scales`` maps a name of
    :data:`SCALES` to its values; seeds 0 .. ``seeds`` - 1 (they matter with
    noise)."""
    scales = scales or {}
    pairs = [tuple(c.split('@', 1)) if '@' in c else (c, s)
             for c in controllers for s in ([None] if '@' in c else ilc_settings)]
    wrong = sorted({s for _, s in pairs} - set(SETTINGS) - {'none'})
    if wrong:
        raise ValueError(f"unknown ILC setting(s) {', '.join(wrong)}; allowed: "
                         f"{', '.join(SETTINGS)}, none")
    unknown = set(scales) - set(SCALES)
    if unknown:
        raise ValueError(f"unknown scale(s) {', '.join(sorted(unknown))}; allowed: "
                         f"{', '.join(SCALES)}")
    names = sorted(scales)
    out = []
    for (c, s), m, ramp, sign, seed, *values in itertools.product(
            pairs, models, ramps, signs, range(seeds), *(scales[n] for n in names)):
        cfg = {'controller': c, 'model': m, 'ilc_settings': s, 'cycles': int(cycles),
               'gas_force_step': float(ramp), 'gas_force_sign': float(sign),
               'noise': bool(noise), 'seed': int(seed)}
        cfg.update({f'{n}_scale': 1.0 for n in SCALES})
        cfg.update({f'{n}_scale': float(v) for n, v in zip(names, values)})
        out.append(cfg)
    return out


def key(config):
    """The store's key of a configuration: a hash of its canonical JSON."""
    text = json.dumps({k: config[k] for k in _CONFIG_FIELDS}, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def execute(config):
    """One run (on a worker): ``{'config', 'cycles', 'cpu_s'}``."""
    t0 = time.process_time()
    ilc = config['ilc_settings'] != 'none'
    cycles = run(RunConfig(
        controller=config['controller'], model=config['model'], cycles=config['cycles'],
        ilc=ilc, ilc_settings=config['ilc_settings'] if ilc else 'best',
        gas_force_step=config['gas_force_step'], gas_force_sign=config['gas_force_sign'],
        noise=config['noise'], seed=config['seed'],
        plant={f'{n}_scale': config[f'{n}_scale'] for n in SCALES}))
    return {'config': config, 'cycles': cycles, 'cpu_s': time.process_time() - t0}


def figures(cycles):
    """A run's figures: median |v_c| and median travel of its landings, the
    share below :data:`SOFT` over iterations 21 on of each direction (the
    last half where the run is shorter), misses and recoveries."""
    iterations = len(cycles) // 2
    first = FIRST_JUDGED if iterations >= 2 * FIRST_JUDGED else iterations // 2 + 1
    judged = [c for c in cycles if c['cycle'] // 2 + 1 >= first]
    speeds = [abs(c['contact_velocity']) for c in cycles
              if c['landed'] and c['contact_velocity'] is not None]
    travels = [c['travel_time'] for c in cycles if c['landed'] and c['travel_time'] is not None]
    soft = [c['landed'] and c['contact_velocity'] is not None and abs(c['contact_velocity']) < SOFT
            for c in judged]
    return {'median_speed': statistics.median(speeds) if speeds else None,
            'soft_share': sum(soft) / len(soft) if soft else None,
            'misses': sum(not c['landed'] for c in cycles),
            'recoveries': sum(bool(c['recovered']) for c in cycles),
            'median_travel': statistics.median(travels) if travels else None}


def _store(out):
    folder = Path(out) / 'runs'
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def run_study(configs, out, workers=2, scheduler=None, progress=None, retries=1):
    """Run every configuration not yet stored under ``out``; returns
    ``(done, failed)`` counts of this call.  ``progress(line)`` gets a line
    per finished run."""
    from distributed import Client, LocalCluster, as_completed
    store = _store(out)
    todo = {key(c): c for c in configs if not (store / f'{key(c)}.json').exists()}
    progress = progress or (lambda line: print(line, file=sys.stderr, flush=True))
    progress(f'study: {len(configs)} runs, {len(configs) - len(todo)} already done, '
             f'{len(todo)} to run on '
             f"{scheduler or f'a local cluster of {workers} worker processes'}")
    if not todo:
        return 0, 0
    cluster = None if scheduler else LocalCluster(n_workers=workers, threads_per_worker=1,
                                                  processes=True, dashboard_address=None)
    done = failed = 0
    t0 = time.monotonic()
    try:
        with Client(scheduler or cluster) as client:
            futures = client.map(execute, list(todo.values()), key=[f'run-{k}' for k in todo],
                                 retries=retries, pure=False)
            for future in as_completed(futures):
                k = future.key[len('run-'):]
                if future.status == 'finished':
                    result = future.result()
                    (store / f'{k}.json').write_text(json.dumps(result))
                    (store / f'{k}.error.json').unlink(missing_ok=True)
                    done += 1
                    what = f"done in {result['cpu_s']:.1f} s CPU"
                else:
                    err = future.exception()
                    (store / f'{k}.error.json').write_text(json.dumps(
                        {'config': todo[k], 'error': f'{type(err).__name__}: {err}'}))
                    failed += 1
                    what = f'FAILED: {type(err).__name__}: {err}'
                c = todo[k]
                progress(f"study: {done + failed}/{len(todo)} ({time.monotonic() - t0:.0f} s) "
                         f"{c['controller']} {c['model']} {c['ilc_settings']} seed {c['seed']}: "
                         f'{what}')
    finally:
        if cluster is not None:
            cluster.close()
    return done, failed


def load(configs, out):
    """``[(config, result or None, error or None)]`` of ``configs`` from the store."""
    store = _store(out)
    rows = []
    for c in configs:
        ok, bad = store / f'{key(c)}.json', store / f'{key(c)}.error.json'
        result = json.loads(ok.read_text()) if ok.exists() else None
        error = json.loads(bad.read_text())['error'] if bad.exists() and not result else None
        rows.append((c, result, error))
    return rows


def write_outputs(configs, out):
    """``runs.csv``, ``events.csv`` and the plots of the stored results."""
    from emv_bringup.study_plots import plot_study
    out = Path(out)
    rows = load(configs, out)
    with open(out / 'runs.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(('key',) + _CONFIG_FIELDS + _FIGURES + ('cpu_s', 'error'))
        for c, result, error in rows:
            fig = figures(result['cycles']) if result else {}
            w.writerow((key(c),) + tuple(c[k] for k in _CONFIG_FIELDS)
                       + tuple(fig.get(k) for k in _FIGURES)
                       + (result and result['cpu_s'], error or ('' if result else 'not run')))
    fields = None
    with open(out / 'events.csv', 'w', newline='') as f:
        w = csv.writer(f)
        for c, result, _ in rows:
            for cycle in result['cycles'] if result else ():
                if fields is None:   # the scalar fields (not the learner's details)
                    fields = [k for k, v in cycle.items() if not isinstance(v, (dict, list))]
                    w.writerow(['key'] + list(_CONFIG_FIELDS) + fields)
                w.writerow([key(c)] + [c[k] for k in _CONFIG_FIELDS]
                           + [cycle.get(k) for k in fields])
    plot_study([(c, r) for c, r, _ in rows if r], out)
    return rows


def _scale(text):
    """``NAME=LO:HI:STEPS`` -> ``(name, values)``."""
    try:
        name, spec = text.split('=')
        lo, hi, steps = spec.split(':')
        lo, hi, steps = float(lo), float(hi), int(steps)
        if name not in SCALES or steps < 1 or not 0.1 <= lo <= hi <= 10.0:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected NAME=LO:HI:STEPS, NAME one of {', '.join(SCALES)}, "
            '0.1 <= LO <= HI <= 10, STEPS >= 1') from None
    values = [lo] if steps == 1 else [lo + (hi - lo) * k / (steps - 1) for k in range(steps)]
    return name, [round(v, 12) for v in values]


def _list(text):
    return [x for x in text.split(',') if x]


def main(argv=None):
    """Entry point of the ``study`` executable (``scripts/sweep.sh``)."""
    ap = argparse.ArgumentParser(prog='sweep', description=__doc__.split('\n')[0])
    ap.add_argument('--controllers', type=_list, default=['lqr'],
                    help='comma-separated; NAME@SETTING runs that ILC setting only')
    ap.add_argument('--models', type=_list, default=['hoffmann2003'], help='comma-separated')
    ap.add_argument('--ilc-settings', type=_list, default=['best'],
                    help="comma-separated: best, paper, svd, none (no learning)")
    ap.add_argument('--cycles', type=int, default=200, help='cycles (events) per run')
    ap.add_argument('--gas-force-ramp', type=float, action='append',
                    help='N of gas-force peak added every 10 openings (repeatable: swept)')
    ap.add_argument('--gas-force-sign', choices=('+', '-', 'both'), default='+')
    ap.add_argument('--noise', choices=('on', 'off'), default='off')
    ap.add_argument('--seeds', type=int, default=1, help='noise seeds 0..N-1')
    ap.add_argument('--scale', type=_scale, action='append', default=[],
                    help='NAME=LO:HI:STEPS, a plant parameter scale swept (repeatable)')
    ap.add_argument('--workers', type=int, default=2, help='local worker processes')
    ap.add_argument('--scheduler', help='address of an existing Dask scheduler')
    ap.add_argument('--out', required=True, help='output folder (re-runs resume)')
    a = ap.parse_args(argv)
    if a.cycles < 2 or a.seeds < 1 or a.workers < 1:
        ap.error('--cycles >= 2, --seeds >= 1 and --workers >= 1')
    signs = {'+': [1.0], '-': [-1.0], 'both': [1.0, -1.0]}[a.gas_force_sign]
    try:
        configs = grid(a.controllers, a.models, a.ilc_settings, a.cycles,
                       a.gas_force_ramp or [0.0], signs, a.noise == 'on', a.seeds,
                       dict(a.scale))
        done, failed = run_study(configs, a.out, a.workers, a.scheduler)
    except (ValueError, OSError) as err:
        print(f'sweep: {err}', file=sys.stderr)
        return 2
    write_outputs(configs, a.out)
    print(f'sweep: {done} runs done, {failed} failed now; {len(configs)} in the study; wrote '
          f'{a.out}/runs.csv, events.csv and plots')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
