"""Seed 001 flatness-based end-control (Chung, Koch, Lynch 2007) against its paper.

Misprints / inconsistencies of the paper met here:

* Eq. (11) closes a bracket too early: read literally it multiplies
  ``m y''' - A' - 2 y' F`` by ``[1/(C_2 - y) - f'/f]``; Eq. (14) has the
  bracket right (``2 y' F [...]`` inside), which the flux balance confirms.
* Eq. (14) prints ``k_2 y''`` (and a hatted ``y'``) where Eq. (13) has the
  tracking errors ``k_2 y~''``, ``k_1 y~'``.
* Sec. V's gains: ``k0 = 8e12 = (2e4)^3`` and ``k2 = 6e4 = 3 (2e4)`` are
  those of a triple pole at -2e4 1/s, whose ``k1`` would be 1.2e9; the
  printed ``k1 = 1.02248e9`` splits it into one real pole and a complex pair
  (still Hurwitz).  Probably a misprint of k1; the printed value is used.
* Sec. IV calls (22) the nonlinear inequality constraint; (22) is linear in
  the spline coefficients (A is linear), the nonlinear one is (24).
* Sec. VII's K_I unit "A/m^2" should be A/(m s) (see test_pi_current.py).
"""

import math

import control
import numpy as np
import pytest
from scipy.special import lambertw

from emv_controller.base import Feedforward, Sample
from emv_controller.closed_loop import simulate_event
from emv_controller.flat_trajectory import FlatMap, design_trajectory
from emv_controller.flatness import PAPER_GAINS, FlatnessController
from emv_plant.models import make_model
from emv_plant.simulator import Simulator

M = make_model('chung2007')
FLAT = FlatMap(M)
SUPPLY = M.default_supply           # Sec. VI: 42 V
PAPER_T = 2.0e-5                    # Sec. VI: 50 kHz
X0 = M.y_seat - 1.45e-3             # Eq. (15): x = 2.55 mm
DURATION = 1.84e-3                  # Sec. IV: t_f - t0


@pytest.fixture(scope='module')
def core():
    """The default core at the bench's 10 kHz."""
    return FlatnessController(M, 1.0e-4, SUPPLY)


@pytest.fixture(scope='module')
def paper_core():
    """Sec. V gains applied directly at the paper's 50 kHz."""
    return FlatnessController(M, PAPER_T, SUPPLY, sampled='direct', pole_scale=1.0)


@pytest.fixture(scope='module')
def landing(core):
    return simulate_event(core, M, sample_time=1.0e-4, samples=60, settle=5)


def _brunovsky_loop(k, ts):
    """Eq. (12) with the state feedback held over a sample (Appendix I, Eq. (30))."""
    sysd = control.sample_system(control.ss(np.diag([1.0, 1.0], 1), [[0.0], [0.0], [1.0]],
                                            np.eye(3), 0), ts, 'zoh')
    return sysd.A - sysd.B @ np.array([k])


def test_sec_v_gains_give_hurwitz_error_dynamics():
    """Eq. (12): all poles in the left half plane, settled well within t_f - t0.

    The printed gains give one real pole and a complex pair (-3.91e4 and
    -1.05e4 +- 0.98e4 j 1/s, damping 0.73), not the triple pole at -2e4 1/s
    that k0 and k2 point to (see the module docstring).
    """
    k0, k1, k2 = PAPER_GAINS
    poles = np.roots([1.0, k2, k1, k0])
    assert all(p.real < 0.0 for p in poles)
    assert sum(abs(p.imag) > 0.0 for p in poles) == 2
    assert 4.0 / min(-p.real for p in poles) < DURATION      # Sec. V: converge within 1.84 ms
    assert k0 == pytest.approx(2.0e4 ** 3) and k2 == pytest.approx(3 * 2.0e4)
    assert k1 != pytest.approx(3 * 2.0e4 ** 2, rel=0.1)


