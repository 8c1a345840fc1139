"""Sensors (seed 000 Sec. VIII noise, flux sources) and the power stage."""

import math
import statistics

import pytest

from emv_plant.actuator import Actuator
from emv_plant.models import make_model
from emv_plant.sensors import Sensors


def test_position_noise_grows_linearly_from_closed_to_open():
    m = make_model('hoffmann2003')
    sens = Sensors(m, noise=True, seed=3)
    for y, amplitude in ((m.y_seat, 0.06e-3), (-m.y_seat, 0.09e-3), (0.0, 0.075e-3)):
        errors = [sens.read([y, 0.0, 0.0, 0.0])[0] - y for _ in range(20000)]
        # the paper's "mean noise amplitude" is the mean absolute deviation
        assert statistics.fmean(abs(e) for e in errors) == pytest.approx(amplitude, rel=0.03)
        assert statistics.fmean(errors) == pytest.approx(0.0, abs=3e-6)


def test_noise_is_seeded_and_off_by_default():
    m = make_model('peterson2006')
    s = [1e-3, 0.0, 0.05, 0.0]
    a = [Sensors(m, noise=True, seed=7).read(s) for _ in range(2)]
    assert a[0] == a[1]
    assert Sensors(m, noise=True, seed=8).read(s) != a[0]
    exact = Sensors(m).read(s)
    assert exact[0] == s[0] and exact[3] == s[2]


@pytest.mark.parametrize('name', ['hoffmann2003', 'peterson2006', 'chung2007'])
def test_reconstructed_flux_equals_true_flux_without_noise(name):
    m = make_model(name)
    s = [1.5e-3, 0.3] + [0.0] * (len(m.state_names) - 2)
    s[2], s[3] = (0.02, 0.05) if name != 'chung2007' else (2.0, 9.0)
    y, i_l, i_u, phi_l, phi_u = Sensors(m, flux='reconstructed').read(s)
    assert (phi_l, phi_u) == pytest.approx(m.fluxes(s), rel=1e-9)


def test_missing_flux_sensor_reads_nan_and_quantisation():
    m = make_model('hoffmann2003')
    r = Sensors(m, flux='none', position_lsb=1e-5, current_lsb=0.01).read(
        [1.234567e-3, 0.0, 0.0, 0.05])
    assert math.isnan(r[3]) and math.isnan(r[4])
    assert r[0] == pytest.approx(1.23e-3) and r[2] == pytest.approx(round(r[2], 2))
    with pytest.raises(ValueError, match='flux source'):
        Sensors(m, flux='hall')


def test_actuator_clips_to_the_supply_and_quantises_pwm():
    a = Actuator(200.0)
    assert (a.apply(250.0), a.apply(-300.0), a.apply(42.0)) == (200.0, -200.0, 42.0)
    assert a.clipped == 2
    pwm = Actuator(42.0, pwm_bits=2)        # 4 duty steps per polarity
    assert pwm.apply(20.0) == pytest.approx(21.0) and pwm.apply(-42.0) == -42.0
    with pytest.raises(ValueError, match='supply_voltage'):
        Actuator(0.0)
