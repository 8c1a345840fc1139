"""Seed 000 model against the paper (Sec. III)."""

import pytest
from scipy.optimize import brentq

from conftest import jacobian
from emv_plant.models import make_model

# printed A0 at the contact point Y0 = Y_l + h (Sec. III), states (y, v, phi_l).
# Misprint: A21 is printed +150000; the spring and the force gradient give
# -D/m + (dF_l/dY)/m = -750000 + 600000 = -150000 1/s^2.
A0_PRINTED = [[0.0, 1.0, 0.0],
              [150000.0, -30.0, -47434.0],
              [-94868.0, 0.0, -833.0]]


def equilibrium_flux(model, y0):
    """Lower-coil flux that balances the spring at ``y0`` (upper coil off)."""
    return brentq(lambda p: model.derivatives([y0, 0.0, p, 0.0], 0.0, 0.0, 0.0)[1], 0.0, 2.0)


def equilibrium_voltage(model, y0):
    phi = equilibrium_flux(model, y0)
    return model.resistance * model.currents([y0, 0.0, phi, 0.0])[0]


def linearisation(model):
    y0 = -model.y_seat
    x0 = [y0, 0.0, equilibrium_flux(model, y0)]
    return jacobian(lambda x: model.derivatives(x + [0.0], 0.0, 0.0, 0.0)[:3], x0,
                    (1e-9, 1e-6, 1e-7))


def test_as_simulated_reproduces_printed_A0_except_sign_of_A21():
    a = linearisation(make_model('hoffmann2003'))
    expected = [row[:] for row in A0_PRINTED]
    expected[1][0] = -expected[1][0]            # the misprint
    for i in range(3):
        for j in range(3):
            assert a[i][j] == pytest.approx(expected[i][j], abs=0.5), (i, j)   # printed as integers


def test_input_vector_b0():
    m = make_model('hoffmann2003')
    s = [-m.y_seat, 0.0, 0.1, 0.0]
    d0 = m.derivatives(s, 0.0, 0.0, 0.0)
    d1 = m.derivatives(s, 1.0, 0.0, 0.0)
    assert [b - a for a, b in zip(d0, d1)][:3] == pytest.approx([0.0, 0.0, 1.0])


def test_printed_variant_does_not_reproduce_A0():
    a = linearisation(make_model('hoffmann2003_printed'))
    assert a[1][2] != pytest.approx(A0_PRINTED[1][2], rel=0.1)
    assert a[2][0] != pytest.approx(A0_PRINTED[2][0], rel=0.1)


def test_fig4_threshold_at_200V():
    """Fig. 4: with 200 V the unstable equilibria exist only for Y0 <= -3.25 mm."""
    m = make_model('hoffmann2003')
    y_star = brentq(lambda y: equilibrium_voltage(m, y) - 200.0, -3.9e-3, -2.0e-3)
    assert y_star == pytest.approx(-3.25e-3, abs=0.01e-3)
    assert equilibrium_voltage(m, -3.5e-3) < 200.0 < equilibrium_voltage(m, -3.0e-3)


def test_printed_variant_needs_235_7V_to_hold_at_the_seat():
    assert equilibrium_voltage(make_model('hoffmann2003_printed'), -4.0e-3) == \
        pytest.approx(235.7, abs=0.05)
    assert equilibrium_voltage(make_model('hoffmann2003'), -4.0e-3) < 200.0


def test_upper_coil_is_the_mirror_image():
    m = make_model('hoffmann2003')
    d_low = m.derivatives([-3.5e-3, 0.2, 0.1, 0.0], 30.0, 0.0, 0.0)
    d_up = m.derivatives([3.5e-3, -0.2, 0.0, 0.1], 0.0, 30.0, 0.0)
    assert d_up[1] == pytest.approx(-d_low[1])
    assert d_up[3] == pytest.approx(d_low[2])
