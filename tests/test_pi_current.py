"""Seed 001 Sec. VII PI current end-control (Chung, Koch, Lynch 2007) against its paper.

Misprints / gaps of Sec. VII met here:

* K_I is printed in "A/m^2"; the integral of a position error is in m s, so
  the unit is A/(m s).
* ``i_pi = K_p y~ + K_I int y~`` with Sec. III's ``y~ = y - y_d`` (y towards
  the catching coil) raises the attracting current when the armature runs
  ahead: positive position feedback.  The physical sign is the lag
  ``y_d - y`` (with the printed gains the difference is small in landing
  velocity: the PI term is weak, see below).
* With K_p = 2500 A/m the law cannot carry the armature by itself (2.5 A per
  mm of error, the spring needs 1.8 A at the seat and far more force per
  ampere than the gap gives): the paper must add an open-loop current it
  does not print; the core adds Eq. (8c)'s current along the desired
  trajectory.
* The paper reports 0.12 m/s (experiment, mean of 50); the simulated core
  lands at 50 kHz and at 10 kHz (the numbers are printed by the tests).
"""


import numpy as np
import pytest
from scipy.integrate import solve_ivp

from emv_controller.closed_loop import simulate_event
from emv_controller.pi_current import PICurrentController
from emv_plant.models import make_model

M = make_model('chung2007')
SUPPLY = M.default_supply
PAPER_T = 2.0e-5                  # Sec. VI: 50 kHz
KP, KI = 2500.0, 350.0            # Sec. VII


@pytest.fixture(scope='module')
def pi():
    return PICurrentController(M, PAPER_T, SUPPLY)


@pytest.fixture(scope='module')
def landing(pi):
    return simulate_event(pi, M, sample_time=PAPER_T, samples=300, settle=25)


def test_printed_gains_alone_cannot_hold_the_armature():
    """A current of K_p times the gap (seat reference) pulls with less than the
    spring at every gap of the end-control; K_I adds milliamperes."""
    for n in range(1, 170):
        gap = n * 1e-5                                  # 10 um .. 1.69 mm (Sec. VII start)
        spring = M.k_s * (M.y_seat - gap)               # spring force to beat there
        assert M.force(KP * gap, gap) < 0.05 * spring
    assert KI * 1.69e-3 * 2e-3 < 1e-2                   # gap x end-control time, in A


def test_printed_kp_cannot_stiffen_the_approach(pi):
    """Near the seat the magnetic force's negative stiffness dF/dx exceeds what
    the P term adds, K_p dF/di: a lagging armature stalls (it lands when ahead)."""
    tr = pi.trajectory
    for t in np.linspace(0.6, 1.0, 21) * tr.duration:
        x, i = float(tr.spline(t)), tr.current(t)
        gap, h = M.y_seat - x, 1e-8
        df_dx = (M.force(i, gap - h) - M.force(i, gap + h)) / (2 * h)
        df_di = (M.force(i + 1e-6, gap) - M.force(i - 1e-6, gap)) / 2e-6
        if gap < 0.3e-3:
            assert KP * df_di < 0.1 * df_dx


def test_pi_without_current_feedforward_does_not_land():
    c = PICurrentController(M, PAPER_T, SUPPLY, current_feedforward=False)
    res = simulate_event(c, M, sample_time=PAPER_T, samples=300)
    assert res.contact is None or res.simulator.seat != -1


def test_error_sign_pulls_a_lagging_armature(pi):
    """More current than the open-loop one when behind the reference, less when ahead:
    more current pulls harder (dF/di > 0), so the lag y_d - y is the restoring sign."""
    gap = M.y_seat - pi.x0
    assert M.force(8.9 + 1e-3, gap) > M.force(8.9, gap)
    pi.start()
    tau = 0.5e-3
    ref = pi.trajectory.at(tau)
    i_d = pi.trajectory.current(tau)
    for lag, more in ((1e-4, True), (-1e-4, False)):
        pi.start()
        pi.feedback(tau, ref[0] - lag, ref[1], ref[2], i_d, ref, 0.0)
        assert (pi.i_cmd > i_d) is more
        assert pi.i_cmd - i_d == pytest.approx(KP * lag, rel=1e-3)
    pi.start()


def test_inner_current_loop_has_the_designed_bandwidth(pi):
    """On the model's coil (armature held at the start, Eq. (6) integrated over
    each held sample) the current error shrinks by about ``1 - w_c T`` per sample."""
    ts, y = pi.sample_time, -pi.x0
    tau = 2.0 * pi.trajectory.duration              # past t_f: a constant command
    ref = pi.trajectory.at(tau)
    pi.start()
    i, errors = 8.9, []
    for _ in range(4):
        u = pi.feedback(tau, pi.x0, 0.0, 0.0, i, ref, 0.0)
        errors.append(pi.i_cmd - i)
        sol = solve_ivp(lambda t, c: [M.derivatives([y, 0.0, c[0], 0.0], u, 0.0, 0.0)[2]],
                        (0.0, ts), [i], rtol=1e-10, atol=1e-12)
        i = float(sol.y[0, -1])
    pi.start()
    assert abs(errors[0]) > 1.0
    for a, b in zip(errors, errors[1:]):
        assert b / a == pytest.approx(1.0 - pi.w_c * ts, abs=0.05)


