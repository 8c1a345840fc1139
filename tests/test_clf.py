"""Seed 003 Sontag / LQ-CLF core against the paper (Peterson, Grizzle, Stefanopoulou 2006)."""

import math

import control
import numpy as np
import pytest

from emv_controller.base import Feedforward, Sample, hold_voltage
from emv_controller.clf import (TABLE_II, SontagController, saturation_logic,
                                sontag_formula, table_ii_q)
from emv_controller.closed_loop import simulate_event
from emv_plant.models import make_model

TS = 1.0e-4
M = make_model('peterson2006')
L, KA, KB, KS, B, R, MASS = M.y_seat, M.k_a, M.k_b, M.k_s, M.b, M.r, M.mass
SUPPLY = M.default_supply   # 180 V, seed 003 Sec. IV


def core(model=M, supply=None, **options):
    return SontagController(model, TS, supply or model.default_supply, **options)


def lambda_eq(z_eq):
    """Flux whose force lambda^2 / (2 k_a) (Eq. (1)) balances the spring at z_eq."""
    return math.sqrt(2.0 * KA * KS * (L - z_eq))


# -- model, linearisation and the paper's misprints ------------------------------

@pytest.mark.parametrize('z_eq', [1.0e-3, 2.0e-3, 3.0e-3])
def test_linearisation_eq9_and_the_misprinted_a(z_eq):
    """Eq. (9) from the model's own equations, against the A printed in Sec. VI.

    Misprint: the printed A has -lambda_eq / (2 k_a m), -r lambda_eq / (2 k_a)
    and -r (k_b + z_eq) / (2 k_a).  With Table I's k_a = 29.92e-6 and the
    model of Sec. III (F = lambda^2 / (2 k_a), dlambda/dt = V - r lambda
    (k_b + z) / k_a) these three entries are twice as large: the printed A
    is written in seed 002's convention k_a' = k_a / 2.  The printed
    Delta f(x) (-x3^2 / (2 k_a m), -x3 x1 r / k_a) is in seed 003's own
    convention and equals f(x) - A x only with the A derived here.
    """
    c = core(hover_lift=z_eq)
    lam = lambda_eq(z_eq)
    assert c.lin.c0 == pytest.approx(lam, rel=1e-9)
    assert c.lin.u0 == pytest.approx(R * lam * (KB + z_eq) / KA, rel=1e-9)
    derived = np.array([[0.0, 1.0, 0.0],
                        [-KS / MASS, -B / MASS, -lam / (KA * MASS)],
                        [-R * lam / KA, 0.0, -R * (KB + z_eq) / KA]])
    np.testing.assert_allclose(c.lin.A, derived, rtol=1e-5, atol=1e-6)
    printed = np.array([[0.0, 1.0, 0.0],
                        [-KS / MASS, -B / MASS, -lam / (2.0 * KA * MASS)],
                        [-R * lam / (2.0 * KA), 0.0, -R * (KB + z_eq) / (2.0 * KA)]])
    for i, j in ((1, 2), (2, 0), (2, 2)):
        assert c.lin.A[i, j] / printed[i, j] == pytest.approx(2.0, rel=1e-5)
    # the printed formulas with seed 002's k_a' = k_a / 2 are the derived entries
    ka_002 = KA / 2.0
    np.testing.assert_allclose([-lam / (2.0 * ka_002 * MASS), -R * lam / (2.0 * ka_002),
                                -R * (KB + z_eq) / (2.0 * ka_002)],
                               [derived[1, 2], derived[2, 0], derived[2, 2]], rtol=1e-12)


def test_f_of_eq2_third_row_sign_misprint():
    """f(x) of Eq. (2): rows 1-2 as printed; row 3 is printed with
    ``+ x1 lambda_eq r / k_a`` but the flux equation of Sec. III gives
    ``- x1 lambda_eq r / k_a`` (as the printed A's (3,1) entry has it); the
    printed Delta f(x) = f(x) - A x holds with the model's f and derived A."""
    z_eq = 2.0e-3
    c = core(hover_lift=z_eq)
    lam, v_eq = lambda_eq(z_eq), c.lin.u0
    x1, x2, x3 = 0.2e-3, 0.3, 0.02
    f = M.derivatives([z_eq - L + x1, x2, lam + x3, 0.0], v_eq, 0.0, 0.0)[:3]
    row2 = (-x3 ** 2 / (2.0 * KA) - KS * x1 - B * x2 - x3 * lam / KA) / MASS
    row3_model = -x3 * (KB + z_eq + x1) * R / KA - x1 * lam * R / KA
    row3_printed = -x3 * (KB + z_eq + x1) * R / KA + x1 * lam * R / KA
    assert f[0] == pytest.approx(x2)
    assert f[1] == pytest.approx(row2, rel=1e-9)
    assert f[2] == pytest.approx(row3_model, rel=1e-9)
    assert abs(f[2] - row3_printed) > 0.5 * abs(row3_printed)
    delta = np.array(f) - c.lin.A @ np.array([x1, x2, x3])
    np.testing.assert_allclose(delta, [0.0, -x3 ** 2 / (2.0 * KA * MASS), -x3 * x1 * R / KA],
                               rtol=1e-4, atol=1e-6)


