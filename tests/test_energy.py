"""The energy loop (emv_ilc.energy): outcome-driven preset level near a fractured boundary."""

import math

import pytest

from emv_controller.base import Feedforward
from emv_controller.closed_loop import simulate_event
from emv_controller.registry import make_controller
from emv_ilc.energy import Calibration, EnergyLoop, Outcome, calibrate, outcome
from emv_ilc.learners import make_learners, release_boost
from emv_plant.models import make_model


def fractured(u_star, c=0.0106, late_above=0.0):
    """A loop whose outcome is a step function of the level: below ``u_star``
    it lands late (or falls short, ``late_above`` V further down), above it on
    time with v^2 = c (u - u_star) (the shape measured on hoffmann2003)."""
    def event(level):
        if level < u_star - late_above:
            return Outcome('short', None)
        if level < u_star:
            return Outcome('late', 0.03)
        return Outcome('on_time', math.sqrt(c * (level - u_star)))
    return event


def run_loop(loop, event, cycles):
    levels = []
    for _ in range(cycles):
        level = loop.level
        levels.append(level)
        loop.update(level, event(level))
    return levels


def test_calibrate_finds_the_boundary_and_the_slope_of_v_squared():
    def run(level, seed):
        r = fractured(78.0)(level)
        return r.v, 4.3e-3 if r.kind == 'on_time' else 7.0e-3
    cal = calibrate(run, 200.0, 4.5e-3)
    assert cal.u_star == pytest.approx(78.0, abs=200.0 / 2 ** 16)
    assert cal.c == pytest.approx(0.0106, rel=1e-3) and cal.v2_sigma == 0.0
    with pytest.raises(ValueError, match='no preset up to'):
        calibrate(lambda level, seed: (None, None), 200.0, 4.5e-3)


def test_brackets_a_fractured_boundary_from_either_side_in_a_few_events():
    for start in (70.0, 90.0):       # the calibration off by 8 V below / 12 V above
        loop = EnergyLoop(Calibration(start, 0.0106, 0.0, 4.3e-3), v_target=0.03)
        event = fractured(78.0, late_above=3.0)
        levels = run_loop(loop, event, 12)
        outcomes = [event(u) for u in levels]
        # soft and on time from the eighth event on, at the target's level
        assert all(r.kind == 'on_time' and r.v <= 0.031 for r in outcomes[8:]), outcomes
        assert levels[-1] == pytest.approx(78.0 + 0.03 ** 2 / 0.0106, abs=1e-6)


def test_follows_a_moving_boundary_and_never_leaves_the_supply():
    loop = EnergyLoop(Calibration(78.0, 0.0106, 0.0, 4.3e-3), v_target=0.03, supply=100.0)
    u_star, late = 78.0, 0
    for k in range(100):                  # +2.2 V every 10 events, as a gas-force ramp
        if k and k % 10 == 0:
            u_star += 2.2
        r = fractured(u_star)(loop.level)
        late += r.kind != 'on_time'
        loop.update(loop.level, r)
    assert late <= 2 * 9 + 4          # at most two per step of the boundary
    for _ in range(60):                   # a boundary beyond the supply: held there,
        loop.update(loop.level, fractured(120.0)(loop.level))
        assert loop.level == 100.0        # and the state stays within it
        assert loop.u_star <= 100.0 and loop._step <= 100.0 and loop.p <= 100.0 ** 2


def convex(u_star, a, b):
    """Short below ``u_star``, on time above with v^2 = a x + b x^2, x = u - u_star:
    v^2 grows faster than linearly far above the boundary."""
    def event(level):
        if level < u_star:
            return Outcome('short', None)
        x = level - u_star
        return Outcome('on_time', math.sqrt(a * x + b * x * x))
    return event


#: fits of v^2 (lqr, held seat) measured on hoffmann2003 (80-120 V: 0.02-1.06
#: m^2/s^2) and on seed 000's rig, mass x1.1 and damping x2 (105-127 V:
#: 0.004-0.42): the rig needs 26 V more and its v^2 rises a third as fast there
MAPS = {'design': (78.1, 0.011, 3.7e-4), 'rig': (104.5, 0.00345, 6.8e-4)}


