"""Seed 001 saturation model against its paper."""

import math

import pytest
from scipy.integrate import quad

from emv_plant.models import make_model

M = make_model('chung2007')


def coenergy(x, i):
    """W_c(x, i) = integral_0^i lambda(x, xi) dxi for coil 1 at position x."""
    gap = M.y_seat - x
    return quad(lambda xi: M.flux_from_current(xi, gap), 0.0, i, epsabs=1e-14, epsrel=1e-12)[0]


@pytest.mark.parametrize('x_mm', [-3.0, 0.0, 2.55, 3.9])
@pytest.mark.parametrize('i', [1.0, 8.9, 20.0, 35.0])
def test_force_eq3_is_the_coenergy_derivative(x_mm, i):
    x = x_mm * 1e-3
    h = 1e-7
    numeric = (coenergy(x + h, i) - coenergy(x - h, i)) / (2.0 * h)
    assert M.force(i, M.y_seat - x) == pytest.approx(numeric, rel=1e-5)


def test_current_state_obeys_the_flux_circuit_eq5():
    """Eq. (6) integrates Eq. (5): d lambda(x, i)/dt = v - R_c i."""
    s = [2.0e-3, 1.5, 8.9, 0.0]
    u = 30.0
    d = M.derivatives(s, 0.0, u, 0.0)
    h = 1e-9
    s2 = [a + h * b for a, b in zip(s, d)]
    dlam = (M.fluxes(s2)[1] - M.fluxes(s)[1]) / h
    assert dlam == pytest.approx(u - M.r_c * s[3], rel=1e-5)


def test_mirror_coil_and_spring():
    d_up = M.derivatives([1.0e-3, 0.0, 0.0, 5.0], 0.0, 0.0, 0.0)
    d_low = M.derivatives([-1.0e-3, 0.0, 5.0, 0.0], 0.0, 0.0, 0.0)
    assert d_up[1] == pytest.approx(-d_low[1])
    assert M.derivatives([1e-3, 0.0, 0.0, 0.0], 0, 0, 0)[1] == pytest.approx(-M.k_s * 1e-3 / M.mass)


def test_eddy_branch_steady_state_and_lag():
    e = make_model('chung2007', eddy_currents=True)
    s = [0.0, 0.0, 0.0, 2.0, 0.0, 0.0]
    d = e.derivatives(s, 0.0, 10.0, 0.0)
    assert d[5] > 0.0                                   # eddy current builds up
    assert e.currents([0.0, 0.0, 0.0, 2.0, 0.0, 0.5])[1] == pytest.approx(2.5)
    hold = e.seated_state(1, 1.0)
    assert hold[4:] == [0.0, 0.0] and hold[3] == pytest.approx(1.0 / e.r_c)


def test_saturation_limits_flux():
    assert M.flux_from_current(1e3, 0.0) == pytest.approx(M.lambda_s + M.l_0 * 1e3)
    assert make_model('chung2007', l_0=0.0).flux_from_current(1e3, 0.0) == M.lambda_s
    assert math.isfinite(M.stiffness_rate([M.y_seat, 0.0, 0.0, 80.0]))