def test_sampled_paper_gains_need_the_50khz_rig():
    """The continuous gains held over a sample: stable at 50 kHz, unstable at 10 kHz."""
    assert max(abs(np.linalg.eigvals(_brunovsky_loop(PAPER_GAINS, PAPER_T)))) < 1.0
    assert max(abs(np.linalg.eigvals(_brunovsky_loop(PAPER_GAINS, 1.0e-4)))) > 1.0
    with pytest.raises(ValueError, match='unstable sampled loop'):
        FlatnessController(M, 1.0e-4, SUPPLY, sampled='direct', pole_scale=1.0)


def test_10khz_core_keeps_the_rigs_discrete_poles(core, paper_core):
    """Default: poles scaled with the rate, matched at 10 kHz = Sec. V's poles at 50 kHz."""
    rig = np.exp(np.roots([1.0, PAPER_GAINS[2], PAPER_GAINS[1], PAPER_GAINS[0]]) * PAPER_T)
    assert np.sort_complex(core.closed_loop().poles()) == pytest.approx(np.sort_complex(rig))
    assert paper_core.k == PAPER_GAINS


@pytest.mark.parametrize('which', ['core', 'paper_core'])
def test_closed_loop_for_the_ilc(which, request):
    """Discrete Eq. (12) loop: offset in, position out, unit DC gain, stable."""
    c = request.getfixturevalue(which)
    sys_d = c.closed_loop()
    assert sys_d.dt == c.sample_time and sys_d.ninputs == sys_d.noutputs == 1
    assert control.dcgain(sys_d) == pytest.approx(1.0)
    assert max(abs(sys_d.poles())) < 1.0


@pytest.mark.parametrize('x_mm', [2.55, 3.2, 3.9, 3.99])
@pytest.mark.parametrize('xd', [0.0, 1.0, 2.59])
@pytest.mark.parametrize('f_req', [20.0, 300.0, 1100.0])
def test_lambert_w_map_8c_inverts_the_force_3(x_mm, xd, f_req):
    """Eq. (8c): F(y, i_c) of the model equals m y'' - A(y, y'), with i_c >= 0."""
    x = x_mm * 1e-3
    xdd = (f_req + FLAT.a(x, xd)) / M.mass
    i = float(FLAT.current(x, xd, xdd))
    assert i > 0.0
    assert M.force(i, M.y_seat - x) == pytest.approx(M.mass * xdd - FLAT.a(x, xd), rel=1e-9)
    # the principal branch solves the same equation with a negative "current"
    g = float(FLAT.g(x, xd, xdd))
    w0 = lambertw(-g / math.e, 0).real
    assert -(w0 + 1.0) / FLAT.f(x) <= 0.0


def _flux_balance_voltage(model, spline, t):
    """v = d lambda / dt + R i along x_d (Eq. (5)), lambda from the model's flux law."""
    h = 1e-8
    flat = FlatMap(model)

    def flux(tt):
        z = [spline(tt, nu) for nu in range(3)]
        i = flat.current(*z)
        return np.array([model.flux_from_current(a, model.y_seat - b) for a, b in zip(i, z[0])])
    i = flat.current(*(spline(t, nu) for nu in range(3)))
    return (flux(t + h) - flux(t - h)) / (2.0 * h) + model.r_c * i


@pytest.mark.parametrize('l_0', [0.0, 1.0e-5])
def test_eq11_is_the_flux_balance(core, l_0):
    """Eq. (11) (with Eq. (14)'s bracket; plus l_0 di/dt) equals Eq. (5) along x_d.

    The literal bracket of Eq. (11) does not (misprint, module docstring).
    """
    model = make_model('chung2007', l_0=l_0)
    flat = FlatMap(model)
    sp = core.trajectory.spline
    t = np.linspace(0.02, 0.98, 25) * DURATION
    x, xd, xdd, x3 = (sp(t, nu) for nu in range(4))
    v = flat.voltage(x, xd, xdd, x3)
    assert v == pytest.approx(_flux_balance_voltage(model, sp, t), rel=1e-4, abs=1e-3)
    i = flat.current(x, xd, xdd)
    f, fp = flat.f(x), flat.fp(x)
    literal = (f / (i * fp) * (M.mass * x3 + M.k_s * xd + M.b * xdd - 2 * xd * flat.force(x, i))
               * (1 / (M.c2 - x) - fp / f) + M.r_c * i)
    assert np.max(np.abs(literal - v)) > 10.0


