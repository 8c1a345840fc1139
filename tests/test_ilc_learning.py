"""Seed 000 Sec. VI: lifted model, decoupling learning laws and the per-direction learner.

Misprints / inconsistencies of seed 000 found on the way (details in the tests):

* Eq. (16) and the limit after it print the denominator ``1 - s_i - e_i sigma_i``;
  the fixed point of Eq. (14) is ``e_i mu_i / (1 - s_i + e_i sigma_i)`` (with
  ``s_i = 1`` the printed form gives ``-mu_i / sigma_i``, the wrong sign, against
  the paper's own next line ``-> mu_i / sigma_i``).
* Sec. VI-B: the transpose law needs only ``c > sigma_0^2 / 2``; "c >= sigma_0^2
  must hold" is sufficient, not necessary.
* Sec. VI-C: ``T_r = (L_f + 0.5 dL_f) / R`` lies outside the coil's own
  inductance range ``[L_f - dL_f, L_f]``; ``L_f - 0.5 dL_f`` (the midpoint) fits
  "averaged reluctance".
* Fig. 10's desired pair (V_c = 0.023 m/s, 3.25 ms) cannot come from Eq. (9)
  with the Sec. IV switch at -3.70 mm (see test_eq9_...).
"""

import math
import signal

import control
import numpy as np
import pytest

from emv_controller.base import Feedforward
from emv_controller.closed_loop import simulate_event
from emv_controller.lqr_observer import LQRObserverController
from emv_ilc.learning import (ConvergenceError, CycleData, Decoupling, Eq9Planner,
                              HermitePlanner, ILCLearner, Lifting, TrustRegion, Update,
                              decoupling_law)
from emv_ilc.lifted import (averaged_time_constant, convolution_matrix, flux_impulse,
                            flux_response, lifted_model, markov_parameters, paper_time_constant,
                            simulated_flux_response)
from emv_plant.models import make_model

TS = 1e-4
MODEL = make_model('hoffmann2003')


@pytest.fixture(scope='module')
def lqr():
    return LQRObserverController(MODEL, TS, 200.0)


def _toy_loop():
    """A stable, well-conditioned 3-state discrete loop y_r -> y (state 2 = 'coil')."""
    a = np.array([[0.5, 0.0, 0.2], [0.1, 0.3, 0.0], [0.0, 0.0, 0.6]])
    return control.ss(a, [[0.5], [0.0], [0.0]], [[1.0, 0.0, 0.0]], 0.0, TS)


# -- lifted model ----------------------------------------------------------------

def test_discrete_impulse_response_is_scaled_by_one_over_dt(lqr):
    """python-control's discrete impulse has unit area (height 1/dt); the
    Markov parameters C A^(k-1) B are dt times its output."""
    cl = lqr.closed_loop()
    a, b, c = (np.asarray(m) for m in (cl.A, cl.B, cl.C))
    by_hand = [0.0] + [(c @ np.linalg.matrix_power(a, k - 1) @ b).item() for k in range(1, 12)]
    raw = np.ravel(control.impulse_response(cl, timepts=np.arange(12) * TS).outputs)
    assert np.allclose(raw[1:], np.array(by_hand[1:]) / TS, rtol=1e-9)
    assert np.allclose(markov_parameters(cl, 12), by_hand, rtol=1e-9, atol=1e-18)


def test_lifted_model_reproduces_the_linear_closed_loop(lqr):
    """Eq. (19): y = P_yr y_r + p_phi phi_fb for the closed loop's own simulation."""
    cl, n = lqr.closed_loop(), 15
    rng = np.random.default_rng(1)
    y_r = rng.normal(0.0, 1e-4, n)
    x0 = np.zeros(cl.nstates)
    x0[2] = 0.01                                   # flux deviation at the switch
    t = np.arange(n + 1) * TS
    sim = control.forced_response(cl, t, np.append(y_r, 0.0), initial_state=x0)
    y = np.ravel(sim.outputs)[1:]
    p_yr = convolution_matrix(markov_parameters(cl, n + 1), n)
    assert np.allclose(p_yr @ y_r + 0.01 * flux_response(cl, n), y, rtol=1e-9, atol=1e-15)