# -- the LQ-CLF and Sontag's formula -----------------------------------------------

def test_riccati_and_table_ii():
    """P solves the ARE of Eq. (8)-(11) with Table II's Q and R = 1 (Eq. (12));
    Table II rows at 1..4 mm, interpolated between, held beyond; the 7 mm
    target (upper coil, mirrored) gets the 1 mm row and the same P."""
    for gap, row in TABLE_II:
        assert table_ii_q(gap) == pytest.approx(row)
    q15 = table_ii_q(1.5e-3)[1]
    assert 4.7e4 < q15 < 6.6e4
    assert table_ii_q(0.5e-3) == pytest.approx(TABLE_II[0][1])
    c = core(hover_lift=2.0e-3)
    a, b, p, q = c.lin.A, c.lin.B, c.P, c.Q
    np.testing.assert_allclose(np.diag(q), TABLE_II[1][1])
    residual = p @ a + a.T @ p + q - p @ b @ b.T @ p
    assert np.abs(residual).max() < 1e-9 * np.abs(q).max()
    assert np.all(np.linalg.eigvals(p) > 0.0)
    up = core(hover_lift=7.0e-3)
    assert up.sign == -1
    np.testing.assert_allclose(up.P, core(hover_lift=1.0e-3).P, rtol=1e-9)


def test_sontag_formula_decreases_the_clf():
    """Sontag's u gives dV/dt = L_f V + L_g V u = -sqrt((L_f V)^2 + (L_g V)^4) < 0
    (and u = 0 for L_g V = 0), also where the cancellation-safe branch is used."""
    for a, b in ((3.0, 2.0), (-3.0, 2.0), (-1e6, 1e-2), (5.0, -0.1), (-2.0, -7.0)):
        u = sontag_formula(a, b)
        assert a + b * u == pytest.approx(-math.hypot(a, b * b), rel=1e-12)
    assert sontag_formula(-4.0, 0.0) == 0.0


def _sontag_at(c, x):
    s = [c.lin.y0 + x[0], x[1], c.lin.c0 + x[2], 0.0]
    f = M.derivatives(s, c.lin.u0, 0.0, 0.0)[:3]
    return c.feedback_voltage(x, f, (0.0, 0.0, 1.0))


def test_local_behaviour_eq14():
    """Eq. (14): near the origin Sontag's u approximates -2 B^T P x.

    With the full nonlinear f(x), u / (-2 B^T P x) tends, for x -> 0 along a
    direction d, to phi(rho) = rho + sqrt(rho^2 + 1) with rho = L_f V / (L_g V)^2
    of the linearisation.  Since rho = 1/4 - x^T Q x / (2 B^T P x)^2 < 1/4,
    0 < phi < (1 + sqrt(17)) / 4.  The ratio is exactly 1 only where
    L_f V = 0; elsewhere it stays direction dependent however small x is:
    the paper's step "if x is sufficiently small, 4 x^T P B B^T P x >>
    x^T (PA + A^T P) x" does not follow, both sides being quadratic in x (a
    flaw in the argument, not a misprint).  Also checks the CLF condition (5):
    L_g V = 0 implies L_f V < 0 near the origin.
    """
    c = core(hover_lift=2.0e-3)
    a, bb, p = c.lin.A, c.lin.B, c.P
    scale = np.array([1e-3, 1.0, 0.1])
    rng = np.random.default_rng(3)
    bound = (1.0 + math.sqrt(17.0)) / 4.0
    for _ in range(20):
        d = rng.normal(size=3) * scale
        lin_b = 2.0 * (bb.T @ p @ d).item()
        rho = (d @ (p @ a + a.T @ p) @ d) / lin_b ** 2
        phi = rho + math.sqrt(rho * rho + 1.0)
        x = 1e-5 * d
        ratio = _sontag_at(c, x)[0] / (-2.0 * (bb.T @ p @ x).item())
        assert 0.0 < ratio < bound
        assert ratio == pytest.approx(phi, rel=1e-3, abs=1e-4)
    # a direction with L_f V = 0 (linearised): Eq. (14) exactly in the limit
    d1, d2 = np.array([1e-3, 0.0, 0.0]), np.array([0.0, 0.0, 0.1])
    lfv = lambda t: (lambda d: d @ (p @ a + a.T @ p) @ d)(math.cos(t) * d1 + math.sin(t) * d2)
    ts = np.linspace(0.0, math.pi, 2001)
    k = next(i for i in range(len(ts) - 1) if lfv(ts[i]) * lfv(ts[i + 1]) < 0.0)
    from scipy.optimize import brentq
    t0 = brentq(lfv, ts[k], ts[k + 1])
    x = 1e-6 * (math.cos(t0) * d1 + math.sin(t0) * d2)
    assert _sontag_at(c, x)[0] == pytest.approx(-2.0 * (bb.T @ p @ x).item(), rel=1e-3)
    # CLF condition (5) on the hyperplane B^T P x = 0
    kvec = (bb.T @ p).ravel()
    for _ in range(10):
        d = rng.normal(size=3) * scale
        d -= kvec * (kvec @ d) / (kvec @ kvec)
        _, lf, lg, _ = _sontag_at(c, 1e-4 * d)
        assert abs(lg) < 1e-9 * np.linalg.norm(kvec) * np.linalg.norm(1e-4 * d) + 1e-12
        assert lf < 0.0


