"""Seed 002 position + flux controller (emv_controller.posflux) against the paper."""

import math

import control
import numpy as np
import pytest

from emv_controller.base import PHASES, Feedforward, Sample, hold_voltage
from emv_controller.closed_loop import simulate_event
from emv_controller.posflux import (HOLD_RAMP, PAPER_POLES, PositionFluxController,
                                    contact_linearisation)
from emv_plant.actuator import Actuator
from emv_plant.models import make_model
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

T = 1.0e-4
PET = make_model('peterson2006')
KA = PET.k_a / 2.0          # seed 002's k_a (Table I: 14.96e-6)
L, KB, KS, B, R, M = PET.y_seat, PET.k_b, PET.k_s, PET.b, PET.r, PET.mass
# chung2007 needs an earlier switch (module docstring)
OPTIONS = {'peterson2006': {}, 'hoffmann2003': {}, 'chung2007': {'switch_gap': 2.0e-3}}


@pytest.fixture(scope='module')
def cores():
    out = {}
    for name, opts in OPTIONS.items():
        model = make_model(name)
        out[name] = (model, PositionFluxController(model, T, model.default_supply, **opts))
    return out


def test_linearisation_is_seed002_a_lambda():
    """Sec. II A_lambda, B_lambda at z_eq = 0, with lambda_eq^2 / (4 k_a) = k_s l.

    Misprint: Eq. (6) writes the spring force k_s (4 - z); it is k_s (l - z)
    (l = 4 mm), as in Eq. (2) and the equilibrium condition.
    """
    fl = contact_linearisation(PET)
    lam = math.sqrt(4.0 * KA * KS * L)
    assert fl.lam_eq == pytest.approx(lam, rel=1e-9)
    a = np.array([[0.0, 0.0, 1.0],
                  [-R * lam / (2 * KA), -R * KB / (2 * KA), 0.0],
                  [-KS / M, -lam / (2 * KA * M), -B / M]])
    assert fl.A == pytest.approx(a, rel=1e-6, abs=1e-6)
    assert fl.B.ravel() == pytest.approx([0.0, 1.0, 0.0])
    assert fl.u_eq == pytest.approx(R * lam * KB / (2 * KA), rel=1e-9)   # V = r i, Eq. (8)


def test_transfer_functions_eq9_eq11():
    """Eq. (9): P_z numerator -(1/m) sqrt(k_s l / k_a); Eq. (11): the zeros of
    P_lambda are s^2 + (b/m) s + k_s/m, independent of z_eq."""
    fl = contact_linearisation(PET)
    pz = control.ss2tf(fl.A, fl.B, [[1.0, 0.0, 0.0]], 0.0)
    num = np.ravel(pz.num[0][0])
    b0 = -math.sqrt(KS * L / KA) / M
    assert num[-1] == pytest.approx(b0, rel=1e-6)
    assert np.abs(num[:-1]).max() < 1e-9 * abs(b0)      # relative degree three
    pl = control.ss2tf(fl.A, fl.B, [[0.0, 1.0, 0.0]], 0.0)
    assert np.ravel(pl.num[0][0]) == pytest.approx([1.0, B / M, KS / M], rel=1e-6)


def test_scaled_dynamics_eq14_eq18():
    """Sec. IV-C in mm, A, mVs: the printed equations with two misprints fixed.

    Misprint: Eq. (16) writes (V - r) eps; it is (V - r i) eps, as in Eq. (14).
    Misprint: the left side of Eq. (18) is d(lambda-hat)/dt, not d(lambda)/dt
    (lambda-hat = 1e3 lambda: the right side carries the factor 1e3).
    """
    z, lam, v, volt = 0.3e-3, 0.15, -0.8, 50.0
    s = [z - L, v, lam, 0.0]
    dlam = PET.derivatives(s, volt, 0.0, 0.0)[2]
    zh, kah, kbh, lamh = z * 1e3, KA * 1e6, KB * 1e3, lam * 1e3
    assert (volt - lamh * R * (kbh + zh) / (2 * kah)) * 1e3 == pytest.approx(1e3 * dlam)
    # Eq. (14): current dynamics along the flux model, i = lambda (k_b + z) / (2 k_a)
    i = PET.currents(s)[0]
    di = (dlam * (KB + z) + lam * v) / (2 * KA)
    eps = kbh + zh
    assert ((volt - R * i) * eps / (2 * kah) + i * v / eps) * 1e3 == pytest.approx(di)


