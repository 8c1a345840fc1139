"""fake_device's timing: a rig whose PWM and ADC share one clock.

A command acts from the step boundary after it is written (a PWM takes a new
duty at the start of its period) and the ADC shows the state at the last
boundary, so lock-step's zero-delay sampling holds to within one step; a
polled device that integrated the steps due with the voltages read at the
poll applied a command up to a poll early or late (docs/realtime.md).
"""

import os

import pytest

from emv_plant.calibration import load_calibration
from emv_plant.fake_device import FakeDevice
from emv_plant.models import make_model
from emv_plant.simulator import Simulator
from emv_plant.sysfs import Attribute, write_attr
from test_driver_node import CAL

STEP = 1.0e-4
PERIOD = 50000    # ns


@pytest.fixture
def device(tmp_path):
    root = str(tmp_path)
    dev = FakeDevice(root, load_calibration(CAL), 'hoffmann2003', step=STEP)
    for ch in (1, 0):               # exported one at a time, as the driver does
        write_attr(f'{dev.chip}/export', ch)
        dev.poll(-1.0)
    for ch in (0, 1):
        write_attr(f'{dev.pwm[ch]}/period', PERIOD)
    return dev


def _command(dev, duty_l, duty_u):
    for path, duty in zip(dev.pwm, (duty_l, duty_u)):
        write_attr(f'{path}/duty_cycle', round(duty * PERIOD))
        write_attr(f'{path}/enable', int(duty > 0.0))


def test_a_command_acts_from_the_next_step_boundary(device):
    dev, supply = device, device.supply
    _command(dev, 0.0, 0.5)        # the upper coil holds: the simulation starts
    dev.poll(0.0)
    ref = Simulator(make_model('hoffmann2003'), STEP, 'closed', compiled=True)
    ref.state = dev.model.seated_state(1, 0.5 * supply)
    assert dev.shown == ref.state
    _command(dev, 0.3, 0.0)        # written inside step 0: acts from step 1
    dev.poll(1.0 * STEP + 1e-9)
    ref.step(0.0, 0.5 * supply)
    assert dev.shown == ref.state
    dev.poll(2.0 * STEP + 1e-9)
    ref.step(0.3 * supply, 0.0)
    assert dev.shown == ref.state
    # the step from boundary 2 is integrated ahead: its state is shown at boundary 3
    assert dev.next_boundary() == pytest.approx(3.0 * STEP)
    dev.poll(3.0 * STEP - 1e-9)    # woke early: nothing is shown before its boundary
    assert dev.shown == ref.state


def test_the_adc_shows_a_boundary_s_state_before_it_reads_the_files(device, monkeypatch):
    """The conversion comes first at a boundary: the files change as the
    boundary passes, not one integration (and the PWM reads) later."""
    dev = device
    _command(dev, 0.0, 0.5)
    dev.poll(0.0)
    order = []
    monkeypatch.setattr(dev, 'write_adc', lambda state: order.append('adc'))
    monkeypatch.setattr(dev.sim, 'step', lambda *u: order.append('step') or [])
    monkeypatch.setattr(dev, '_take_changes', lambda: order.append('files') or False)
    dev.poll(STEP + 1e-9)
    assert order == ['adc', 'files', 'step']


def test_an_iteration_reads_the_files_only_after_the_driver_wrote_one(device, monkeypatch):
    dev = device
    _command(dev, 0.0, 0.5)
    dev.poll(0.0)
    read = []
    original = Attribute.read
    monkeypatch.setattr(Attribute, 'read', lambda self: read.append(self.path) or original(self))
    dev.poll(STEP + 1e-9)
    assert read == []
    write_attr(f'{dev.pwm[1]}/duty_cycle', round(0.25 * PERIOD))
    dev.poll(2.0 * STEP + 1e-9)
    assert f'{dev.pwm[1]}/duty_cycle' in read
    assert dev.voltages()[1] == pytest.approx(0.25 * dev.supply)


def test_a_polarity_flip_written_during_an_iteration_never_latches_the_old_polarity(
        tmp_path, monkeypatch):
    """The driver flips a coil negative as duty 0, direction line, duty; when
    the line and the duty land after the device took the first write's event,
    the new duty must not be latched with the old direction (+supply)."""
    dev = FakeDevice(str(tmp_path), load_calibration(CAL), 'hoffmann2003', step=STEP,
                     direction_lines=(0, 1))
    for export, n in ((dev.chip, 1), (dev.chip, 0), (dev.gpio, 0), (dev.gpio, 1)):
        write_attr(f'{export}/export', n)
        dev.poll(-1.0)
    for ch in (0, 1):
        write_attr(f'{dev.pwm[ch]}/period', PERIOD)
    _command(dev, 0.0, 0.5)
    dev.poll(0.0)
    events = dev._notify.read

    def late(timeout=0):
        taken = events(timeout=timeout)
        write_attr(f'{dev.gpio}/gpio1/value', 1)
        write_attr(f'{dev.pwm[1]}/duty_cycle', PERIOD)
        monkeypatch.setattr(dev._notify, 'read', events)
        return taken
    write_attr(f'{dev.pwm[1]}/duty_cycle', 0)
    monkeypatch.setattr(dev._notify, 'read', late)
    dev.poll(STEP + 1e-9)
    assert dev._u[1] == -dev.supply
