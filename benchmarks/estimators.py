"""Estimation error near the seat and per-update cost of every state estimator.

For each model a controller lands on (hoffmann2003 with ``lqr`` and
``posflux``, peterson2006 with ``posflux``, chung2007 with ``flatness``), one
opening event from a held seat through
``emv_controller.closed_loop.simulate_event`` (emv_plant Simulator +
Sensors, seeded noise), and the estimators replayed on the samples the
controller saw and the voltages it applied (not in the loop, so the
controller behaves as without them; ``emv_controller.estimator_replay``).
Three trajectories:

* ``exact``: the nominal event with exact sensors (noise off);
* ``nominal+noise``: the same event's samples with the sensors' noise added
  (the figure that does not depend on how the controller copes with noise);
* ``closed loop``: the controller itself on noisy sensors (today's
  controllers land hard or bounce there).

Scores: RMS position and velocity error against the simulator's truth over
the samples whose true position is within 0.3 mm of the lower seat, in flight
and seated (``window``) and in flight only, pooled over the seeds.  ``own`` is
the controller's own observer (its ``y_hat``, ``v_hat`` signals).  Extra rows:
no flux sensor, an unknown gas force, and a plant whose coil resistance is 5 %
above the model's, with and without the augmented resistance state.  Then the
plants that differ from the design model (the scenarios of
``emv_bringup.learning_cases.DEVIATIONS``; the warm-up as its end, the coil
resistance 10 % up) beside the nominal plant, closed loop under noise, for
``lqr`` on hoffmann2003 and ``posflux`` on peterson2006 (target: 20 um and
0.03 m/s), with the voltages corrected for the coils' resistances as one hold
of each measured them (``R corrected``, what the event runner does) and
without.  Then the per-update cost (correct + predict) beside the plant's
step in the same run, and the numpy cost of the same EKF matrix operations
(what filterpy's ExtendedKalmanFilter does per step).

Run: ``scripts/with_env.sh python benchmarks/estimators.py [--seeds N]``
(about three minutes).  Prints markdown.
"""

import argparse
import math
import statistics
import time

import numpy as np

from emv_bringup.learning_cases import DEVIATIONS
from emv_controller.closed_loop import held_resistances
from emv_controller.estimator_replay import add_noise, record_event, replay, score
from emv_controller.estimators import make_estimator
from emv_controller.registry import AUTO, OWN_OBSERVER, make_controller
from emv_plant.models import make_model
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

T = 1.0e-4
SAMPLES = 250      # 25 ms: every controller lands within it from a held seat
SETTLE = 20        # samples recorded after the first impact (2 ms seated)
WINDOW = 0.3e-3
TARGET_Y, TARGET_V = 10.0e-6, 0.02
CASES = (('hoffmann2003', 'lqr'), ('hoffmann2003', 'posflux'), ('peterson2006', 'posflux'),
         ('chung2007', 'flatness'))
#: label -> (estimator name, options); None: the controller's own observer
MAIN = {'kalman': ('kalman', {}), 'ekf': ('ekf', {}), 'own': None}
NO_FORCE = {'ekf': ('ekf', {}), 'ekf, no force state': ('ekf', {'augment': ()})}
RESISTANCE = {'kalman': ('kalman', {}), 'ekf': ('ekf', {}),
              'ekf + resistance': ('ekf', {'augment': ('force', 'resistance')})}
#: the plants that differ from the design: label -> model scale factors (the
#: learning cases' plant parameters; the warm-up's drift as the resistance it ends at)
PLANTS = {'nominal': {}}
PLANTS.update({
    name: {key[:-len('_scale')]: value for key, value in plant.items()} or {'resistance': 1.1}
    for name, (_, plant) in DEVIATIONS.items()})
DEVIATION_CASES = (('hoffmann2003', 'lqr'), ('peterson2006', 'posflux'))
#: the controllers as the controller node builds them (estimator:=auto: lqr on
#: the EKF, posflux on its own observer); 'in the loop': the estimate it landed with
IN_LOOP = {'ekf': ('ekf', {}), 'ekf + resistance': RESISTANCE['ekf + resistance'],
           'in the loop': None}
TARGET_Y_DEVIATION, TARGET_V_DEVIATION = 20.0e-6, 0.03


def trajectories(core, model, plant, seeds, flux, gas, closed_loop_only=False,
                 corrected=False):
    """``{label: [recording, ...]}`` of one case; ``corrected``: the closed loop
    with the voltages corrected for the coils' resistances as one hold of each
    measured them (the event runner's default)."""
    loop = [record_event(core, plant, samples=SAMPLES, settle=SETTLE, gas_force_peak=gas,
                         noise=True, seed=seed, flux=flux,
                         resistances=held_resistances(model, plant, T, seed)
                         if corrected else None) for seed in seeds]
    if closed_loop_only:
        return {'closed loop': loop}
    exact = record_event(core, plant, samples=SAMPLES, settle=SETTLE, gas_force_peak=gas)
    noisy = [add_noise(exact, Sensors(model, True, seed, flux=flux)) for seed in seeds]
    return {'exact': [exact], 'nominal+noise': noisy, 'closed loop': loop}


