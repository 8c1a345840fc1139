"""Per-sample compute of every inner-loop controller, beside the plant's.

For each controller on its paper's model: one opening event from release
through ``emv_controller.closed_loop.simulate_event`` (no ROS), timing every
``update()`` call and, as the reference in the same run, every
``Simulator.step`` of the plant.  Prints p50 / p99 microseconds per sample and
the design time at start-up.  Run: ``python benchmarks/controller_cost.py``
in a shell that sourced ``scripts/env.sh``.
"""

import statistics
import time

from emv_controller.base import Sample
from emv_controller.registry import make_controller
from emv_plant.models import make_model
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

PAIRS = (('lqr', 'hoffmann2003'), ('posflux', 'peterson2006'), ('clf', 'peterson2006'),
         ('flatness', 'chung2007'), ('pi', 'chung2007'))
EVENTS = 20
SAMPLES = 80


def measure(controller, model_name, ts=1e-4):
    model = make_model(model_name)
    t0 = time.perf_counter()
    core = make_controller(controller, model, ts, model.default_supply)
    design = time.perf_counter() - t0
    ctrl_us, plant_us = [], []
    for _ in range(EVENTS):
        sim = Simulator(model, ts)
        sensors = Sensors(model)
        core.start(None)
        for k in range(SAMPLES):
            reading = sensors.read(sim.state)
            a = time.perf_counter()
            u_l, u_u = core.update(Sample(k, sim.t, *reading))
            b = time.perf_counter()
            sim.step(max(-model.default_supply, min(model.default_supply, u_l)),
                     max(-model.default_supply, min(model.default_supply, u_u)))
            c = time.perf_counter()
            ctrl_us.append((b - a) * 1e6)
            plant_us.append((c - b) * 1e6)
    q = statistics.quantiles
    return design, q(ctrl_us, n=100), q(plant_us, n=100)


def main():
    print(f'{EVENTS} opening events x {SAMPLES} samples each, 0.1 ms samples, no ROS')
    print(f"{'controller':>10} {'model':>14} {'design s':>9} {'update p50 us':>14} "
          f"{'p99':>7} {'plant step p50 us':>18} {'p99':>7}")
    for controller, model in PAIRS:
        design, cq, pq = measure(controller, model)
        print(f'{controller:>10} {model:>14} {design:9.2f} {cq[49]:14.1f} {cq[98]:7.1f} '
              f'{pq[49]:18.1f} {pq[98]:7.1f}')


if __name__ == '__main__':
    main()