def test_flux_impulse_is_the_zoh_first_order_circuit():
    """Eq. (20): h_phi = [h[M-N] .. h[1]] of T_r / (s T_r + 1) under a ZOH."""
    tr, n = 1.47e-3, 30
    h = flux_impulse(tr, TS, n)
    a = math.exp(-TS / tr)
    assert h[-1] == pytest.approx(tr * (1.0 - a), rel=1e-9)          # h[1]
    assert h[0] == pytest.approx(tr * (1.0 - a) * a ** (n - 1), rel=1e-9)
    # a constant voltage over the window: the ZOH step response at n samples
    assert h.sum() == pytest.approx(tr * (1.0 - a ** n), rel=1e-9)


def test_printed_time_constant_is_outside_the_inductance_range():
    """Sec. VI-C misprint: (L_f + 0.5 dL_f) / R exceeds L_f / R, the largest
    L / R of the coil; the generic averaged-reluctance value lies inside."""
    m = MODEL
    lo, hi = (m.l_f - m.dl_f) / m.resistance, m.l_f / m.resistance
    assert paper_time_constant(m) > hi
    for name in ('hoffmann2003', 'peterson2006'):
        tr, gain = averaged_time_constant(make_model(name))
        assert gain == pytest.approx(1.0)                     # flux states
        assert 0.0 < tr
    tr, _ = averaged_time_constant(m)
    assert lo < tr < (m.l_f - 0.5 * m.dl_f) / m.resistance    # mostly wide gaps


# -- learning laws on a linear lifted system -------------------------------------

def _matrix(n, m, sigmas, seed=0):
    rng = np.random.default_rng(seed)
    left = np.linalg.qr(rng.normal(size=(n, n)))[0]
    right = np.linalg.qr(rng.normal(size=(m, m)))[0]
    return left @ np.hstack([np.diag(sigmas), np.zeros((n, m - n))]) @ right.T, right


@pytest.mark.parametrize('law', ['paper', 'transpose', 'pinv'])
def test_laws_converge_to_the_minimum_norm_input(law):
    """Eqs. (12)-(18): u -> R [Sigma^-1; 0] L^T y_d = P^+ y_d, null space -> 0."""
    n, m = 6, 10
    p, right = _matrix(n, m, np.linspace(1.0, 0.3, n))
    s, e, report = decoupling_law(p, law)
    assert report.ok and report.rank == n
    y_d = np.random.default_rng(2).normal(size=n)
    u = np.random.default_rng(3).normal(size=m)          # starts with null-space parts
    for _ in range(200):
        u = s @ u + e @ (y_d - p @ u)
    assert np.allclose(u, np.linalg.pinv(p) @ y_d, atol=1e-9)
    assert np.allclose(right[:, n:].T @ u, 0.0, atol=1e-12)


def test_paper_law_rates_are_one_minus_sigma_ratio():
    """Sec. VI-B: with e_i = 1/sigma_0, s_i = 1 the rate is 1 - sigma_i / sigma_0."""
    p, _ = _matrix(5, 8, [2.0, 1.0, 0.5, 0.2, 0.1])
    report = decoupling_law(p, 'paper')[2]
    assert np.allclose(report.rates[:5], 1.0 - report.sigma / report.sigma[0])
    assert np.allclose(report.rates[5:], 0.0)


def test_fixed_point_of_eq14_has_plus_in_its_denominator():
    """Eq. (16) misprint: nu* = e mu / (1 - s + e sigma), not / (1 - s - e sigma)."""
    s_i, e_i, sigma, mu = 0.9, 0.5, 1.2, 0.7
    nu = 0.0
    for _ in range(500):
        nu = (s_i - e_i * sigma) * nu + e_i * mu
    assert nu == pytest.approx(e_i * mu / (1.0 - s_i + e_i * sigma))
    assert nu != pytest.approx(e_i * mu / (1.0 - s_i - e_i * sigma))


