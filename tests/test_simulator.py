"""Simulator: impacts against a tight-tolerance reference, seats, gas force."""

import math

import pytest
from scipy.integrate import solve_ivp

from emv_plant.models import make_model
from emv_plant.simulator import Simulator

# lower-coil voltage that pulls each model onto the lower seat from release
PULL = {'hoffmann2003': 110.0, 'hoffmann2003_printed': 300.0, 'peterson2006': 60.0,
        'chung2007': 20.0}


def reference_impact(model, s0, u_l, u_u, seat, gas=lambda y: 0.0):
    """Impact (t, v) on ``seat`` by DOP853 at rtol 1e-13 with an exact event."""
    def event(t, s):
        return s[0] - seat * model.y_seat
    event.terminal = True
    sol = solve_ivp(lambda t, s: model.derivatives(s, u_l, u_u, gas(s[0])), (0.0, 0.02), s0,
                    method='DOP853', rtol=1e-13, atol=1e-15, events=event)
    return sol.t_events[0][0], sol.y_events[0][0][1]


def first_contact(sim, u_l, u_u, limit=400):
    while sim.n < limit:
        contacts = sim.step(u_l, u_u)
        if contacts:
            return contacts[0]
    raise AssertionError('no impact')


@pytest.mark.parametrize('name', sorted(PULL))
def test_opening_impact_matches_reference(name):
    model = make_model(name)
    sim = Simulator(model, 1e-4)
    t_ref, v_ref = reference_impact(model, sim.state, PULL[name], 0.0, -1)
    c = first_contact(sim, PULL[name], 0.0)
    assert c.seat == -1
    assert abs(c.t - t_ref) / t_ref < 1e-6
    assert c.v == pytest.approx(v_ref, rel=1e-5)
    # the impact instant is interpolated, not rounded to a sample
    assert c.t % 1e-4 > 1e-9


@pytest.mark.parametrize('name', ['hoffmann2003', 'peterson2006', 'chung2007'])
def test_closing_impact_is_the_mirror_image(name):
    model = make_model(name)
    opening = first_contact(Simulator(model, 1e-4), PULL[name], 0.0)
    closing = first_contact(Simulator(model, 1e-4, initial_state='open'), 0.0, PULL[name])
    assert closing.seat == 1
    assert closing.t == pytest.approx(opening.t, rel=1e-9)
    assert closing.v == pytest.approx(-opening.v, rel=1e-9)


@pytest.mark.parametrize('name', ['hoffmann2003', 'peterson2006', 'chung2007'])
def test_held_armature_stays_and_leaves_when_released(name):
    model = make_model(name)
    u_hold = {'hoffmann2003': 150.0, 'peterson2006': 2.0, 'chung2007': 2.0}[name]
    sim = Simulator(model, 1e-4, initial_hold_voltage=u_hold)
    for _ in range(50):
        sim.step(0.0, u_hold)
        assert sim.seat == 1 and sim.state[0] == model.y_seat and sim.state[1] == 0.0
    # release: the flux decays until the spring wins; departure inside a sample
    s0 = list(sim.state)
    t0 = sim.t
    while sim.seat == 1:
        sim.step(0.0, 0.0)
    assert sim.state[0] < model.y_seat

    def seated(t, s):
        d = model.derivatives(s, 0.0, 0.0, 0.0)
        return [0.0, 0.0] + list(d[2:])

    def pull_away(t, s):
        return model.derivatives(s, 0.0, 0.0, 0.0)[1]
    pull_away.terminal = True
    ref = solve_ivp(seated, (0.0, 0.5), s0, method='DOP853', rtol=1e-12, atol=1e-15,
                    events=pull_away)
    t_leave = t0 + ref.t_events[0][0]
    assert sim.t - 1e-4 <= t_leave <= sim.t