@pytest.mark.parametrize('name', sorted(OPTIONS))
def test_poles_placed_where_the_paper_says(cores, name):
    """Sec. V: closed-loop poles at -784, -786, -4000 rad/s (sampled: exp(p T)),
    and a unit DC gain from the reference (the loop the ILC learns through)."""
    _, core = cores[name]
    assert core.poles == PAPER_POLES
    cl = core.closed_loop()
    assert cl.dt == T and cl.nstates == 3
    s_poles = np.sort(np.log(control.poles(cl)).real / T)
    assert s_poles == pytest.approx(sorted(PAPER_POLES), rel=1e-6)
    assert control.dcgain(cl) == pytest.approx(1.0, rel=1e-9)
    # dominant pair: slightly overdamped at about pi / 4 ms (Sec. III, 4 ms travel)
    assert math.pi / 4e-3 == pytest.approx(math.sqrt(784.0 * 786.0), rel=2e-3)


@pytest.mark.parametrize('name', sorted(OPTIONS))
def test_observer_pole_near_minus_1000(cores, name):
    """Sec. V: the Kalman-designed reduced observer has its pole at -1000 rad/s.

    Finding: with identity covariances this holds in the units of Sec. IV-C
    (mm, mVs): the pole is -sqrt((b/m)^2 + (1e3)^2); in SI units the same
    design gives -b/m (-27.9 rad/s for Table I).  Flux gets no injection:
    d(lambda)/dt does not depend on v.
    """
    model, core = cores[name]
    a = core.linearisation.A
    assert core.observer_pole == pytest.approx(-math.hypot(a[2, 2], 1e3), rel=1e-6)
    assert core.observer_pole == pytest.approx(-1000.0, abs=2.0)
    assert abs(core.l_c[0, 1]) < 1e-6 * abs(core.l_c[0, 0])
    assert core.observer_pole_d == pytest.approx(math.exp(core.observer_pole * T), rel=1e-9)
    si = PositionFluxController(model, T, model.default_supply, preset_voltage=0.0,
                                observer_scale=1.0, **OPTIONS[name])
    assert si.observer_pole == pytest.approx(a[2, 2], rel=1e-3)


def _check_landing(model, core, result):
    """Seed 002 Sec. III spec: |v| < 0.1 m/s, travel 3.5..5 ms; the armature
    stays on the seat afterwards; phases in order; voltages within the supply."""
    assert result.contact is not None
    assert abs(result.contact.v) < 0.1
    assert 3.5e-3 <= result.travel_time <= 5.0e-3
    after = [row['y'] for row in result.trace if row['t'] > result.contact.t]
    assert after and all(abs(y + model.y_seat) < 1e-9 for y in after)
    order = [PHASES.index(row['phase']) for row in result.trace]
    assert order == sorted(order) and order[-1] == PHASES.index('landed')
    assert all(abs(row['u_l']) <= core.supply and abs(row['u_u']) <= core.supply
               for row in result.trace)


@pytest.mark.parametrize('name', sorted(OPTIONS))
def test_soft_landing_from_release(cores, name):
    """Opening from release, no ILC (got: peterson2006 0.2 mm/s in 4.49 ms,
    hoffmann2003 0.052 m/s in 4.10 ms, chung2007 with a 2 mm switch
    0.027 m/s in 3.80 ms)."""
    model, core = cores[name]
    result = simulate_event(core, model, sample_time=T, settle=20)
    _check_landing(model, core, result)
    assert core.switch_index is not None
    assert core.y_fb + model.y_seat <= core.switch_gap + 1e-12
    # the observer's velocity at the switch (seed 000 V_fb) is right
    v_true = result.trace[core.switch_index]['v']
    assert core.v_fb == pytest.approx(v_true, abs=0.01)
    # and the held seat settles on hold_voltage
    assert result.trace[-1]['u_l'] == pytest.approx(hold_voltage(model), rel=1e-6)