def test_convergence_condition_rejects_a_bad_gain():
    p, _ = _matrix(4, 6, [1.0, 0.8, 0.5, 0.1])
    with pytest.raises(ConvergenceError) as bad:
        decoupling_law(p, 'paper', gain=3.0)              # |1 - 3 sigma_i/sigma_0| > 1
    assert bad.value.report.failing == (0, 1)
    assert 'direction(s) [0, 1]' in str(bad.value)
    # transpose law: c > sigma_0^2 / 2 suffices (the paper asks c >= sigma_0^2)
    assert decoupling_law(p, 'transpose', c=0.51)[2].ok
    report = decoupling_law(p, 'transpose', c=0.45, check='report')[2]
    assert not report.ok and report.failing == (0,)


# -- the learner on a linear plant -------------------------------------------------

K_FB, N, M = 40, 8, 18


def _linear_learner(**options):
    lr = ILCLearner(_toy_loop(), TS, N, M, 1.0e-3, y_seat=4e-3, u_eq=100.0, supply=200.0,
                    planner=lambda y_fb, v_fb, t_fb, t: -4e-3 + 1e-4 * np.cos(t / 1e-3),
                    after_contact='measured', **options)
    return lr


def _linear_cycle(lr, ff, offset, k_fb=K_FB, **fields):
    """One 'event' of the lifted linear plant y = P u + offset around the switch."""
    u_pre, y_r = ff
    u_l = [u_pre[min(max(k, 0), len(u_pre) - 1)] for k in range(k_fb - (M - N), k_fb)]
    y_d = lr.desired(-3.7e-3, -1.0, k_fb)
    y_r = [y_r[min(j, len(y_r) - 1)] for j in range(N)] if y_r else list(y_d)
    u = np.concatenate([np.array(u_l) - lr.u_eq, np.array(y_r) + 4e-3])
    y = -4e-3 + lr.lifted.P @ u + offset
    data = dict(y=[-3.7e-3] + list(y), k_fb=k_fb, y_fb=-3.7e-3, v_fb=-1.0, v_c=-0.1,
                landed=True, k_c=k_fb + 1)
    data.update(fields)
    return CycleData(**data), u


def test_learner_converges_to_the_scaled_minimum_norm_input():
    """On y = P u + d the learner reaches u* = D (P D)^+ (y_d - d) (Eq. (18) in the
    scaled coordinates), with the issued lists as Feedforward expects them."""
    lr = _linear_learner()
    offset = 2e-5 * np.ones(N)
    ff = lr.feedforward()
    for _ in range(400):
        cycle, u = _linear_cycle(lr, ff, offset)
        ff, info = lr.update(cycle)
    d = np.concatenate([np.full(M - N, lr.voltage_scale), np.ones(N)])
    y_d = lr.desired(-3.7e-3, -1.0, K_FB) + 4e-3
    u_star = d * (np.linalg.pinv(lr.lifted.P * d) @ (y_d - offset))
    _, u = _linear_cycle(lr, ff, offset)
    assert np.allclose(u, u_star, rtol=1e-6, atol=1e-12)
    assert info['rms'] < 1e-12 and not info['fell_back']
    assert len(ff[0]) == K_FB and ff[0][0] == ff[0][K_FB - (M - N)]   # first value holds
    assert ff[1][-1] == -4e-3                                         # ends on the seat


def test_without_scaling_the_preset_is_never_learned(lqr):
    """Issue 4 pitfall: in SI units the preset block's singular direction is
    ~1e-8 of sigma_0, so the preset does not move; the default scaling learns it."""
    lifted = lifted_model(lqr.closed_loop(), TS, 20, 50, paper_time_constant(MODEL))
    _, sig, rt = np.linalg.svd(lifted.P)
    preset_dir = np.argmax(np.sum(rt[:20, :30] ** 2, axis=1))
    assert 1e-9 < sig[preset_dir] / sig[0] < 1e-6
    moved = {}
    for scale in (1.0, 'balanced'):
        lr = _linear_learner(decoupling=Decoupling(voltage_scale=scale))
        target = lr.lifted.P[:, :M - N] @ np.full(M - N, -10.0)   # a 10 V lower preset
        ff = lr.feedforward()
        for _ in range(30):
            cycle, _ = _linear_cycle(lr, ff, target - (lr.desired(-3.7e-3, -1.0, K_FB) + 4e-3))
            ff, _ = lr.update(cycle)
        moved[scale] = abs(ff[0][-1] - 100.0)
    assert moved[1.0] < 1e-3
    assert moved['balanced'] > 1.0