def _assert_lands(res, core, seat=-1):
    assert res.contact is not None and res.contact.seat == seat
    assert res.simulator.seat == seat and core.phase == 'landed'
    assert all(max(abs(r['u_l']), abs(r['u_u'])) <= SUPPLY for r in res.trace)


def test_pi_lands_at_50khz(pi, landing):
    """Paper (experiment): 0.12 m/s; in simulation it lands softly."""
    print(f'PI 50 kHz: impact {landing.contact.v:+.4f} m/s, '
          f'travel {landing.travel_time * 1e3:.3f} ms')
    _assert_lands(landing, pi)
    assert abs(landing.contact.v) < 0.1
    assert landing.travel_time < 4.5e-3


def test_pi_lands_at_10khz():
    """At the bench's rate it lands (the coil may lift it once by some um before
    holding it); the number is reported, not asserted (the paper's PI: 0.12 m/s)."""
    c = PICurrentController(M, 1.0e-4, SUPPLY)
    res = simulate_event(c, M, sample_time=1.0e-4, samples=80, settle=15)
    print(f'PI 10 kHz: impact {res.contact.v:+.4f} m/s, travel {res.travel_time * 1e3:.3f} ms')
    _assert_lands(res, c)


def test_closing_mirrors_opening(pi, landing):
    res = simulate_event(pi, M, sample_time=PAPER_T, samples=300, settle=25, direction='close')
    _assert_lands(res, pi, seat=1)
    assert res.contact.v == pytest.approx(-landing.contact.v, rel=1e-9)
    assert res.travel_time == pytest.approx(landing.travel_time, rel=1e-9)


def test_a_landed_armature_stays_on_the_seat():
    """The trajectory ends on the seat with the current that just balances the
    spring; below the holding current within ``catch_gap`` of the seat the
    armature touched and fell off again (the printed gains cannot pull it
    back).  With the floor it is still seated 10 ms after the impact."""
    for gap, stays in ((0.0, False), (0.3e-3, True)):
        c = PICurrentController(M, 1.0e-4, SUPPLY, catch_gap=gap)
        res = simulate_event(c, M, sample_time=1.0e-4, samples=150)
        assert res.contact is not None and res.contact.seat == -1
        assert (res.simulator.seat == -1 and abs(res.trace[-1]['y'] + M.y_seat) < 1e-9) is stays


@pytest.mark.parametrize('controller', ['flatness', 'pi'])
def test_preset_placed_by_position_from_a_held_seat(controller):
    """From a held seat the armature leaves later and slower than from zero flux
    (the release at -42 V takes about 1.8 ms); with the paper's plan the
    preset starts where the plan finds the armature at ``t_on``, not at
    ``t_on``.  Flatness then lands softly; the PI, with the paper's weak
    gains, lags its reference and stalls short of the seat (hence its held
    plan, next test)."""
    from emv_controller.registry import make_controller
    c = make_controller(controller, M, 1.0e-4, SUPPLY, held_plan=False)
    res = simulate_event(c, M, sample_time=1.0e-4, samples=150, settle=5, held=True)
    onset = next(r for r in res.trace if r['u_l'] > 0.0)
    assert -onset['y'] == pytest.approx(c.x_on, abs=0.1e-3 + abs(onset['v']) * 1.0e-4)
    assert res.trace[0]['i_u'] > 1.0 and onset['k'] > 20        # later than t_on = 2 ms
    if controller == 'flatness':
        assert res.contact is not None and abs(res.contact.v) < 0.1
    else:
        assert res.contact is None


def test_held_plan_lands_the_pi_from_a_held_seat():
    """Demagnetising the holding coil costs the armature energy, so the held
    plan sees it slower at mid-stroke and pulls earlier; from a held seat the
    core picks that plan and lands (and stays), from zero flux it picks the
    paper's and runs exactly as without a held plan."""
    c = PICurrentController(M, 1.0e-4, SUPPLY)
    paper, held = c.plans
    assert held.v_sel < paper.v_sel and held.x_on < paper.x_on
    assert held.trajectory.result.x[-1] <= SUPPLY                 # Eq. (24) at the design
    res = simulate_event(c, M, sample_time=1.0e-4, samples=250, held=True)
    assert c.plan is held
    onset = next(r for r in res.trace if r['u_l'] > 0.0)
    assert -onset['y'] == pytest.approx(held.x_on, abs=0.1e-3 + abs(onset['v']) * 1.0e-4)
    assert res.contact is not None and res.contact.seat == -1
    assert res.simulator.seat == -1                               # still seated at the end
    print(f'pi from a held seat: {res.contact.v:+.3f} m/s, {res.travel_time * 1e3:.2f} ms')
    zero = simulate_event(c, M, sample_time=1.0e-4, samples=100)
    assert c.plan is paper
    alone = simulate_event(PICurrentController(M, 1.0e-4, SUPPLY, held_plan=False), M,
                           sample_time=1.0e-4, samples=100)
    assert zero.contact == alone.contact


@pytest.mark.xfail(strict=True, reason='from a held seat the PI on its held plan lands at about '
                   '0.27 m/s: the open-loop current of the trajectory carries the armature and '
                   'the printed gains correct little (README)')
def test_pi_from_a_held_seat_lands_within_eq_18():
    """Eq. (18)'s landing bound, 0.1 m/s, from the bench's normal start."""
    c = PICurrentController(M, 1.0e-4, SUPPLY)
    res = simulate_event(c, M, sample_time=1.0e-4, samples=250, held=True)
    assert res.contact is not None and abs(res.contact.v) <= 0.1
