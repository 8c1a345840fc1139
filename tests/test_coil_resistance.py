"""Each coil's resistance from its holds (emv_controller.coil_resistance) and the
runner's correction of every voltage by it (issue 17: a hot, cold or warming coil)."""

import math

import pytest

from emv_common.schema import EVENT_RECORD
from emv_controller.base import hold_voltage
from emv_controller.closed_loop import held_resistances, simulate_hold
from emv_controller.coil_resistance import DRIFT, HeldCoils
from emv_controller.registry import make_controller
from emv_controller.valve_event import ValveEventRunner
from emv_plant.models import make_model
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

T = 1.0e-4
# a 5 ms hold (the supervisor's dwell) at 10 kHz
SAMPLES = 50


def _hold(design, plant, sensors, samples=SAMPLES, voltage=None, flux=True):
    """Readings of a simulated hold of the lower seat (without a flux sensor:
    flux NaN)."""
    hold = simulate_hold(design, plant, T, sensors, samples, voltage)
    return hold if flux else [(u, i, math.nan) for u, i, _ in hold]


def _measure(coils, hold, coil=0):
    coils.begin(coil)
    for n, (u, i, phi) in enumerate(hold):
        coils.observe(n, u, i, phi)
    return coils.end()


@pytest.mark.parametrize('name, flux, rel', [
    # seed 000's 0.01 A of current noise on 2.6 A held: about 0.06 % per hold
    ('hoffmann2003', True, 0.003), ('hoffmann2003', False, 0.003),
    # 0.32 A held: about 0.5 % per hold (with the flux sensor; without it the
    # 125 ms time constant leaves the flux change to the noisy current)
    ('peterson2006', True, 0.015)])
@pytest.mark.parametrize('scale', [0.95, 1.05])
def test_one_hold_measures_the_resistance_of_a_hot_or_cold_coil(name, flux, rel, scale):
    design = make_model(name)
    plant = design.scaled(resistance=scale)
    coils = HeldCoils(design, T)
    r = _measure(coils, _hold(design, plant, Sensors(plant, True, seed=7), flux=flux))
    assert r == pytest.approx(plant.coil_resistance(), rel=rel)
    assert coils.resistance[0] == r and coils.resistance[1] == design.coil_resistance()
    assert coils.resistance[0] / coils.design == pytest.approx(scale, rel=rel)


@pytest.mark.parametrize('voltage', [None, 0.0])
def test_with_a_flux_sensor_faraday_holds_whatever_the_armature_does(voltage):
    """Without noise one hold gives R to the trapezoid rule's error, from a seat
    held or (no voltage) a flux decaying while the spring pushes the armature off."""
    design = make_model('hoffmann2003')
    plant = design.scaled(resistance=1.1)
    r = _measure(HeldCoils(design, T), _hold(design, plant, Sensors(plant, False),
                                              voltage=voltage))
    assert r == pytest.approx(plant.coil_resistance(), rel=0.02 if voltage == 0.0 else 1e-4)


def test_holds_that_say_nothing_are_refused():
    design = make_model('hoffmann2003')
    sensors = Sensors(design, True, seed=1)
    coils = HeldCoils(design, T)
    assert _measure(coils, _hold(design, design, sensors, samples=10)) is None   # too short
    hold = _hold(design, design, sensors)
    hold[20] = (hold[20][0], math.nan, hold[20][2])      # a current lost: no integral
    assert _measure(coils, hold) is None
    # a current sensor three times too sensitive: a third of the resistance
    hold = [(u, 3.0 * i, phi) for u, i, phi in _hold(design, design, sensors)]
    assert _measure(coils, hold) is None
    assert coils.rejected == 1 and coils.holds == 0
    assert coils.resistance == [design.coil_resistance()] * 2
    assert coils.end() is None                           # no hold begun


def test_the_estimate_follows_a_warming_coil():
    """+10 % over 100 holds of a coil (issue 17's warm-up over 200 cycles),
    faster than the estimate's random walk: it follows a few holds behind."""
    design = make_model('hoffmann2003')
    coils = HeldCoils(design, T)
    per_hold = 0.1 / 100
    assert DRIFT < per_hold
    for k in range(100):
        plant = design.scaled(resistance=1.0 + per_hold * (k + 1))
        _measure(coils, _hold(design, plant, Sensors(plant, True, seed=k)))
    assert coils.resistance[0] / coils.design == pytest.approx(1.1, abs=3 * per_hold)