def test_switch_moving_between_cycles_does_not_corrupt_learning():
    """The window follows each cycle's own switch; the preset actually applied
    around it (list read at k_fb - (M-N) .. k_fb - 1) is what is learned from.
    While the switch jitters no single list fits every window; once it stops,
    the learner ends where it would have without the jitter."""
    offset = 2e-5 * np.ones(N)
    clean, jittered = _linear_learner(), _linear_learner()
    ff, rms = jittered.feedforward(), []
    for c in range(300):
        cycle, _ = _linear_cycle(jittered, ff, offset, k_fb=K_FB + (0, 2, -1)[c % 3])
        ff, info = jittered.update(cycle)
        rms.append(info['rms'])
    assert max(rms[10:]) < rms[0]                  # bounded, never worse than untrained
    for c in range(400):
        ff, info = jittered.update(_linear_cycle(jittered, ff, offset)[0])
    ff_clean = clean.feedforward()
    for c in range(400):
        ff_clean, _ = clean.update(_linear_cycle(clean, ff_clean, offset)[0])
    assert np.allclose(_linear_cycle(jittered, ff, offset)[1],
                       _linear_cycle(clean, ff_clean, offset)[1], rtol=1e-6, atol=1e-12)


def test_fall_back_backtracks_then_settles_on_the_softest_input():
    lr = _linear_learner(trust=TrustRegion(max_backtracks=3))
    offset = 2e-5 * np.ones(N)
    cycle, u_good = _linear_cycle(lr, lr.feedforward(), offset, v_c=-0.1)
    ff1, info = lr.update(cycle)
    assert not info['fell_back'] and info['best_v_c'] == pytest.approx(0.1)
    _, u1 = _linear_cycle(lr, ff1, offset)
    # much harder than the best so far: back to the good input plus half the step
    cycle, _ = _linear_cycle(lr, ff1, offset, v_c=-0.5)
    ff2, info = lr.update(cycle)
    assert info['fell_back'] and info['reason'] == 'hard landing'
    _, u2 = _linear_cycle(lr, ff2, offset)
    assert np.allclose(u2, u_good + 0.5 * (u1 - u_good), rtol=1e-9, atol=1e-12)
    # a miss, then no switch at all: quarter step, then settle on the good input
    ff3, info = lr.update(_linear_cycle(lr, ff2, offset, landed=False, v_c=None)[0])
    assert info['reason'] == 'miss'
    assert np.allclose(_linear_cycle(lr, ff3, offset)[1], u_good + 0.25 * (u1 - u_good))
    ff4, info = lr.update(CycleData([], None, math.nan, math.nan, None, False))
    assert info['reason'] == 'no switch'
    assert np.allclose(_linear_cycle(lr, ff4, offset)[1], u_good, atol=1e-12)
    ff5, info = lr.update(_linear_cycle(lr, ff4, offset, v_c=-0.09)[0])
    assert info['reason'] == 'settled' and ff5 == ff4


def test_bad_samples_and_landing_outside_the_window_are_not_learned():
    lr = _linear_learner()
    offset = 2e-5 * np.ones(N)
    ff1, _ = lr.update(_linear_cycle(lr, lr.feedforward(), offset)[0])
    cycle, _ = _linear_cycle(lr, ff1, offset)
    bad = cycle._replace(y=[math.nan] * len(cycle.y))
    ff2, info = lr.update(bad)
    assert info['reason'] == 'bad samples'
    ff3, info = lr.update(cycle._replace(k_c=K_FB + N + 5))
    assert info['reason'] == 'late landing'
    for u_pre, y_r in (ff2, ff3):
        assert all(math.isfinite(v) and abs(v) <= 200.0 for v in u_pre)
        assert all(math.isfinite(v) for v in y_r)