def test_saturation_logic_eq19():
    """Eq. (19), generalised from 180 V to the supply."""
    floor = 5.0e-3
    for supply in (180.0, 42.0):
        assert saturation_logic(1.5 * supply, 0.0, supply) == supply
        assert saturation_logic(0.5 * supply, 0.0, supply) == 0.5 * supply
        assert saturation_logic(0.0, 0.1, supply) == 0.0
        assert saturation_logic(-0.5 * supply, floor, supply) == -0.5 * supply
        assert saturation_logic(-1.5 * supply, 0.1, supply) == -supply
        assert saturation_logic(-0.5 * supply, 0.99 * floor, supply) == 0.0
        assert saturation_logic(-1.5 * supply, -0.1, supply) == 0.0


# -- events on peterson2006 ------------------------------------------------------------

def settled_from(trace, y_target, tol=0.05e-3):
    """First sample from which |y - y_target| stays within ``tol``."""
    outside = [p['k'] for p in trace if abs(p['y'] - y_target) > tol]
    return outside[-1] + 1 if outside else 0


@pytest.mark.parametrize('lift', [1.0e-3, 3.0e-3, 5.0e-3, 6.0e-3])
def test_hovering_fig13(lift):
    """Fig. 13: released from the upper seat, the armature hovers at 1, 3, 5, 6 mm
    from the lower coil without touching a coil; above the mid-position the
    upper coil does the work (Sec. II), below it the lower coil.  At rest the
    acting coil holds the equilibrium voltage r lambda_eq (k_b + gap) / k_a."""
    c = core(hover_lift=lift)
    res = simulate_event(c, M, samples=300)
    tr = res.trace
    assert res.contact is None
    assert all(-L < p['y'] < L for p in tr[5:])
    k = settled_from(tr, lift - L)
    assert k * TS < 15.0e-3
    assert tr[-1]['phase'] == 'feedback'
    gap = min(lift, 2.0 * L - lift)
    u_eq = R * lambda_eq(gap) * (KB + gap) / KA
    acting, other = ('u_l', 'u_u') if lift < L else ('u_u', 'u_l')
    assert tr[-1][acting] == pytest.approx(u_eq, rel=1e-2)
    assert abs(tr[-1][other]) < 1e-3 * u_eq


@pytest.mark.parametrize('lift', [1.0e-3, 5.0e-3])
def test_hovering_with_reconstructed_flux_eq20(lift):
    """No flux sensor (NaN on the wire): flux from current and position, Eq. (20)."""
    res = simulate_event(core(hover_lift=lift), M, samples=300, flux='none')
    assert res.contact is None
    assert settled_from(res.trace, lift - L) * TS < 15.0e-3


