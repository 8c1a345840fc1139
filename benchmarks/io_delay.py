"""Landing under I/O delay: lock-step events whose measurement reaches the
controller, or whose command reaches the coils, whole samples late, beside
the undelayed reference of the same run.

The fake device reads the PWM and writes the ADC once per poll (112 us p50
at 10 kHz), so on it a measurement is up to a poll old and a command acts up
to a poll late; lock-step and the controllers' designs have neither.  Run
``scripts/with_env.sh python benchmarks/io_delay.py [--events N]``; a few
seconds.
"""

import argparse
import statistics
from collections import deque

from emv_controller.closed_loop import run_events
from emv_controller.registry import make_controller
from emv_controller.valve_event import ValveEventRunner
from emv_plant.parameters import check
from emv_plant.plant import Plant

#: (controller, model, constant preset or None for the core's own)
LOOPS = (('posflux', 'peterson2006', None), ('lqr', 'hoffmann2003', 78.2))
#: (measurement delay, command delay) in samples; (0, 0) is the reference
DELAYS = ((0, 0), (1, 0), (0, 1), (1, 1), (2, 1))
SAMPLE_TIME = 1.0e-4


def run(controller, model, preset, measurement_delay, command_delay, events):
    """(landed, |v_c| of the first arrival on the target seat or None) per event."""
    plant = Plant(check({'model': model, 'sample_time': SAMPLE_TIME}))
    core = make_controller(controller, plant.model, SAMPLE_TIME, plant.model.default_supply,
                           'auto')
    runner = ValveEventRunner(core, 1, 200, 20)
    if preset is not None:
        for event in (-1, 1):
            runner.set_feedforward(event, [preset], [])
    seen = deque(maxlen=measurement_delay + 1)
    held = deque([(0.0, 0.0)] * command_delay)

    def control(n, m):
        seen.append(m)
        u, record = runner.step(n, *seen[0][1:])     # the oldest sample still held
        held.append(u)
        return held.popleft(), record
    return run_events(plant, runner, events, control)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--events', type=int, default=12)
    a = ap.parse_args()
    print(f'{"loop":<22} {"delay (meas, cmd)":>18} {"landed":>8} {"soft":>6} {"median v_c":>11}')
    for controller, model, preset in LOOPS:
        for delays in DELAYS:
            out = run(controller, model, preset, *delays, a.events)
            speeds = [v for landed, v in out if landed and v is not None]
            median = f'{statistics.median(speeds):.3f}' if speeds else '-'
            print(f'{controller + " " + model:<22} {str(delays):>18} '
                  f'{sum(landed for landed, _ in out):>5}/{len(out):<2} '
                  f'{sum(v < 0.1 for v in speeds):>6} {median:>11}')


if __name__ == '__main__':
    main()