def _check_constraints(traj, v0):
    """Eqs. (15)-(24) at 2001 points; the spline is Eq. (25)'s."""
    sp, tf = traj.spline, traj.duration
    assert tf == pytest.approx(DURATION)
    assert sp.k == 4                                             # order 5 (quartic)
    knots = np.unique(sp.t)
    assert knots == pytest.approx(np.linspace(0.0, tf, 6), abs=1e-15)   # 6 even simple knots
    assert list(sp.t).count(0.0) == 5 and len(sp.t) == 6 + 2 * 4
    t = np.linspace(0.0, tf, 2001)
    x, xd, xdd, x3 = (sp(t, nu) for nu in range(4))
    assert x[0] == pytest.approx(2.55e-3, abs=1e-12)                # (15)
    assert x[-1] == pytest.approx(4.0e-3, abs=1e-12)                # (16)
    assert xd[0] == pytest.approx(v0, abs=1e-9)                     # (17)
    assert xd[-1] <= 0.1 + 1e-12                                    # (18)
    # (19) is imposed on a grid (Sec. IV discretises); between its points to 0.1 mm/s
    assert xd.min() >= -1e-4
    a0 = (M.force(8.9, M.y_seat - x[0]) - M.k_s * x[0] - M.b * xd[0]) / M.mass
    assert xdd[0] == pytest.approx(a0, rel=1e-9)                   # (20)
    assert xdd[-1] == pytest.approx(0.0, abs=1e-6)                  # (21)
    assert np.all(xdd > -(M.k_s * x + M.b * xd) / M.mass)           # (22)
    i = FLAT.current(x, xd, xdd)
    assert np.all(np.isfinite(i)) and i[0] == pytest.approx(8.9, rel=1e-9)   # (23), (8c)
    v = _flux_balance_voltage(M, sp, t[1:-1])
    assert np.all(np.abs(v) <= SUPPLY)                              # (24)


def test_papers_feasibility_problem_is_solved():
    """Sec. IV exactly: 2.55 mm, 2.59 m/s, 8.9 A, 1.84 ms, |v| <= 42 V."""
    _check_constraints(design_trajectory(FLAT, X0, 2.59, 8.9, DURATION, 0.1, SUPPLY), 2.59)


def test_core_trajectory_meets_15_to_24(core):
    """The core's plan, from the speed its preset delivers at 2.55 mm (above free flight)."""
    assert 2.59 < core.v0 < 2.7
    _check_constraints(core.trajectory, core.v0)
    with pytest.raises(ValueError, match='infeasible'):
        design_trajectory(FLAT, X0, 2.9, 8.9, DURATION, 0.1, SUPPLY)


def test_other_force_laws_are_refused():
    with pytest.raises(ValueError, match='Eq. \\(1\\)'):
        FlatnessController(make_model('hoffmann2003'), 1.0e-4, 42.0)


def test_preset_delivers_the_planned_start(paper_core):
    """Sec. IV: the open-loop phase brings the armature to (15), (17), (23)."""
    res = simulate_event(paper_core, M, sample_time=PAPER_T, samples=200)
    k = paper_core.switch_index
    row = res.trace[k]
    assert row['phase'] == 'feedback' and res.trace[k - 1]['phase'] == 'preset'
    assert res.trace[0]['phase'] == 'release' and res.trace[0]['u_l'] == 0.0
    assert -row['y'] == pytest.approx(2.55e-3, abs=abs(row['v']) * PAPER_T)
    assert -row['v'] == pytest.approx(paper_core.v0, abs=0.02)
    assert row['i_c'] == pytest.approx(8.9, rel=0.03)


def _report(name, res):
    print(f'{name}: impact {res.contact.v:+.4f} m/s, travel {res.travel_time * 1e3:.3f} ms')


def _assert_soft_landing(res, core, seat=-1):
    assert res.contact is not None and res.contact.seat == seat
    assert abs(res.contact.v) < 0.1                       # Sec. I; paper: 0.11 / 0.097 m/s
    assert res.travel_time < 4.5e-3                       # Sec. I: about 4 ms
    assert res.simulator.seat == seat and core.phase == 'landed'   # held after landing
    releasing = 'u_u' if seat < 0 else 'u_l'      # released at t = 0: no current to drive
    assert all(max(abs(r['u_l']), abs(r['u_u'])) <= SUPPLY and r[releasing] == 0.0
               for r in res.trace)