def test_per_cycle_bound_shortens_the_update():
    lr = _linear_learner(update=Update(max_step_voltage=0.5, max_step_reference=1e-6))
    ff, info = lr.update(_linear_cycle(lr, lr.feedforward(), 1e-4 * np.ones(N))[0])
    assert info['limited'] < 1.0
    assert info['step'][0] <= 0.5 + 1e-12 and info['step'][1] <= 1e-6 * (1 + 1e-12)


def test_q_filter_and_forgetting_keep_a_convergent_design(lqr):
    lr = ILCLearner(lqr.closed_loop(), TS, 20, 50, paper_time_constant(MODEL),
                    y_seat=MODEL.y_seat, u_eq=lqr.u_eq, supply=200.0,
                    update=Update(forgetting=0.95, q_cutoff=0.3))
    assert lr.report.ok
    assert np.allclose(lr.Q[:30, :30], 0.95 * np.eye(30))
    assert np.allclose(lr.Q[30:, 30:].sum(axis=1), 0.95, atol=0.05)   # unit DC gain x 0.95


# -- desired trajectories ----------------------------------------------------------

def test_eq9_reaches_the_contact_gap_late_and_slow():
    """Eq. (9) reaches the 10 um gap after (gap/|V_fb|) ln(gap/10 um) at
    |V_fb| 10 um / gap.  Fig. 10's pair (0.023 m/s, 3.25 ms) would need
    |V_fb| = 0.69 m/s and a switch 1.5 ms before the landing, i.e. at 1.8 ms,
    while the armature needs more than 3 ms to fall from +4 mm to -3.70 mm
    (the switch comes at ~3.3-3.4 ms in every run here)."""
    y_seat, y_fb, v_fb = 4e-3, -3.7e-3, -1.1
    gap = y_fb + y_seat
    t_c = gap / abs(v_fb) * math.log(gap / 1e-5)
    plan = Eq9Planner(y_seat)
    assert plan(y_fb, v_fb, 0.0, np.array([t_c]))[0] + y_seat == pytest.approx(1e-5)
    v_c = (plan(y_fb, v_fb, 0.0, np.array([t_c + 1e-9]))[0]
           - plan(y_fb, v_fb, 0.0, np.array([t_c]))[0]) / 1e-9
    assert v_c == pytest.approx(v_fb * 1e-5 / gap, rel=1e-4)
    v_fig10 = 0.023
    t_switch = 3.25e-3 - gap / (v_fig10 * gap / 1e-5) * math.log(gap / 1e-5)
    assert t_switch < 2.0e-3
    half_swing = math.acos(y_fb / y_seat) * math.sqrt(MODEL.mass / MODEL.stiffness)
    assert half_swing > 3.0e-3


def test_hermite_planner_lands_at_the_chosen_velocity_and_time():
    y_seat, y_fb, v_fb = 4e-3, -3.7e-3, -1.1
    plan = HermitePlanner(y_seat, v_land=-0.03, travel=4.0e-3)
    t_fb = 3.4e-3
    big_t = plan.duration(y_fb, v_fb, t_fb)
    assert big_t == pytest.approx(0.6e-3)
    t = np.linspace(0.0, 1.5 * big_t, 3001)
    y = plan(y_fb, v_fb, t_fb, t)
    assert y[0] == pytest.approx(y_fb) and y[-1] == pytest.approx(-y_seat)
    dy = np.diff(y) / np.diff(t)
    assert dy[0] == pytest.approx(v_fb, rel=1e-2)
    i = np.searchsorted(t, big_t) - 1
    assert dy[i] == pytest.approx(-0.03, abs=2e-3)
    assert np.all(dy <= 1e-12) and np.all(y >= -y_seat - 1e-15)     # monotone, no dip
    # too long a request is cut to the longest monotone duration
    assert HermitePlanner(y_seat, duration=5e-3).duration(y_fb, v_fb, t_fb) == \
        pytest.approx(3 * 0.3e-3 / (1.1 + 0.03))