@pytest.mark.parametrize('compensation', [True, False])
def test_a_cold_coil_is_held_at_the_design_current(compensation):
    """The runner's hold after the coil has been measured once: with the
    correction the held current is the design's (a release then starts from the
    design's flux); without it the cold coil carries 1 / 0.95 of it."""
    design = make_model('hoffmann2003')
    plant = design.scaled(resistance=0.95)
    core = make_controller('lqr', design, T, design.default_supply, 'ekf')
    runner = ValveEventRunner(core, initial_seat=-1, resistance_compensation=compensation)
    sim = Simulator(plant, T, 'open', initial_hold_voltage=hold_voltage(design))
    sensors = Sensors(plant, True, seed=2)
    i_design = runner.u_hold / design.coil_resistance()
    currents = []
    for n in range(3 * SAMPLES):
        if n == SAMPLES:
            runner.coils.end()         # as a valve command ends the hold
        y, i_l, i_u, phi_l, phi_u = sensors.read(sim.state)
        (u_l, u_u), record = runner.step(n, sim.t, y, i_l, i_u, phi_l, phi_u)
        assert record is None and u_u == 0.0 and 0.0 < u_l <= core.supply
        sim.step(u_l, u_u)
        currents.append(plant.currents(sim.state)[0])
    coils = runner.coils
    assert coils.resistance[0] / coils.design == pytest.approx(0.95, rel=0.003)
    assert coils.resistance[1] / coils.design == 1.0          # the upper coil held nothing
    held = currents[-1]
    if compensation:
        assert held == pytest.approx(i_design, rel=0.005)
    else:
        assert held == pytest.approx(i_design / 0.95, rel=0.005)
    # the next event's record says by how much its voltages were corrected
    runner.command(0, 1, 3 * SAMPLES)
    dr = runner.coils.resistance[1] - design.coil_resistance()
    assert runner.record.dr == ((runner.coils.resistance[0] - design.coil_resistance(), dr)
                                if compensation else (0.0, 0.0))
    assert runner.record.header()[EVENT_RECORD.header.i_dr_l] == runner.record.dr[0]


def test_the_correction_is_bounded_and_never_sends_nan():
    design = make_model('hoffmann2003')
    core = make_controller('lqr', design, T, design.default_supply, 'ekf')
    runner = ValveEventRunner(core)
    runner.coils.resistance = [1.5 * design.coil_resistance(), 0.5 * design.coil_resistance()]
    supply = core.supply
    assert runner.applied(190.0, -10.0, 2.0, 2.0) == (supply, -10.0 - 0.5 * 50.0 * 2.0)
    # no current reading, or a coil switched off: no correction
    assert runner.applied(10.0, 0.0, math.nan, 3.0) == (10.0, 0.0)


def test_one_hold_of_each_coil_measures_both():
    design = make_model('hoffmann2003')
    plant = design.scaled(resistance=1.05)
    assert held_resistances(design, plant, T, seed=4) == pytest.approx(
        (plant.coil_resistance(),) * 2, rel=0.003)


def test_skipped_slots_are_a_longer_step():
    """A real-time loop's missed deadline skips slots: the voltage was held
    over them, and the integrals take the gap in the sample index."""
    design = make_model('hoffmann2003')
    plant = design.scaled(resistance=0.95)
    coils = HeldCoils(design, T)
    coils.begin(0)
    for n, (u, i, phi) in enumerate(_hold(design, plant, Sensors(plant, True, seed=5))):
        if n % 4 != 3:
            coils.observe(n, u, i, phi)
    assert coils.end() == pytest.approx(plant.coil_resistance(), rel=0.003)


def test_the_summary_takes_the_coils_and_the_loop_statistics_from_one_status(tmp_path):
    """The real-time loop reports both in one /diagnostics status."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    from emv_bringup.analysis import load
    from emv_bringup.bag import Bag
    from emv_common.diagnostics import flatten
    from emv_common.schema import DIAGNOSTICS
    coils = {'lower': 52.5, 'upper': 52.4, 'design': 50.0, 'holds': 7, 'rejected': 0,
             'compensation': True}
    values = flatten({'loop_missed': 3, 'dropped_samples': 0, 'coil_resistance': coils})
    msg = DiagnosticArray(status=[DiagnosticStatus(
        name='realtime_loop: health', hardware_id='realtime_loop',
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])])
    bag = Bag(tmp_path / 'bag')
    bag.write(bag.add_topic(DIAGNOSTICS, 'diagnostic_msgs/msg/DiagnosticArray'), 1,
              serialize_message(msg))
    bag.close()
    run = load(tmp_path / 'bag')
    assert run.coils == coils
    assert run.loop == {'missed': 3.0, 'dropped_samples': 0.0}


@pytest.mark.parametrize('flux', [True, False])
def test_a_hold_accumulated_sample_by_sample_equals_faraday_over_the_whole(flux):
    """The estimate is accumulated in O(1) per sample (the release sample of a
    10 kHz loop has no time for a 600-sample pass): on a long hold with skipped
    slots it equals R = (integral(u dt) - dphi) / integral(i dt) taken over
    the whole record (numpy's trapezoid and interpolation) to rounding."""
    import numpy as np
    design = make_model('hoffmann2003')
    plant = design.scaled(resistance=1.05)
    hold = _hold(design, plant, Sensors(plant, True, seed=3), 600, flux=flux)
    n = np.array([k + (k > 200) + 2 * (k > 400) for k in range(len(hold))], float)
    coils = HeldCoils(design, T, settle=2)
    coils.begin(0)
    for k, (u, i, phi) in zip(n, hold):
        coils.observe(k, u, i, phi)
    r = coils.end()
    u, i, phi = (np.array(c)[2:] for c in zip(*hold))
    if not flux:
        phi = np.array([design.flux_from_current(x, 0.0) for x in i])
    t = (n[2:] - n[2]) * T
    volts = np.concatenate(([0.0], np.cumsum(u[:-1] * np.diff(t))))
    charge = np.concatenate(([0.0], np.cumsum(0.5 * (i[1:] + i[:-1]) * np.diff(t))))
    ta, tb = t[:5].mean(), t[-5:].mean()
    expected = (np.interp(tb, t, volts) - np.interp(ta, t, volts) - phi[-5:].mean()
                + phi[:5].mean()) / (np.interp(tb, t, charge) - np.interp(ta, t, charge))
    assert r == pytest.approx(expected, rel=1e-12)
