"""Seed 000 inner loop: LQR + Tustin observer (Sec. V)."""

import cmath

import numpy as np
import pytest

from emv_controller.base import Feedforward
from emv_controller.closed_loop import simulate_event
from emv_controller.lqr_observer import LQRObserverController, desired_trajectory
from emv_plant.models import make_model

MODEL = make_model('hoffmann2003')
# Sec. V prints the observer poles, "four times faster than the resulting poles
# of the closed loop system"
OBSERVER_POLES_PRINTED = sorted([-4453 + 5615j, -4453 - 5615j, -5452], key=lambda p: p.imag)


@pytest.fixture(scope='module')
def lqr():
    return LQRObserverController(MODEL, 1e-4, 200.0)


def test_lqr_q_identity_r_one_gives_the_printed_observer_poles(lqr):
    """With A21 = -150000 (not the printed +150000) LQR(Q = I, r = 1) on the
    contact-point linearisation reproduces the printed observer poles / 4."""
    got = sorted(4.0 * lqr.closed_loop_poles, key=lambda p: p.imag)
    assert np.allclose(got, OBSERVER_POLES_PRINTED, atol=1.0)


def test_observer_poles_placed_four_times_the_closed_loop(lqr):
    lin = lqr.lin
    eig = np.linalg.eigvals(lin.A - lqr.L @ lin.C)
    assert np.allclose(sorted(eig, key=lambda p: p.imag),
                       sorted(4.0 * lqr.closed_loop_poles, key=lambda p: p.imag), rtol=1e-6)


def test_observer_is_tustin_discretised(lqr):
    ts = 1e-4
    expected = [(1 + p * ts / 2) / (1 - p * ts / 2) for p in lqr.observer_poles]
    got = np.linalg.eigvals(lqr.observer.A)
    assert np.allclose(sorted(got, key=cmath.phase), sorted(expected, key=cmath.phase), atol=1e-9)


def test_closed_loop_for_the_ilc_is_stable_with_unit_dc_gain(lqr):
    cl = lqr.closed_loop()
    assert cl.dt == pytest.approx(1e-4)
    assert max(abs(cl.poles())) < 1.0
    assert cl.dcgain() == pytest.approx(1.0, rel=1e-9)


def test_desired_trajectory_eq9():
    y_seat, y_fb, v_fb = 4e-3, -3.7e-3, -1.5
    assert desired_trajectory(y_fb, v_fb, y_seat, 0.0) == pytest.approx(y_fb)
    h = 1e-9   # smooth continuation: slope v_fb at the switch
    assert (desired_trajectory(y_fb, v_fb, y_seat, h) - y_fb) / h == pytest.approx(v_fb, rel=1e-5)
    assert desired_trajectory(y_fb, v_fb, y_seat, 5e-3) == pytest.approx(-y_seat, abs=1e-12)


def test_switches_at_minus_3_70_mm_and_lands(lqr):
    r = simulate_event(lqr, MODEL, samples=80)
    assert r.contact is not None and r.contact.seat == -1
    assert lqr.switch_index is not None and lqr.y_fb <= -3.70e-3
    before = r.trace[lqr.switch_index - 1]
    assert before['phase'] == 'preset' and before['y_hat'] > -3.70e-3
    assert all(row['u_u'] == 0.0 for row in r.trace)       # released at t = 0: no current


def test_a_preset_voltage_exists_that_lands_softly_in_about_4_ms(lqr):
    """What the ILC learns (Sec. VI): some constant U_pre below the equilibrium
    voltage gives a soft landing (< 0.1 m/s) within the paper's ~3.5-4.5 ms."""
    soft = []
    for u_pre in np.arange(60.0, 111.0, 5.0):
        r = simulate_event(lqr, MODEL, feedforward=Feedforward([u_pre], []), samples=80)
        if r.contact and abs(r.contact.v) < 0.1 and 3.5e-3 < r.travel_time < 4.5e-3:
            soft.append(u_pre)
    assert soft


def test_closing_is_the_mirror_image_of_opening(lqr):
    ff = Feedforward([80.0], [])
    opening = simulate_event(lqr, MODEL, feedforward=ff, samples=80)
    closing = simulate_event(lqr, MODEL, feedforward=ff, direction='close', samples=80)
    assert closing.contact.seat == 1
    assert closing.contact.t == pytest.approx(opening.contact.t, rel=1e-9)
    assert closing.contact.v == pytest.approx(-opening.contact.v, rel=1e-6)


def test_designs_from_the_model_it_is_given():
    other = LQRObserverController(make_model('peterson2006'), 1e-4, 180.0)
    assert other.u_eq == pytest.approx(1.56, abs=0.01)     # holds 632 N at the seat
    assert not np.allclose(other.K, LQRObserverController(MODEL, 1e-4, 200.0).K)


def test_an_armature_turning_back_before_y_fb_is_caught():
    """From a held seat on peterson2006 the release takes 1.6 ms (the holding
    flux against the 180 V supply) and the armature turns back 2 um short of
    the -3.70 mm switch: as printed (feedback only from Y <= Y_fb) the event
    never switches and the armature swings on.  With ``turn_switch`` the
    feedback starts at the turning point and lands it."""
    m = make_model('peterson2006')
    for turn, lands in ((False, False), (True, True)):
        c = LQRObserverController(m, 1e-4, m.default_supply, turn_switch=turn)
        res = simulate_event(c, m, samples=200, held=True)
        assert (res.contact is not None and res.contact.seat == -1) is lands
        if lands:
            assert c.y_fb > c.y_switch and c.v_fb >= 0.0
        else:
            assert c.switch_index is None
