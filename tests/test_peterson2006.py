"""Seeds 002/003 flux model against the papers."""

import math

import numpy as np
import pytest

from conftest import jacobian
from emv_plant.models import make_model

M = make_model('peterson2006')
L, KB, KS, B, R, MASS = M.y_seat, M.k_b, M.k_s, M.b, M.r, M.mass
KA002 = M.k_a / 2.0     # seed 002's k_a convention


def test_natural_frequency_and_transition_time():
    """Seed 002 Sec. III: w_n = sqrt(k_s/m) = 766 rad/s, half period 4.1 ms.

    Table I gives sqrt(158e3 / 0.27) = 764.97 rad/s: the printed 766 is 0.14 %
    off (a rounding of the paper's; docs/paper_findings.md).
    """
    a = jacobian(lambda x: M.derivatives(x, 0.0, 0.0, 0.0), [0.0, 0.0, 0.0, 0.0],
                 (1e-7, 1e-4, 1e-4, 1e-4))
    ev = np.linalg.eigvals(np.array(a)[:2, :2])
    assert abs(ev[0]) == pytest.approx(766.0, rel=2e-3)
    assert math.pi / math.sqrt(KS / MASS) == pytest.approx(4.1e-3, abs=0.05e-3)


def equilibrium(z_eq):
    """Lower-coil flux and the linearisation (z, lambda_l, v) at gap z_eq."""
    y = z_eq - L
    lam = math.sqrt(2.0 * M.k_a * KS * (L - z_eq))         # force = spring
    s = [y, 0.0, lam, 0.0]
    assert M.derivatives(s, 0.0, 0.0, 0.0)[1] == pytest.approx(0.0, abs=1e-6)
    full = jacobian(lambda x: M.derivatives(x, 0.0, 0.0, 0.0), s, (1e-9, 1e-6, 1e-7, 1e-7))
    # seed 002 state order (z - z_eq, lambda_l - lambda_eq, v)
    idx = (0, 2, 1)
    return np.array([[full[i][j] for j in idx] for i in idx])


@pytest.mark.parametrize('z_eq', [0.0, 0.5e-3, 1.0e-3, 2.0e-3, 3.0e-3])
def test_characteristic_polynomial_eq12(z_eq):
    a = equilibrium(z_eq)
    coeffs = np.poly(a)   # s^3 + a2 s^2 + a1 s + a0
    a2 = B / MASS + R * (KB + z_eq) / (2.0 * KA002)
    a1 = B * R * (KB + z_eq) / (2.0 * KA002 * MASS) + KS / MASS
    a0 = KS * R * (KB + 3.0 * z_eq - 2.0 * L) / (2.0 * KA002 * MASS)
    assert coeffs[1:] == pytest.approx([a2, a1, a0], rel=1e-5)


def test_unstable_below_one_third_of_the_travel():
    z_star = (2.0 * L - KB) / 3.0
    unstable = max(np.linalg.eigvals(equilibrium(0.98 * z_star)).real)
    stable = max(np.linalg.eigvals(equilibrium(1.02 * z_star)).real)
    assert unstable > 0.0 > stable


def test_both_ka_conventions_describe_one_force():
    """Seed 002 Eq. (7) lambda^2/(4 k_a') and seed 003 Eq. (1) lambda^2/(2 k_a)."""
    lam, gap = 0.05, 1.0e-3
    s = [gap - L, 0.0, lam, 0.0]
    force = -(M.derivatives(s, 0.0, 0.0, 0.0)[1] * MASS - (-KS * s[0]))
    assert force == pytest.approx(lam ** 2 / (4.0 * KA002))
    i = M.currents(s)[0]
    assert lam == pytest.approx(2.0 * KA002 * i / (KB + gap))           # seed 002 Eq. (8)
    assert M.flux_from_current(i, gap) == pytest.approx(lam)             # Eq. (19) / (20)
