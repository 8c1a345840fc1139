"""Slots a real-time loop skips (missed deadlines): the driver leaves their
indices out, the event runner hands the gap to the core, and lqr's EKF and
posflux's observer propagate over it, so the landing holds."""

import math
import random
import statistics

import pytest

from emv_common.schema import EVENT_RECORD
from emv_controller.base import EventController
from emv_controller.closed_loop import run_events
from emv_controller.registry import make_controller
from emv_controller.valve_event import ValveEventRunner
from emv_ilc.learners import series_from_switch
from emv_plant.models import make_model
from emv_plant.parameters import check
from emv_plant.plant import Plant
from test_driver_core import driver


def test_the_driver_numbers_samples_by_the_callers_slot(tmp_path):
    d, _, _, _ = driver(tmp_path, sample_time=1.0e-3)
    ns = [d.read(t, slot)[0] for t, slot in ((5.0, 0), (5.001, 1), (5.0031, 3), (5.0045, 4))]
    assert ns == [0.0, 1.0, 3.0, 4.0]             # slot 2 skipped: a gap in n
    assert [d.read(5.0052)[0], d.read(5.0061, 2)[0]] == [5.0, 6.0]   # none / stale: the next
    d.close()


class _Recording(EventController):
    name, reference = 'recording', 'test'

    def __init__(self):
        super().__init__(make_model('hoffmann2003'), 1.0e-4, 200.0)
        self.skips, self.ks = [], []

    def update(self, s):
        self.ks.append(s.k)
        return 0.0, 0.0

    def skip(self, samples):
        self.skips.append((self.ks[-1], samples))


def test_the_runner_hands_each_gap_to_the_core_before_the_next_update():
    core = _Recording()
    runner = ValveEventRunner(core, 1, max_samples=50, recovery_samples=0)
    runner.command(0, -1, 10)
    for n in (10, 11, 12, 15, 16, 18):
        runner.step(n, 0.0, 4.0e-3, 0.0, 0.0, 0.0, 0.0)
    assert core.ks == [0, 1, 2, 5, 6, 8]
    assert core.skips == [(2, 2), (6, 1)]


def _events(controller, model, share, preset, events=12, seed=1):
    """Events through the runner on a plant that holds the last command over
    each skipped slot, as the real actuator does; (landed, |v_c|) each."""
    T = 1.0e-4
    plant = Plant(check({'model': model, 'sample_time': T}))
    core = make_controller(controller, plant.model, T, plant.model.default_supply, 'auto')
    runner = ValveEventRunner(core, 1, 200, 20)
    for event in (-1, 1):
        if preset is not None:
            runner.set_feedforward(event, [preset], [])
    rng, held = random.Random(seed), [(0.0, 0.0)]

    def control(n, m):
        if runner.busy and rng.random() < share:     # the slot is skipped: u held
            return held[0], None
        held[0], record = runner.step(n, *m[1:])
        return held[0], record
    return run_events(plant, runner, events, control)


@pytest.mark.parametrize('controller, model, preset', [('lqr', 'hoffmann2003', 78.2),
                                                       ('posflux', 'peterson2006', None)])
def test_observers_propagated_over_skipped_slots_keep_the_landing(controller, model, preset):
    """With one slot in nine skipped, every event still lands on its seat and
    the median impact stays soft (< 0.1 m/s), as in the loop that skips none."""
    skipped = _events(controller, model, 1.0 / 9.0, preset)
    assert all(landed for landed, _ in skipped)
    assert statistics.median(v for _, v in skipped) < 0.1


def test_a_record_with_gaps_gives_the_learner_every_sample_after_the_switch():
    row = EVENT_RECORD.samples.row
    nan = math.nan
    rows = [row(k=float(k), n=float(k), t=k * 1e-4, y=-1e-4 * k, i_l=0.0, i_u=0.0, phi_l=0.0,
                phi_u=0.0, u_l=0.0, u_u=0.0, phase=2.0, y_hat=nan, v_hat=nan, y_d=nan,
                y_r=-2e-4 * k) for k in (0, 1, 2, 4, 5, 8)]
    y, y_r = series_from_switch(rows, 2)
    assert y == pytest.approx([-1e-4 * k for k in range(2, 9)])
    assert y_r == pytest.approx([-2e-4 * k for k in range(2, 9)])
    assert series_from_switch(rows[:3], 1) == ([rows[1][3], rows[2][3]], [rows[1][-1], rows[2][-1]])