@pytest.mark.parametrize('plant', sorted(MAPS))
def test_from_a_hard_first_landing_it_descends_without_falling_short(plant, monkeypatch):
    """The first level lands hard (0.7 m/s on the design) so that the rig lands
    too; the steps down from there never fall short, on either, and reach the
    target speed.  The linear model alone (v^2 = c (u - u*) with the design's
    c at every speed) puts the boundary tens of volts low: short at once."""
    cal = Calibration(78.0, 0.0106, 0.0, 4.3e-3)
    event = convex(*MAPS[plant])
    outcomes = [event(u) for u in run_loop(EnergyLoop(cal, v_target=0.03), event, 25)]
    assert outcomes[0].kind == 'on_time' and outcomes[0].v > 0.4
    assert all(r.kind == 'on_time' for r in outcomes), outcomes
    assert all(r.v < 0.06 for r in outcomes[15:]), outcomes
    monkeypatch.setattr('emv_ilc.energy._FAR_SPEED', math.inf)
    linear = [event(u) for u in run_loop(EnergyLoop(cal, v_target=0.03), event, 2)]
    assert linear[1].kind == 'short'


def test_under_noise_the_correction_averages():
    import random
    rng = random.Random(1)
    sigma = 0.002                           # v^2 scatter (m^2/s^2) at one level
    loop = EnergyLoop(Calibration(78.0, 0.0106, sigma, 4.3e-3), v_target=0.03)
    levels = []
    for _ in range(300):
        level = loop.level
        levels.append(level)
        v2 = 0.0106 * (level - 78.0) + rng.gauss(0.0, sigma)
        loop.update(level, Outcome('on_time', math.sqrt(max(v2, 0.0))))
    tail = levels[100:]
    spread = math.sqrt(sum((u - sum(tail) / len(tail)) ** 2 for u in tail) / len(tail))
    # a chasing law (gain 1) would scatter by sigma / c = 0.19 V; the Kalman gain
    # of a drift of 0.05 V per event against it, about 0.25, by sqrt(k / (2 - k))
    # = 0.38 of that; and the level stays two sigma / c above the boundary
    assert spread < 0.5 * sigma / 0.0106
    assert min(tail) > 78.0 + 0.5 * sigma / 0.0106     # never near a late landing


def test_outcome_classes():
    m = {'landed': True, 'contact_velocity': -0.05, 'travel_time': 4.3e-3}
    assert outcome(m, 4.6e-3) == Outcome('on_time', 0.05)
    assert outcome(dict(m, travel_time=7e-3), 4.6e-3).kind == 'late'
    assert outcome(dict(m, landed=False), 4.6e-3).kind == 'bounced'
    assert outcome(dict(m, landed=False, contact_velocity=None), 4.6e-3).kind == 'short'


def test_release_boost_is_the_longest_after_which_a_zero_level_is_late():
    def run(u_pre):     # on time once the boost (samples at the supply) reaches 7
        boost = sum(1 for u in u_pre if u == 180.0)
        return (0.05, 4.0e-3) if boost >= 7 else (0.03, 9.0e-3)
    assert release_boost(run, 180.0, 4.5e-3, 20) == 6
    assert release_boost(run, 180.0, 4.5e-3, 5) == 5      # late at every length allowed
    assert release_boost(lambda u_pre: (0.05, 4.0e-3), 180.0, 4.5e-3, 20) == 0


def test_posflux_from_a_held_seat_lands_soft_on_time_only_with_a_release_boost():
    """Demagnetising the held seat drags the leaving armature: at any constant
    level, posflux on peterson2006 lands within 4.5 ms only harder than
    0.1 m/s.  The boost the best learner opens the preset with puts that
    energy back at mid-stroke: its on-time boundary lands below 0.1 m/s
    within 4.5 ms (case 5's target), on the design model."""
    model, supply = make_model('peterson2006'), 180.0
    params = dict(model=model.name, controller='posflux', sample_time=1.0e-4, estimator='auto',
                  ilc_settings='best', v_target=0.03, travel_limit=4.5e-3, late_slack=3.0e-4,
                  learn='both')
    learner = make_learners(params, supply)[-1]
    core = make_controller('posflux', model, 1.0e-4, supply)

    def run(level, seed, boost=()):
        r = simulate_event(core, model, held=True, settle=3, samples=200,
                           feedforward=Feedforward(boost + (level,), ()))
        return (None if r.contact is None else abs(r.contact.v)), r.travel_time
    constant = calibrate(run, supply, 4.5e-3)
    assert constant.v_star > 0.1
    assert learner.boost and set(learner.boost) == {supply}
    boosted = calibrate(lambda level, seed: run(level, seed, learner.boost), supply, 4.5e-3)
    assert boosted.v_star < 0.1 and boosted.travel <= 4.5e-3
