"""Gas-force steps seen by the EKF in flight, fed forward into the preset."""

import random

import pytest

from emv_common.parameters import check_specs
from emv_controller.base import Feedforward
from emv_controller.closed_loop import simulate_event
from emv_controller.force_steps import (FLOOR, FixedCorrection, ForceStepGains, ForceSteps,
                                        design_for, landing_boundary)
from emv_controller.inner_loop import PARAMETERS, InnerLoop
from emv_controller.registry import make_controller
from emv_controller.valve_event import EventRecord
from emv_plant.models import make_model

GAINS = ForceStepGains(persist_up=1.3, persist_down=1.4, event_up=1.6, event_down=1.7)


def _event(steps, force):
    steps.begin()
    before = steps.offset
    steps.check(force)
    return before, steps.offset


def test_a_step_raises_this_event_after_the_checkpoint_and_every_later_one():
    steps = ForceSteps(GAINS)
    for _ in range(5):
        assert _event(steps, 0.1) == (0.0, 0.0)
    before, after = _event(steps, 1.7)             # +1.6 N: a step opposing the motion
    assert before == 0.0 and after == pytest.approx(1.6 * 1.6)
    assert steps.persistent == pytest.approx(1.3 * 1.6) and steps.steps == 1
    before, after = _event(steps, 1.7)
    assert before == after == pytest.approx(1.3 * 1.6)
    before, after = _event(steps, 0.1)             # back down: an aiding step
    assert after == pytest.approx(1.3 * 1.6 - 1.7 * 1.6)
    assert steps.persistent == pytest.approx((1.3 - 1.4) * 1.6) and steps.steps == 2


def test_no_step_before_the_scatter_is_known_nor_below_the_floor():
    steps = ForceSteps(GAINS)
    _event(steps, 0.0)
    assert _event(steps, 5.0) == (0.0, 0.0)       # two events: scatter unknown
    steps = ForceSteps(GAINS)
    for _ in range(5):
        _event(steps, 0.0)
    assert _event(steps, 0.9 * FLOOR) == (0.0, 0.0)


def test_under_noise_a_step_smaller_than_the_scatter_is_not_taken():
    # seed 000's noise: the checkpoint estimate scatters by about 4 N
    rng = random.Random(1)
    steps = ForceSteps(GAINS)
    for j in range(200):
        _event(steps, rng.gauss(1.6 * (j // 20), 4.0))
    assert steps.steps == 0 and steps.persistent == 0.0


@pytest.fixture(scope='module')
def lqr_steps():
    model = make_model('hoffmann2003')
    core = make_controller('lqr', model, 1e-4, 200.0, 'auto', compiled=True)
    return core, design_for(core)


@pytest.mark.parametrize('peak', [2.0, -2.0])
def test_the_designed_event_gain_puts_the_landing_boundary_back(lqr_steps, peak):
    """A 2 N step moves the boundary of the constant preset by about 2 V; seen
    at mid-stroke and fed forward at the event gain, the old boundary lands on
    time again, within a tenth of the move."""
    core, gains = lqr_steps
    assert min(gains) > 0.0
    probe = FixedCorrection()
    u0 = landing_boundary(core, 0.0, probe, (60.0, 100.0))
    moved = landing_boundary(core, peak, None, (u0 - 8.0, u0 + 8.0))
    assert abs(moved - u0) > 1.5
    gain = gains.event_up if peak > 0 else gains.event_down
    back = landing_boundary(core, peak, FixedCorrection(gain, probe.force), (u0 - 8.0, u0 + 8.0))
    assert abs(back - u0) < 0.1 * abs(moved - u0)


def test_a_hover_is_pulled_in_softly(lqr_steps):
    """Just below the on-time boundary under an 18 N gas force the armature
    stalls microns short of the seat and hovers; pulled in by the ramp it
    lands late but below 0.1 m/s (the full supply at once: about 0.2 m/s)."""
    core, _ = lqr_steps
    u18 = landing_boundary(core, 18.0, None, (80.0, 120.0))
    for level in (u18 - 0.6, u18 - 0.3):
        r = simulate_event(core, core.model, held=True, settle=3, samples=200,
                           gas_force_peak=18.0, feedforward=Feedforward((level,), ()))
        assert r.contact is not None and r.travel_time > 4.5e-3
        assert abs(r.contact.v) < 0.1


def test_the_event_line_names_a_step_it_fed_forward():
    """The controller's one-line event summary says when a step was fed forward."""
    loop = InnerLoop(check_specs(PARAMETERS, {'model': 'hoffmann2003'}), lambda *a: None)
    steps = loop.runner.force_steps[-1]          # the openings'
    for force in (0.0, 0.0, 0.0, 0.0, 1.6):
        steps.begin()
        steps.check(force)
    rec = EventRecord(7, -1, 0)
    rec.rows.append((0.0, 100))
    line = loop.finished(rec)
    assert 'gas-force step: estimate +1.60 N at mid-stroke' in line
    steps.begin()
    steps.check(1.6)
    assert 'gas-force step' not in loop.finished(rec)


def test_a_model_without_an_on_time_landing_runs_without_the_feedforward():
    """The paper's printed hoffmann parameters land nothing on time below the
    supply: no gains, the loop runs without the feedforward and says why."""
    loop = InnerLoop(check_specs(PARAMETERS, {'model': 'hoffmann2003_printed'}),
                     lambda *a: None)
    assert loop.runner.force_steps == {}
    assert 'no gas-force step feedforward (no design on hoffmann2003_printed: no preset' \
        in loop.describe()
    assert 'gas-force steps fed forward' in InnerLoop(
        check_specs(PARAMETERS, {'model': 'hoffmann2003'}), lambda *a: None).describe()