def test_damped_release_sec_vb():
    """Sec. V-B for a target below mid-position (3 mm): step 1 until 0.1 mm,
    step 3 with the full supply on the upper coil until 2 mm, then 0 V and, once
    the estimated velocity is back to zero, V_u = -5e3 lambda_u (Eq. (16)).
    Above mid-position (5 mm) the feedback starts after 0.1 mm."""
    c = core(hover_lift=3.0e-3)
    tr = simulate_event(c, M, samples=200).trace
    travel = [L - p['y'] for p in tr]
    phases = [p['phase'] for p in tr]
    first = {ph: phases.index(ph) for ph in ('preset', 'feedback')}
    assert 0 < first['preset'] < first['feedback'] == c.switch_index
    assert all(travel[k] < 0.1e-3 for k in range(first['preset']))
    assert all(travel[k] < 2.0e-3 for k in range(first['feedback']))
    assert travel[first['feedback']] >= 2.0e-3
    for p in tr[first['preset']:first['feedback']]:
        assert p['u_u'] == SUPPLY
    turned = next(k for k in range(first['feedback'], len(tr)) if tr[k]['v_hat'] >= 0.0)
    assert all(tr[k]['u_u'] == 0.0 for k in range(first['feedback'], turned))
    for p in tr[turned:]:
        assert p['u_u'] == pytest.approx(-5.0e3 * p['flux_other'])
    # release voltage -30 V of 180 V while the upper coil still holds flux
    c.start()
    nan = math.nan
    assert c.update(Sample(0, 0.0, L, 0.0, 10.0, nan, 0.1))[1] == pytest.approx(-30.0)
    c.start()
    assert c.update(Sample(0, 0.0, L, 0.0, 0.0, nan, 0.0))[1] == 0.0
    assert core(supply=42.0, hover_lift=1e-3).release_voltage == pytest.approx(-7.0)
    up = core(hover_lift=5.0e-3)
    tr = simulate_event(up, M, samples=50).trace
    assert 'preset' not in [p['phase'] for p in tr]
    assert L - tr[up.switch_index]['y'] >= 0.1e-3 > L - tr[up.switch_index - 1]['y']


def test_damping_and_sontag_reduce_the_overshoot():
    """Sec. V-B, Figs. 5-6 (z_eq = 2 mm): without the damped release the
    armature swings close to the lower coil (the paper: within 0.5 mm); with it
    the overshoot is gone.  Sec. VI, Figs. 7-9: the linear approximation of
    Eq. (14) overshoots towards the coil more than Sontag's feedback."""
    def closest(**options):
        tr = simulate_event(core(**options), M, samples=250).trace
        return min(p['y'] for p in tr) + L
    assert closest(hover_lift=2.0e-3, brake=False) < 0.5e-3
    assert closest(hover_lift=2.0e-3) > 1.9e-3
    for lift in (0.5e-3, 1.0e-3, 2.0e-3):
        assert closest(hover_lift=lift, law='linear') < closest(hover_lift=lift) - 0.05e-3


def test_observer_sec_vii_converges():
    """Sec. VII observer: e' = (A_r - C_r [1 0]) e with A_r = [[0, 1], [-k_s/m,
    -b/m]] has the placed eigenvalues; from a wrong initial estimate the
    estimated velocity converges to the true one (Fig. 12).

    Misprints: the printed error dynamics read ``A_r e + C_r [1 0] e``; with
    the observer as printed (+g1 (z - z_hat), +g2 (z - z_hat)) the sign is
    minus (with the printed plus, positive gains are unstable).  Gamma_2 adds
    the forces F_u - F_l to an acceleration: they need the factor 1/m.
    """
    c = core(hover_lift=3.0e-3)
    np.testing.assert_allclose(c.A_r, [[0.0, 1.0], [-KS / MASS, -B / MASS]], rtol=1e-6)
    gains = np.array([[c.g1], [c.g2]])
    cm = np.array([[1.0, 0.0]])
    ev = np.sort_complex(np.linalg.eigvals(c.A_r - gains @ cm))
    np.testing.assert_allclose(ev, np.sort_complex(c.observer_poles), rtol=1e-9)
    assert c.g1 > 0.0 and c.g2 > 0.0
    assert max(np.linalg.eigvals(c.A_r + gains @ cm).real) > 0.0
    # discretised (first-order hold) with the placed poles mapped by exp(s T)
    disc = np.sort_complex(np.linalg.eigvals(np.array(c._obs_abcd[0])))
    np.testing.assert_allclose(disc, np.sort_complex(np.exp(ev * TS)), rtol=1e-9)

    class WrongStart(SontagController):
        def start(self, feedforward=None):
            super().start(feedforward)
            self._z = (L - 0.5e-3 - self.lin.y0, 1.0)     # about 0.5 mm, 1 m/s off

    obs = WrongStart(M, TS, SUPPLY, hover_lift=3.0e-3)
    tr = simulate_event(obs, M, samples=150).trace
    assert abs(tr[1]['v_hat'] - tr[1]['v']) > 0.5
    t_conv = 6.0 / min(-ev.real)
    late = [p for p in tr if p['t'] > t_conv]
    assert max(abs(p['v_hat'] - p['v']) for p in late) < 0.02
    assert max(abs(p['y_hat'] - p['y']) for p in late) < 5e-6