def test_closing_mirrors_opening(cores):
    model, core = cores['peterson2006']
    up = simulate_event(core, model, sample_time=T, settle=5)
    down = simulate_event(core, model, sample_time=T, settle=5, direction='close')
    assert down.contact.seat == 1 and up.contact.seat == -1
    assert down.contact.v == pytest.approx(-up.contact.v, rel=1e-9, abs=1e-12)
    assert down.travel_time == pytest.approx(up.travel_time, rel=1e-12)
    assert [r['y'] for r in down.trace] == pytest.approx([-r['y'] for r in up.trace], abs=1e-15)
    assert [u for r in down.trace for u in (r['u_l'], r['u_u'])] == \
        pytest.approx([u for r in up.trace for u in (r['u_u'], r['u_l'])])


@pytest.mark.parametrize('flux', ['reconstructed', 'none'])
def test_flux_from_current_without_a_flux_sensor(cores, flux):
    """Seed 002 Eq. (19): without a flux sensor the flux comes from i and z."""
    model, core = cores['peterson2006']
    result = simulate_event(core, model, sample_time=T, settle=5, flux=flux)
    _check_landing(model, core, result)
    lam = [r['lambda_l'] for r in result.trace]
    assert all(math.isfinite(x) for x in lam)


def test_feedforward_is_used(cores):
    """The ILC's u_pre (from release) and y_r (from the switch) replace the
    defaults; y_d stays the controller's own desired trajectory."""
    model, core = cores['peterson2006']
    ff = Feedforward([core.preset_voltage] * 5, [-model.y_seat - 1e-4])
    result = simulate_event(core, model, sample_time=T, settle=5, feedforward=ff)
    fb = [r for r in result.trace if r['phase'] == 'feedback']
    assert fb and all(r['y_r'] == -model.y_seat - 1e-4 for r in fb)
    assert all(math.isfinite(r['y_d']) and r['y_d'] != r['y_r'] for r in fb)


def test_release_of_a_held_armature():
    """With a holding flux on the upper coil (the bench's hold), the release
    drives that flux to zero at no more than the supply and never reverses it."""
    model = PET
    core = PositionFluxController(model, T, 180.0, preset_voltage=25.0)
    sim = Simulator(model, T, 'closed', initial_hold_voltage=hold_voltage(model))
    sensors, actuator = Sensors(model), Actuator(180.0)
    core.start()
    lam_u, left = [], None
    for k in range(60):
        y, i_l, i_u, phi_l, phi_u = sensors.read(sim.state)
        u_l, u_u = core.update(Sample(k, sim.t, y, i_l, i_u, phi_l, phi_u))
        assert -180.0 <= u_u <= 0.0
        sim.step(actuator.apply(u_l), actuator.apply(u_u))
        lam_u.append(sim.state[3])
        if left is None and not sim.seat:
            left = k
    assert left is not None and left < 5
    assert max(lam_u[20:]) < 0.05 * core.lam_eq
    assert min(lam_u) > -0.05 * core.lam_eq


def test_a_landed_seat_is_ramped_to_the_hold_flux():
    """After landing, the seat's flux reaches the steady flux of the hold
    voltage within HOLD_RAMP (not the coil's 0.12 s time constant), so the
    next release starts from the same flux whatever the dwell."""
    core = PositionFluxController(PET, T, 180.0)
    r = simulate_event(core, PET, sample_time=T, samples=300, held=True,
                       settle=round(HOLD_RAMP / T) + 5)
    assert r.contact is not None and core.phase == 'landed'
    assert PET.fluxes(r.simulator.state)[0] == pytest.approx(core.lam_hold, rel=0.01)


def test_refuses_a_model_that_cannot_hold():
    """hoffmann2003_printed needs V_eq = 235.7 V at the seat, over its 200 V."""
    model = make_model('hoffmann2003_printed')
    with pytest.raises(ValueError, match='supply'):
        PositionFluxController(model, T, model.default_supply, preset_voltage=0.0)