# -- end to end on the nonlinear plant (issue 4, case 1) -----------------------------

def _hang(*_):
    raise TimeoutError('Simulator.step hung (emv_plant seat-contact loop)')


def _learn(core, learner, cycles):
    rows = []
    ff = learner.feedforward()
    old = signal.signal(signal.SIGALRM, _hang)
    try:
        for _ in range(cycles):
            signal.alarm(10)
            r = simulate_event(core, MODEL, feedforward=Feedforward(*ff), samples=90)
            signal.alarm(0)
            k = core.switch_index
            k_c = None if r.contact is None else math.ceil(r.contact.t / TS - 1e-9)
            # as the event record gives it: positions and applied reference from the switch
            after = r.trace[k:] if k is not None else []
            ff, info = learner.update(CycleData(
                [row['y'] for row in after], k, core.y_fb, core.v_fb,
                None if r.contact is None else r.contact.v, r.contact is not None,
                [row['y_r'] for row in after], k_c))
            rows.append((None if r.contact is None else abs(r.contact.v), r.travel_time))
            assert all(math.isfinite(v) and abs(v) <= 200.0 for v in ff[0])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    return rows


def _case1(rows, first=20, stay=40, v_max=0.05, travel_max=4.5e-3):
    """First cycle c <= first from which |V_c| < v_max and travel <= travel_max
    hold for ``stay`` cycles (None if there is none)."""
    ok = [v is not None and v < v_max and t <= travel_max for v, t in rows]
    for c in range(min(first, len(rows) - stay + 1)):
        if all(ok[c:c + stay]):
            return c + 1
    return None


def test_best_settings_land_softly_within_20_cycles(lqr):
    """Issue 4 case 1 with the project's best settings for the LQR loop: p_phi
    "determined by simulation" (Eq. (21)) at the first cycle's operating point
    and the cubic landing plan at -0.03 m/s instead of Eq. (9); fall-back and
    settling as default.

    Fragile by nature, not by tuning: near soft landing this loop's landing
    map is fractured (V_c rises ~0.1 m/s per volt of constant preset above a
    land / hover / miss boundary, so |V_c| < 0.05 is a ~0.2 V band), and
    where the learner settles after its backtracks depends on the details
    (|V_c| 0.01-0.18 over 48 variants of these settings)."""
    def run(u_pre, y_r):
        r = simulate_event(lqr, MODEL, feedforward=Feedforward(u_pre, y_r), samples=90)
        k = lqr.switch_index
        k_c = None if r.contact is None else math.ceil(r.contact.t / TS - 1e-9)
        return [row['y'] for row in r.trace[k:]], k, k_c
    tr = paper_time_constant(MODEL)
    p_phi = simulated_flux_response(run, flux_impulse(tr, TS, 30), 20, MODEL.y_seat, [lqr.u_eq])
    learner = ILCLearner(lqr.closed_loop(), TS, 20, 50, tr, y_seat=MODEL.y_seat, u_eq=lqr.u_eq,
                         supply=200.0, planner=HermitePlanner(MODEL.y_seat),
                         lifting=Lifting(p_phi=p_phi))
    rows = _learn(lqr, learner, 60)
    assert _case1(rows) is not None, rows


@pytest.mark.xfail(strict=True, reason='paper-faithful lifted model learns ~0.01 m/s per cycle '
                   'from the 0.8 m/s start: its linear p_phi puts the preset effect late in the '
                   'window, the true one (through V_fb) is 3-10x larger in the first samples')
def test_paper_settings_land_softly_within_20_cycles(lqr):
    learner = ILCLearner(lqr.closed_loop(), TS, 20, 50, paper_time_constant(MODEL),
                         y_seat=MODEL.y_seat, u_eq=lqr.u_eq, supply=200.0)
    rows = _learn(lqr, learner, 60)
    assert _case1(rows) is not None, rows
