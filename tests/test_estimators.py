"""State estimators (emv_controller.estimators) and the models' self-sensing gap."""

import math

import control
import numpy as np
import pytest

from emv_controller.base import Sample
from emv_controller.estimator_replay import add_noise, record_event, replay, score
from emv_controller.estimators import ESTIMATORS, make_estimator
from emv_controller.linearise import linearise_at_contact
from emv_controller.registry import make_controller
from emv_plant.models import MODELS, make_model
from emv_plant.models.base import ActuatorModel
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

T = 1.0e-4
# issue 12's targets within 0.3 mm of the seat, with the default sensor noise
TARGET_Y, TARGET_V, WINDOW = 10.0e-6, 0.02, 0.3e-3


# -- self-sensing gap ------------------------------------------------------------

@pytest.mark.parametrize('name', sorted(MODELS))
def test_gap_from_flux_inverts_the_flux_map(name):
    """Exact on noise-free (flux, current) over the stroke, for the closed form
    and the generic root finding; NaN where there is no gap to find."""
    m = make_model(name)
    for gap in np.linspace(0.0, 2.0 * m.y_seat, 41):
        for i in (0.05, 0.5, 2.0, 6.0, -1.5):
            phi = m.flux_from_current(i, gap)
            assert m.gap_from_flux(phi, i) == pytest.approx(gap, abs=1e-10)
            assert ActuatorModel.gap_from_flux(m, phi, i) == pytest.approx(gap, abs=1e-10)
    phi = m.flux_from_current(1.0, 1e-3)
    assert math.isnan(m.gap_from_flux(phi, 0.0))                 # no current
    assert math.isnan(m.gap_from_flux(-phi, 1.0))                # signs disagree
    beyond = m.flux_from_current(1.0, 2.0 * m.y_seat + 1e-3)     # wider than the stroke
    assert math.isnan(m.gap_from_flux(beyond, 1.0))
    assert m.gap_from_flux(beyond, 1.0, margin=2e-3) == pytest.approx(2.0 * m.y_seat + 1e-3)


@pytest.mark.parametrize('name', sorted(MODELS))
def test_gap_from_flux_on_a_simulated_flight(name):
    """Each coil's gap from the exact sensors' flux and current along a free
    flight with both coils driven equals the simulator's gap."""
    m = make_model(name)
    sim, sensors = Simulator(m, T), Sensors(m)
    checked = 0
    for _ in range(60):
        sim.step(0.3 * m.default_supply, 0.1 * m.default_supply)
        y, i_l, i_u, phi_l, phi_u = sensors.read(sim.state)
        for phi, i, gap in ((phi_l, i_l, y + m.y_seat), (phi_u, i_u, m.y_seat - y)):
            if abs(i) > 1e-3:
                assert m.gap_from_flux(phi, i) == pytest.approx(gap, abs=1e-10)
                checked += 1
    assert checked > 60


def test_self_sensing_slope_at_the_contact_flux():
    """Issue 12: on hoffmann2003 at the contact flux di/dgap is about 1.9 A/mm,
    so 0.01 A of current noise is about 5 um of gap."""
    m = make_model('hoffmann2003')
    phi0 = linearise_at_contact(m).c0
    h = 1e-7
    slope = (phi0 / m.inductance(h) - phi0 / m.inductance(0.0)) / h
    assert slope == pytest.approx(1.9e3, rel=0.01)
    assert 0.01 / slope == pytest.approx(5e-6, rel=0.1)


# -- the linear Kalman filter on a linear system ----------------------------------

def test_kalman_gain_is_python_controls():
    """A K = L and (I - K C) P of control.dlqe's predictor gain L and a-priori P."""
    m = make_model('hoffmann2003')
    for sensors in (None, Sensors(m, flux='none')):
        est = make_estimator('kalman', m, T, sensors)
        d = est.design
        l_gain, p, _ = control.dlqe(d['A'], d['G'], d['C'], d['QN'], d['R'])
        assert d['A'] @ d['K'] == pytest.approx(np.asarray(l_gain), rel=1e-9, abs=1e-12)
        p_post = (np.eye(est.n) - d['K'] @ d['C']) @ np.asarray(p)
        assert d['P'] == pytest.approx(p_post, rel=1e-9, abs=1e-30)


def test_kalman_error_covariance_matches_monte_carlo():
    """On the filter's own linear model (sampled, with the design's process and
    measurement noise, stabilised by a state feedback that the filter sees
    through the applied voltages) the a-posteriori error variances match the
    design covariance to 10 %."""
    m = make_model('peterson2006')
    est = make_estimator('kalman', m, T, augment=(), constrain=False)
    d = est.design
    a, b, g, c = d['A'], d['B'], d['G'], d['C']
    k_fb, _, _ = control.dlqr(a, b, np.diag([1e8, 1e2, 1e4, 1e4]), np.eye(2))
    rng = np.random.default_rng(12)
    lin, z0 = d['lin'], np.array(d['z0'])
    w_sd, v_sd = np.sqrt(np.diag(d['QN'])), np.sqrt(np.diag(d['R']))
    x = np.zeros(est.n)
    est.reset([lin.y0, 0.0, lin.c0, 0.0])
    errors = []
    for k in range(30000):
        z = z0 + c @ x + v_sd * rng.standard_normal(len(z0))
        e = est.correct(Sample(k, k * T, *z))
        if k >= 500:
            errors.append(x - [e.y - lin.y0, e.v, e.c_l - lin.c0, e.c_u])
        u = -k_fb @ x
        est.predict(lin.u0 + u[0], u[1])
        x = a @ x + b @ u + g @ (w_sd * rng.standard_normal(len(w_sd)))
    empirical = np.cov(np.array(errors).T)
    assert np.diag(empirical) == pytest.approx(np.diag(d['P']), rel=0.1)