def pooled(scores):
    """Scores of several seeds pooled sample-weighted; worst seed's window RMS."""
    def pool(rms, n):
        total = sum(getattr(s, n) for s in scores)
        if not total:
            return math.nan
        return math.sqrt(sum(getattr(s, rms) ** 2 * getattr(s, n) for s in scores
                             if getattr(s, n)) / total)
    worst = max(scores, key=lambda s: s.y_rms if s.samples else -1.0)
    return {'y': pool('y_rms', 'samples'), 'v': pool('v_rms', 'samples'),
            'y_flight': pool('y_rms_flight', 'flight_samples'),
            'v_flight': pool('v_rms_flight', 'flight_samples'),
            'n': sum(s.samples for s in scores), 'n_flight': sum(s.flight_samples for s in scores),
            'worst': (worst.y_rms, max(s.v_rms for s in scores if s.samples))
            if any(s.samples for s in scores) else (math.nan, math.nan)}


def run_case(model_name, controller, seeds, estimators, flux='measured', gas=0.0,
             scales=None, costs=None, closed_loop_only=False, estimator=OWN_OBSERVER,
             corrected=False):
    """Rows of one case: one per trajectory and estimator; ``scales``: the
    plant's scale factors (``ActuatorModel.scaled``), the design stays nominal;
    ``estimator``: the one the controller runs on (make_controller's);
    ``corrected``: see :func:`trajectories`."""
    model = make_model(model_name)
    plant = model.scaled(**(scales or {}))
    core = make_controller(controller, model, T, model.default_supply, estimator=estimator)
    sensors = Sensors(model, flux=flux)
    built = {label: make_estimator(spec[0], model, T, sensors, **spec[1])
             for label, spec in estimators.items() if spec}
    rows = []
    for trajectory, recordings in trajectories(core, model, plant, seeds, flux, gas,
                                               closed_loop_only, corrected).items():
        for label, spec in estimators.items():
            if spec is None:
                if trajectory == 'nominal+noise':
                    continue      # the controller never saw these samples
                scores = [score([(r['y_hat'], r['v_hat']) for r in rec.result.trace], rec,
                                model.y_seat, WINDOW) for rec in recordings]
            else:
                scores = []
                for rec in recordings:
                    estimates, times = replay(built[label], rec)
                    scores.append(score(estimates, rec, model.y_seat, WINDOW, times))
                    if costs is not None:
                        costs.setdefault((spec[0], model_name), []).extend(times)
            landed = [rec.result.contact for rec in recordings]
            v_c = [abs(c.v) for c in landed if c is not None]
            rows.append({'model': model_name, 'controller': controller, 'flux': flux,
                         'plant': _plant_label(scales or {}, gas)
                         + (', R corrected' if corrected else ''), 'trajectory': trajectory,
                         'estimator': label, 'impact': max(v_c) if v_c else math.nan,
                         'misses': landed.count(None), **pooled(scores)})
    return rows


def _plant_label(scales, gas):
    parts = [f'{name} x{value:g}' for name, value in scales.items()]
    if gas:
        parts.append(f'gas {gas:+g} N')
    return ', '.join(parts) or 'nominal'


def plant_step_cost(model_name, events=5):
    """Simulator.step times (s) along a nominal posflux / flatness event's voltages."""
    model = make_model(model_name)
    controller = 'flatness' if model_name == 'chung2007' else 'posflux'
    rec = record_event(make_controller(controller, model, T, model.default_supply), model,
                       samples=SAMPLES, settle=SETTLE)
    times = []
    for _ in range(events):
        sim = Simulator(model, T, initial_hold_voltage=0.0)
        sim.state = list(rec.initial_state)
        for u_l, u_u in rec.voltages:
            t0 = time.perf_counter()
            sim.step(u_l, u_u)
            times.append(time.perf_counter() - t0)
    return times


