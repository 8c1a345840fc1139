"""Per-sample ``update()`` cost of the compiled (numba) controller cores beside
the pure-Python reference, in the same run.

For ``lqr`` with its ``ekf`` estimator on ``hoffmann2003`` and ``posflux`` on
``peterson2006``, at 0.1 ms and 0.05 ms samples: ``EVENTS`` opening events
from release, each core in closed loop with its own ``Simulator`` and seeded
noisy ``Sensors`` (no ROS), timing every ``update()`` call.  Prints p50 / p99
microseconds per sample against the 10 us of a 10 kHz loop, the compiled
core's p50 over its ``feedback`` samples alone (the costliest phase), and the
start-up time of the compiled core (its design, and in its first row the
import of numba and the kernels: the cache load, or the compile on a cold
cache).  Run: ``python benchmarks/controller_kernels.py`` in a shell that
sourced ``scripts/env.sh``.
"""

import statistics
import time

from emv_controller.base import Sample
from emv_controller.registry import make_controller
from emv_plant.models import make_model
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

#: (controller, model, estimator)
CASES = (('lqr', 'hoffmann2003', 'ekf'), ('posflux', 'peterson2006', 'luenberger'))
SAMPLE_TIMES = (1.0e-4, 5.0e-5)
EVENTS = 20
#: plant time per event (s): release to landing and some holding
EVENT_TIME = 8.0e-3
TARGET_US = 10.0


def event_costs(core, model, ts, seed):
    """``(microseconds, phase after it)`` of each ``update()`` over one opening
    event in closed loop."""
    sim = Simulator(model, ts)
    sensors = Sensors(model, noise=True, seed=seed)
    supply = model.default_supply
    core.start(None)
    us = []
    for k in range(round(EVENT_TIME / ts)):
        reading = sensors.read(sim.state)
        a = time.perf_counter()
        u_l, u_u = core.update(Sample(k, sim.t, *reading))
        us.append(((time.perf_counter() - a) * 1e6, core.phase))
        sim.step(max(-supply, min(supply, u_l)), max(-supply, min(supply, u_u)))
    return us


def measure(controller, model_name, estimator, ts):
    """``(start-up s, compiled quantiles, reference quantiles, compiled feedback
    p50)`` (us)."""
    model = make_model(model_name)
    t0 = time.perf_counter()
    compiled = make_controller(controller, model, ts, model.default_supply, estimator,
                               compiled=True)
    startup = time.perf_counter() - t0
    reference = make_controller(controller, model, ts, model.default_supply, estimator)
    costs = {compiled: [], reference: []}
    for seed in range(EVENTS):
        for core, us in costs.items():   # interleaved: both see the same machine load
            us += event_costs(core, model, ts, seed)
    q = statistics.quantiles
    feedback = statistics.median(us for us, phase in costs[compiled] if phase == 'feedback')
    return (startup, q([us for us, _ in costs[compiled]], n=100),
            q([us for us, _ in costs[reference]], n=100), feedback)


def main():
    print(f'{EVENTS} opening events x {EVENT_TIME * 1e3:.0f} ms each, noisy sensors, no ROS; '
          f'update() per sample, compiled (numba) beside the pure-Python reference')
    print(f"{'controller':>10} {'model':>13} {'estimator':>10} {'T ms':>5} {'start-up s':>10} "
          f"{'compiled p50 us':>15} {'p99':>6} {'in feedback':>11} {'reference p50 us':>16} "
          f"{'p99':>6} {'speed-up':>8}  target {TARGET_US:.0f} us p50")
    for controller, model, estimator in CASES:
        for ts in SAMPLE_TIMES:
            startup, cq, rq, feedback = measure(controller, model, estimator, ts)
            verdict = 'met' if cq[49] <= TARGET_US else f'missed by {cq[49] - TARGET_US:.1f} us'
            print(f'{controller:>10} {model:>13} {estimator:>10} {ts * 1e3:5.2f} {startup:10.2f} '
                  f'{cq[49]:15.1f} {cq[98]:6.1f} {feedback:11.1f} {rq[49]:16.1f} {rq[98]:6.1f} '
                  f'{rq[49] / cq[49]:7.1f}x  {verdict}')


if __name__ == '__main__':
    main()