# -- the EKF on valve events -------------------------------------------------------

CASES = (('hoffmann2003', 'lqr'), ('hoffmann2003', 'posflux'), ('peterson2006', 'posflux'))


@pytest.fixture(scope='module')
def events():
    """Nominal held-seat opening events, exact sensors, with their models."""
    out = {}
    for name, controller in CASES + (('chung2007', 'flatness'),):
        m = make_model(name)
        core = make_controller(controller, m, T, m.default_supply)
        out[name, controller] = (m, core, record_event(core, m, samples=250, settle=20))
    return out


@pytest.mark.parametrize('case', CASES + (('chung2007', 'flatness'),))
def test_ekf_tracks_a_noise_free_event(events, case):
    """Exact sensors: within micrometres of the truth over the whole event,
    release, flight, impact and seat; seated at the end."""
    m, _, rec = events[case]
    est = make_estimator('ekf', m, T)
    estimates, _ = replay(est, rec)
    dy = max(abs(e.y - y) for e, (y, _) in zip(estimates, rec.truth))
    dv = max(abs(e.v - v) for e, (_, v) in zip(estimates, rec.truth))
    assert dy < 2e-6
    assert dv < 0.02
    assert all(-m.y_seat <= e.y <= m.y_seat for e in estimates)
    if rec.truth[-1] == (-m.y_seat, 0.0):
        assert estimates[-1].seat == -1 and estimates[-1].v == 0.0


@pytest.mark.parametrize('case', CASES)
@pytest.mark.parametrize('trajectory', ['nominal+noise', 'closed loop'])
def test_ekf_meets_the_targets_under_noise(events, case, trajectory):
    """Default sensor noise, flux sensor fitted: position RMS <= 10 um and
    velocity RMS <= 0.02 m/s within 0.3 mm of the seat, over the samples of
    four seeded events, along the noise-free trajectory with noisy readings and
    along the one the controller flies on noisy readings; the position target
    also in every single event (a single slow touch-and-leave landing can
    exceed the velocity target: README, Estimation)."""
    m, core, rec = events[case]
    est = make_estimator('ekf', m, T)
    sq_y = sq_v = samples = 0.0
    for seed in (1, 2, 3, 4):
        if trajectory == 'closed loop':
            run = record_event(core, m, samples=250, settle=20, noise=True, seed=seed)
        else:
            run = add_noise(rec, Sensors(m, True, seed))
        s = score(replay(est, run)[0], run, m.y_seat, WINDOW)
        assert s.samples > 0 and s.y_rms <= TARGET_Y, (seed, s.y_rms)
        sq_y += s.y_rms ** 2 * s.samples
        sq_v += s.v_rms ** 2 * s.samples
        samples += s.samples
    assert math.sqrt(sq_y / samples) <= TARGET_Y
    assert math.sqrt(sq_v / samples) <= TARGET_V


def test_ekf_without_a_flux_sensor_and_on_a_closing_event(events):
    """Flux NaN on the wire: currents and voltages only; a closing event, seen
    mirrored like every core sees it, is estimated like the opening one."""
    m, core, _ = events['peterson2006', 'posflux']
    sensors = Sensors(m, True, 4, flux='none')
    est = make_estimator('ekf', m, T, sensors)
    for direction in ('open', 'close'):
        run = record_event(core, m, samples=250, settle=20, direction=direction, noise=True,
                           seed=4, flux='none')
        assert all(math.isnan(s.phi_l) for s in run.samples)
        s = score(replay(est, run)[0], run, m.y_seat, WINDOW)
        assert s.samples > 0 and s.y_rms <= TARGET_Y and s.v_rms <= TARGET_V


def test_augmented_states_and_interface():
    m = make_model('hoffmann2003')
    assert set(ESTIMATORS) == {'kalman', 'ekf'}
    with pytest.raises(ValueError, match='unknown estimator'):
        make_estimator('ukf', m, T)
    with pytest.raises(ValueError, match='unknown augmented'):
        make_estimator('ekf', m, T, augment=('bias',))
    est = make_estimator('ekf', m, T, augment=('resistance', 'force'))
    assert est.state_names == ('y', 'v', 'phi_l', 'phi_u', 'force', 'resistance')
    e = est.reset(m.seated_state(1, 105.4))
    assert e.seat == 1 and e.y == m.y_seat and e.phi_u > 0.0
    assert len(e.covariance) == 6 and e.covariance[0][0] == 0.0   # seated: y known
    assert e.covariance[4][4] == pytest.approx(20.0 ** 2)         # gas force prior


def test_resistance_state_learns_a_mismatched_coil(events):
    """Plant coil resistance 5 % above the model's, no flux sensor: the
    augmented resistance state finds it and keeps the position within target."""
    m, core, _ = events['peterson2006', 'posflux']
    plant = make_model('peterson2006')
    plant.r *= 1.05
    run = record_event(core, plant, samples=250, settle=20, noise=True, seed=5, flux='none')
    est = make_estimator('ekf', m, T, Sensors(m, flux='none'),
                         augment=('force', 'resistance'))
    estimates, _ = replay(est, run)
    s = score(estimates, run, m.y_seat, WINDOW)
    assert s.y_rms <= TARGET_Y and s.v_rms <= TARGET_V
    assert estimates[-1].state[-1] == pytest.approx(0.05, abs=0.02)