def test_gas_force_profile_and_effect():
    model = make_model('hoffmann2003')
    sim = Simulator(model, 1e-4, gas_force_peak=20.0)
    assert sim.gas_force(model.y_seat) == 0.0              # seated: valve closed
    sim.step(110.0, 0.0)
    assert sim.opening
    assert sim.gas_force(model.y_seat) == pytest.approx(20.0)
    assert sim.gas_force(-model.y_seat) == pytest.approx(0.0)
    assert sim.gas_force(0.0) == pytest.approx(10.0)
    sim = Simulator(model, 1e-4, gas_force_peak=20.0)
    gas = lambda y: 20.0 * (y + model.y_seat) / (2 * model.y_seat)   # noqa: E731
    t_ref, v_ref = reference_impact(model, sim.state, 110.0, 0.0, -1, gas)
    c = first_contact(sim, 110.0, 0.0)
    assert abs(c.t - t_ref) / t_ref < 1e-6
    free = first_contact(Simulator(model, 1e-4), 110.0, 0.0)
    assert c.t > free.t                                    # positive gas force opposes opening
    assert not sim.opening and sim.gas_force(sim.state[0]) == 0.0


def test_gas_force_changes_at_run_time():
    model = make_model('peterson2006')
    sim = Simulator(model, 1e-4)
    sim.step(60.0, 0.0)
    sim.gas_force_peak = -8.0
    assert sim.truth()[6] == pytest.approx(-8.0 * (sim.state[0] + 4e-3) / 8e-3)


def test_restitution_bounces_and_plastic_impact_sticks_when_held():
    model = make_model('hoffmann2003')
    sim = Simulator(model, 1e-4, restitution=0.5)
    contacts = []
    while sim.n < 400:
        contacts += sim.step(200.0, 0.0)
    assert len(contacts) >= 3
    assert all(c.seat == -1 and c.v < 0.0 for c in contacts)
    assert all(abs(b.v) < abs(a.v) for a, b in zip(contacts, contacts[1:]))
    assert all(b.t > a.t for a, b in zip(contacts, contacts[1:]))
    assert sim.seat == -1
    plastic = Simulator(model, 1e-4)
    first_contact(plastic, 200.0, 0.0)
    for _ in range(20):
        assert plastic.step(200.0, 0.0) == []
        assert plastic.seat == -1 and plastic.state[1] == 0.0


def test_saturated_chung_coil_on_the_seat_uses_the_stiff_integrator():
    model = make_model('chung2007')
    sim = Simulator(model, 1e-4, initial_hold_voltage=2.0)
    for _ in range(30):
        sim.step(0.0, 42.0)
    assert sim.stiff_samples > 0
    assert all(map(math.isfinite, sim.state))
    assert sim.seat == 1
    assert sim.currents()[1] > 2.0 / model.r_c                # the current keeps rising
    assert abs(sim.truth()[5]) <= model.lambda_s + model.l_0 * sim.currents()[1]


def test_truth_fields():
    model = make_model('peterson2006')
    sim = Simulator(model, 1e-4)
    sim.step(60.0, 0.0)
    n, t, y, v, phi_l, phi_u, f_gas, seat = sim.truth()
    assert (n, t, seat) == (1, pytest.approx(1e-4), 0.0)
    assert v < 0.0 and phi_l > 0.0 and phi_u == 0.0


def test_marginal_hold_on_the_seat_does_not_hang():
    """Found by the ILC work: an armature landing with a flux too weak to hold it
    left and re-hit the seat at the same instant forever."""
    model = make_model('hoffmann2003')
    sim = Simulator(model, 1e-4)
    sim.state = [-0.0039920533548515776, -0.14716543694743572, 0.09163046266621017, 0.0]
    sim.seat = 0
    for _ in range(50):
        sim.step(140.71182367952798, 0.0)
    assert sim.n == 50 and all(map(math.isfinite, sim.state))


def test_stiff_samples_stop_at_the_seat_and_keep_the_impact_accurate():
    """Found by the plant benchmark: at 40 V the chung2007 back-EMF rate just
    before the impact sends samples to Radau, which integrated through the
    seat into the singular gap and failed."""
    model = make_model('chung2007')
    sim = Simulator(model, 1e-4)
    t_ref, v_ref = reference_impact(model, sim.state, 40.0, 0.0, -1)
    contacts = []
    for _ in range(80):
        contacts += sim.step(40.0, 0.0)
    assert sim.stiff_samples > 0
    assert abs(contacts[0].t - t_ref) / t_ref < 1e-6
    assert contacts[0].v == pytest.approx(v_ref, rel=1e-5)