def numpy_ekf_cost(n=5, m=5, repeats=2000):
    """Seconds per EKF cycle (predict + update) of the same matrix operations
    in numpy on an n-state, m-measurement filter: the floor of filterpy's
    ExtendedKalmanFilter.predict / update, which do these on numpy arrays."""
    rng = np.random.default_rng(0)
    f, q = np.eye(n) + 1e-3 * rng.standard_normal((n, n)), 1e-6 * np.eye(n)
    h, r = rng.standard_normal((m, n)), np.eye(m)
    x, p, z = np.zeros(n), np.eye(n), np.zeros(m)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        x = f @ x
        p = f @ p @ f.T + q
        s = h @ p @ h.T + r
        k = p @ h.T @ np.linalg.inv(s)
        x = x + k @ (z - h @ x)
        i_kh = np.eye(n) - k @ h
        p = i_kh @ p @ i_kh.T + k @ r @ k.T
        times.append(time.perf_counter() - t0)
    return times


def _f(x, scale=1.0, digits=2):
    return '-' if not math.isfinite(x) else f'{x * scale:.{digits}f}'


def print_table(rows, target=(TARGET_Y, TARGET_V)):
    print('| model | controller | plant | flux | trajectory | estimator | y RMS window (um) '
          '| v RMS window (m/s) | y RMS flight (um) | v RMS flight (m/s) | samples window / '
          'flight | worst seed y (um) / v (m/s) | impact max (m/s), misses |')
    print('| --- ' * 13 + '|')
    for r in rows:
        met = r['y'] <= target[0] and r['v'] <= target[1]
        y, v = _f(r['y'], 1e6), _f(r['v'], 1.0, 4)
        if not met:
            y, v = f'**{y}**', f'**{v}**'
        print(f"| {r['model']} | {r['controller']} | {r['plant']} | {r['flux']} "
              f"| {r['trajectory']} | {r['estimator']} | {y} | {v} | {_f(r['y_flight'], 1e6)} "
              f"| {_f(r['v_flight'], 1.0, 4)} | {r['n']} / {r['n_flight']} "
              f"| {_f(r['worst'][0], 1e6)} / {_f(r['worst'][1], 1.0, 4)} "
              f"| {_f(r['impact'], 1.0, 3)}, {r['misses']} |")


def print_costs(costs, seeds):
    q = statistics.quantiles
    print('\n| estimator | model | update p50 (us) | p99 (us) | plant step p50 / p99 (us), '
          'same run |')
    print('| --- | --- | --- | --- | --- |')
    plant = {}
    for (name, model), times in sorted(costs.items()):
        if model not in plant:
            plant[model] = q(plant_step_cost(model), n=100)
        c, p = q(times, n=100), plant[model]
        print(f'| {name} | {model} | {c[49] * 1e6:.1f} | {c[98] * 1e6:.1f} '
              f'| {p[49] * 1e6:.1f} / {p[98] * 1e6:.1f} |')
    c = q(numpy_ekf_cost(), n=100)
    print(f'| numpy EKF matrix operations (filterpy\'s floor), 5 states, 5 readings | - '
          f'| {c[49] * 1e6:.1f} | {c[98] * 1e6:.1f} | |')


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--seeds', type=int, default=5, help='noisy runs per trajectory')
    args = parser.parse_args()
    seeds = range(1, args.seeds + 1)
    costs, rows = {}, []
    t0 = time.perf_counter()
    for model, controller in CASES:
        rows += run_case(model, controller, seeds, MAIN, costs=costs)
    for model, controller in CASES[1:]:
        rows += run_case(model, controller, seeds, MAIN, flux='none')
    for model, controller in CASES[1:3]:
        rows += run_case(model, controller, seeds, NO_FORCE, gas=20.0)
        for flux in ('measured', 'none'):
            rows += run_case(model, controller, seeds, RESISTANCE, flux=flux,
                             scales={'resistance': 1.05})
    deviations = [row for model, controller in DEVIATION_CASES for scales in PLANTS.values()
                  for corrected in (True, False)
                  for row in run_case(model, controller, seeds, IN_LOOP, scales=scales,
                                      closed_loop_only=True, estimator=AUTO,
                                      corrected=corrected)]
    print(f'{args.seeds} seeds, opening events from a held seat, {T * 1e3:g} ms samples, '
          f'window {WINDOW * 1e3:g} mm of the lower seat; bold: misses the target '
          f'(y <= {TARGET_Y * 1e6:g} um, v <= {TARGET_V:g} m/s in the window)\n')
    print_table(rows)
    print('\nPlants that differ from the design model (' + '; '.join(
        f'{label}: {_plant_label(scales, 0.0)}' for label, scales in PLANTS.items()) +
        f'), closed loop under noise; bold: misses y <= {TARGET_Y_DEVIATION * 1e6:g} um, '
        f'v <= {TARGET_V_DEVIATION:g} m/s\n')
    print_table(deviations, (TARGET_Y_DEVIATION, TARGET_V_DEVIATION))
    print_costs(costs, seeds)
    print(f'\n{time.perf_counter() - t0:.0f} s')


if __name__ == '__main__':
    main()