def test_lands_softly_at_10khz(core, landing):
    _report('flatness 10 kHz', landing)
    _assert_soft_landing(landing, core)


def test_lands_softly_with_sec_v_gains_at_50khz(paper_core):
    res = simulate_event(paper_core, M, sample_time=PAPER_T, samples=300, settle=25)
    _report('flatness 50 kHz, Sec. V gains', res)
    _assert_soft_landing(res, paper_core)


def test_lands_softly_with_ewma_acceleration_at_50khz():
    """Sec. V's estimator: Kalman velocity and EWMA acceleration in Eq. (14)."""
    c = FlatnessController(M, PAPER_T, SUPPLY, acceleration='ewma')
    res = simulate_event(c, M, sample_time=PAPER_T, samples=300, settle=25)
    _report('flatness 50 kHz, EWMA acceleration', res)
    _assert_soft_landing(res, c)


def test_sec_v_perturbed_start_lands_at_or_below_0_1_m_s(core):
    """Sec. V: end-control started at x(t0) = 2.53 mm, v(t0) = 2.58 m/s (the plan:
    2.55 mm and its v0, 8.9 A) still lands at or below 0.1 m/s.

    Holds for this core at 10 kHz (its v0 is the preset's 2.63 m/s).  Not so
    on this model with the paper's own combination (Sec. V gains at 50 kHz,
    or v0 = 2.59 m/s at 10 kHz): 0.15-0.19 m/s from the same start.
    """
    sim = Simulator(M, 1.0e-4, 'closed')
    sim.state = [-2.53e-3, -2.58, 8.9, 0.0]     # wire frame: y, v, i_l, i_u (chung2007)
    sim.seat = 0
    core.start()
    core.filter.reset(2.53e-3, 2.58)            # catch frame, converged like the paper's
    contact = None
    for k in range(100):
        s = sim.state
        (i_l, i_u), (phi_l, phi_u) = M.currents(s), M.fluxes(s)
        u = core.update(Sample(k, sim.t, s[0], i_l, i_u, phi_l, phi_u))
        hits = [c for c in sim.step(*u) if c.seat == -1]
        contact = contact or (hits[0] if hits else None)
    assert contact is not None and abs(contact.v) <= 0.1
    assert core.phase == 'landed' and sim.seat == -1
    assert contact.t < 4.0e-3 - 1.45e-3 / 2.58                # inside the 4 ms travel


def test_closing_mirrors_opening(core, landing):
    res = simulate_event(core, M, sample_time=1.0e-4, samples=60, settle=5, direction='close')
    _assert_soft_landing(res, core, seat=1)
    assert res.contact.v == pytest.approx(-landing.contact.v, rel=1e-9)
    assert res.travel_time == pytest.approx(landing.travel_time, rel=1e-9)


def test_feedforward_of_its_own_preset_and_reference_changes_nothing(core, landing):
    """``Feedforward``: u_pre samples until the switch, y_r from the switch on."""
    k = core.switch_index
    ff = Feedforward([r['u_l'] for r in landing.trace[:k]],
                     [r['y_d'] for r in landing.trace[k:] if r['phase'] == 'feedback'])
    res = simulate_event(core, M, sample_time=1.0e-4, feedforward=ff, samples=60, settle=5)
    assert res.contact.v == pytest.approx(landing.contact.v, rel=1e-9)
    # a reference 20 um short of the seat lands later, one 20 um beyond it earlier
    times = []
    for off in (-2e-5, 2e-5):
        shifted = Feedforward([], [y + off for y in ff.y_r] + [-M.y_seat + off])
        res = simulate_event(core, M, sample_time=1.0e-4, feedforward=shifted, samples=80)
        assert res.trace[k + 3]['y_r'] == pytest.approx(res.trace[k + 3]['y_d'] + off)
        times.append(res.contact.t)
    assert times[0] < landing.contact.t < times[1]