def test_closed_loop_for_the_ilc():
    """closed_loop(): discrete (dt = sample_time) local loop from the set point
    offset to y, unit DC gain, stable; its step response is the one of the
    nonlinear loop with the linear law of Eq. (14), and close to Sontag's."""
    lift, step, n0, n = 3.0e-3, 20.0e-6, 250, 60
    t = np.arange(n) * TS
    for law, tol in (('linear', 0.03), ('sontag', 0.2)):
        c = core(hover_lift=lift, law=law)
        g = c.closed_loop()
        assert g.dt == TS
        assert control.dcgain(g) == pytest.approx(1.0, rel=1e-9)
        assert max(abs(np.linalg.eigvals(g.A))) < 1.0
        _, y_lin = control.step_response(g, T=t)
        base = simulate_event(c, M, samples=n0 + n + 30).trace
        sw = c.switch_index
        y_r = [c.y_target] * n0 + [c.y_target + step] * (n + 30)
        stepped = simulate_event(c, M, samples=n0 + n + 30, feedforward=Feedforward([], y_r)).trace
        dy = [(stepped[sw + n0 + j]['y'] - base[sw + n0 + j]['y']) / step for j in range(n)]
        np.testing.assert_allclose(dy, np.ravel(y_lin), atol=tol)


def test_landing_softly():
    """Landing (hover_lift None, not in the paper): the armature reaches the
    lower seat below 0.1 m/s, then 'landed' with the hold voltage; with
    measured and with reconstructed flux (Eq. (20)).  It takes about 7 ms
    (the slow closed-loop pole at the seat), and with seed 000's sensor noise
    (0.06-0.09 mm) the landing is no longer soft (a limitation)."""
    for flux in ('measured', 'none'):
        c = core()
        res = simulate_event(c, M, samples=200, settle=5, flux=flux)
        assert res.contact is not None
        assert abs(res.contact.v) < 0.1
        phases = [p['phase'] for p in res.trace]
        assert 'landed' in phases
        k = phases.index('landed')
        assert all(p['u_l'] == pytest.approx(hold_voltage(M)) for p in res.trace[k:])


def test_landing_from_a_held_seat():
    """On the bench an event starts with the releasing coil at its holding flux.
    Landing drives that flux to zero by Eq. (16) from the end of step 1 on (the
    paper applies Eq. (16) only once the hovering armature turned back; a
    landing needs the spring's energy, not a brake): without it the lingering
    flux held the armature back and it crept onto the seat in 22 ms, past the
    controller node's 200-sample event limit.  Both directions land softly."""
    for direction in ('open', 'close'):
        c = core()
        res = simulate_event(c, M, samples=200, settle=5, held=True, direction=direction)
        assert res.contact is not None and abs(res.contact.v) < 0.1
        assert res.contact.t < 0.015
        k = [p['phase'] for p in res.trace].index('feedback')
        releasing = [p['flux_other'] for p in res.trace]     # Vs, the upper coil
        assert releasing[0] > 10 * c.flux_floor and abs(releasing[k + 10]) < 0.05 * releasing[0]


# -- other models ------------------------------------------------------------------------

def test_hoffmann2003_lands_but_cannot_hover():
    """hoffmann2003 (f(x) from its own force law via model.derivatives): lands
    softly; hovering 1 mm off the coil would need 248 V > 200 V (its
    exponential force law, seed 000 Fig. 4), so the design refuses it.
    hoffmann2003_printed cannot even hold the seat (235.7 V)."""
    hof = make_model('hoffmann2003')
    res = simulate_event(core(hof), hof, samples=200, settle=5)
    assert res.contact is not None and abs(res.contact.v) < 0.1
    with pytest.raises(ValueError, match='supply'):
        core(hof, hover_lift=1.0e-3)
    with pytest.raises(ValueError, match='supply'):
        core(make_model('hoffmann2003_printed'))


@pytest.mark.parametrize('lift', [1.0e-3, 5.0e-3])
def test_chung2007_hovers(lift):
    """chung2007 (current states, saturating force law; g(x) from
    model.derivatives, the Table II flux weight converted to current units)
    hovers at 1 and 5 mm.  Its landing is not soft (the CLF designed at the
    seat, where the force rises as 1/gap^2, pulls far too hard in flight)."""
    ch = make_model('chung2007')
    res = simulate_event(core(ch, hover_lift=lift), ch, samples=300)
    assert res.contact is None
    assert settled_from(res.trace, lift - ch.y_seat) * TS < 25.0e-3
