"""The driver's pure cores against a fake sysfs / IIO tree (no ROS): PWM write
sequences, IIO reading, calibration, every safety trip, the guard's heartbeat
and the heartbeat line, shutdown."""

import errno
import fcntl
import importlib.util
import math
import os
import struct
import threading
import time

import pytest
import yaml

from emv_plant.calibration import Calibration, load_calibration
from emv_plant.driver import Driver, check
from emv_plant.fake_device import FakeDevice, make_tree
from emv_plant.heartbeat import ENV, PIPE_SIZE, GuardLost, Link
from emv_plant.iio import BufferedAdc, SysfsAdc, parse_type
from emv_plant.models import make_model
from emv_plant.plant import Rejected
from emv_plant.pwm import PwmChannel
from emv_plant.robust_lock import RobustLock
from emv_plant.sysfs import read_attr, write_attr

PWM = 'sys/class/pwm/pwmchip0'
IIO = 'sys/bus/iio/devices/iio:device0'
# 0-3.3 V ADC: position -5..+5 mm, currents +/-25 A (one linear, one by table)
CAL = """
position:  {device: 0, channel: 0, gain: 3.0303030303e-3, offset: -5.0e-3}
current_l: {device: 0, channel: 1, gain: 15.151515152, offset: -25.0}
current_u: {device: 0, channel: 2, table: [[0.0, -25.0], [1.65, 0.0], [3.3, 25.0]]}
"""
SUPPLY = "supply:    {device: 0, channel: 3, gain: 100.0}\n"


class Kernel:
    """A ``write`` that records every write and refuses what the Linux PWM core
    refuses: duty > period or period 0 (EINVAL), polarity while enabled (EBUSY)."""

    def __init__(self, root):
        self.root = root
        self.writes = []

    def __call__(self, path, value):
        rel = os.path.relpath(path, self.root)
        folder, name = os.path.split(path)
        if os.path.basename(folder).startswith('pwm') and name != 'export':
            state = {k: read_attr(f'{folder}/{k}') for k in ('period', 'duty_cycle', 'enable')}
            state[name] = str(value)
            period, duty = int(state['period']), int(state['duty_cycle'])
            if name != 'polarity' and (period == 0 or duty > period):
                raise OSError(errno.EINVAL, f'{rel} = {value}: duty {duty} period {period}')
            if name == 'polarity' and read_attr(f'{folder}/enable') == '1':
                raise OSError(errno.EBUSY, f'{rel} while enabled')
        self.writes.append((rel, str(value)))
        write_attr(path, value)


def tree(tmp_path, supply=False, gpio_lines=()):
    root = str(tmp_path)
    cal = tmp_path / 'cal.yaml'
    cal.write_text(CAL + (SUPPLY if supply else ''))
    make_tree(root, load_calibration(str(cal)), exported=True)
    # armature mid-way, no current, 200 V supply (the tree starts at raw 0: -25 A)
    for channel, raw in ((0, 32768), (1, _current_raw(0.0)), (2, 32768), (3, 39718)):
        set_raw(root, channel, raw)
    for line in gpio_lines:
        os.makedirs(f'{root}/sys/class/gpio/gpio{line}')
        for name, text in (('direction', 'in'), ('value', '0')):
            write_attr(f'{root}/sys/class/gpio/gpio{line}/{name}', text)
    return root, str(cal)


def _current_raw(i):
    return round((i + 25.0) / 15.151515152 / (3300.0 / 65536 * 1e-3))


def set_raw(root, channel, raw):
    write_attr(f'{root}/{IIO}/in_voltage{channel}_raw', raw)


def driver(tmp_path, supply=False, gpio_lines=(), **params):
    root, cal = tree(tmp_path, supply, gpio_lines)
    kernel = Kernel(root)
    log = []
    p = check(dict({'root': root, 'calibration_file': cal, 'supply_voltage': 200.0},
                   **params))
    return Driver(p, kernel, log.append), kernel, log, root


def pwm_state(root, ch):
    return {k: read_attr(f'{root}/{PWM}/pwm{ch}/{k}') for k in ('period', 'duty_cycle',
                                                                 'enable', 'polarity')}


# -- PWM ---------------------------------------------------------------------

def test_setup_from_a_running_channel_writes_in_the_order_the_kernel_accepts(tmp_path):
    root, cal = tree(tmp_path)
    for ch in (0, 1):   # left running by a previous process, inverted, at 20 us
        for name, value in (('period', 20000), ('duty_cycle', 15000), ('enable', 1),
                            ('polarity', 'inversed')):
            write_attr(f'{root}/{PWM}/pwm{ch}/{name}', value)
    kernel = Kernel(root)
    PwmChannel(root, 0, 1, 50000, write=kernel).setup()
    assert kernel.writes == [(f'{PWM}/pwm1/enable', '0'), (f'{PWM}/pwm1/duty_cycle', '0'),
                             (f'{PWM}/pwm1/period', '50000'), (f'{PWM}/pwm1/polarity', 'normal')]
    assert pwm_state(root, 1) == {'period': '50000', 'duty_cycle': '0', 'enable': '0',
                                  'polarity': 'normal'}


def test_a_fresh_channel_gets_its_period_before_any_duty(tmp_path):
    root, _ = tree(tmp_path)   # period 0: the kernel refuses any duty write
    kernel = Kernel(root)
    ch = PwmChannel(root, 0, 0, 40000, 'inversed', write=kernel)
    ch.setup()
    ch.apply(0.25)
    assert kernel.writes == [(f'{PWM}/pwm0/period', '40000'),
                             (f'{PWM}/pwm0/polarity', 'inversed'),
                             (f'{PWM}/pwm0/duty_cycle', '10000'), (f'{PWM}/pwm0/enable', '1')]


def test_export_retries_until_udev_has_made_the_channel_writable(tmp_path):
    root = str(tmp_path)
    os.makedirs(f'{root}/{PWM}')
    write_attr(f'{root}/{PWM}/export', '')
    kernel = Kernel(root)

    def udev():   # the folder appears 0.1 s after the export
        time.sleep(0.1)
        os.makedirs(f'{root}/{PWM}/pwm2')
        for name, text in (('period', '0'), ('duty_cycle', '0'), ('enable', '0'),
                           ('polarity', 'normal')):
            write_attr(f'{root}/{PWM}/pwm2/{name}', text)
    thread = threading.Thread(target=udev)
    thread.start()
    PwmChannel(root, 0, 2, 50000, write=kernel).setup(export_timeout=2.0)
    thread.join()
    assert kernel.writes[0] == (f'{PWM}/export', '2')
    assert kernel.writes[1] == (f'{PWM}/pwm2/period', '50000')
    with pytest.raises(TimeoutError, match='pwm3/period'):
        PwmChannel(root, 0, 3, 50000, write=kernel).setup(export_timeout=0.05)


def test_command_sequence_writes_exactly_these_values(tmp_path):
    """duty = |u| / supply of the PWM period; clipped at the voltage limit;
    negative without direction lines -> 0; only changed values are written."""
    d, kernel, log, root = driver(tmp_path)
    setup = len(kernel.writes)
    assert setup == 2   # period of each fresh channel, nothing else
    now = 0.0
    d.read(now)
    assert len(kernel.writes) == setup   # no command yet: nothing on
    d.write(0, 0.0, 100.0, now)        # 100 V of 200 V: half the 50000 ns period
    d.read(now + 0.001)
    d.write(1, 50.0, 100.0, now + 0.001)
    d.read(now + 0.002)
    d.write(2, 250.0, -30.0, now + 0.002)   # beyond the 200 V limit; negative
    d.emergency_stop(True)
    d.read(now + 0.003)
    d.write(3, 10.0, 10.0, now + 0.003)    # accepted, but the stop is latched
    assert d.close() == []
    assert kernel.writes[setup:] == [
        (f'{PWM}/pwm0/enable', '1'),
        (f'{PWM}/pwm1/duty_cycle', '25000'), (f'{PWM}/pwm1/enable', '1'),
        (f'{PWM}/pwm0/duty_cycle', '12500'),
        (f'{PWM}/pwm0/duty_cycle', '50000'), (f'{PWM}/pwm1/duty_cycle', '0'),
        (f'{PWM}/pwm0/duty_cycle', '0'), (f'{PWM}/pwm0/enable', '0'),
        (f'{PWM}/pwm1/enable', '0')]
    assert d.counts['negative_to_zero'] >= 1
    assert [line.split(':')[0] for line in log] == ['SAFETY TRIP voltage_limit',
                                                    'SAFETY TRIP emergency_stop']


def test_direction_lines_switch_only_at_zero_duty(tmp_path):
    d, kernel, _, root = driver(tmp_path, gpio_lines=(5, 6), direction='sysfs',
                                direction_line_l=5, direction_line_u=6)
    start = len(kernel.writes)
    d.read(0.0)
    d.write(0, 0.0, 100.0, 0.0)
    d.read(0.001)
    d.write(1, 0.0, -50.0, 0.001)    # the upper coil reverses
    d.read(0.002)
    d.write(2, 0.0, -50.0, 0.002)    # unchanged: nothing written
    d.close()
    assert kernel.writes[:start] == [
        (f'{PWM}/pwm0/period', '50000'), ('sys/class/gpio/gpio5/direction', 'low'),
        (f'{PWM}/pwm1/period', '50000'), ('sys/class/gpio/gpio6/direction', 'low')]
    assert kernel.writes[start:] == [
        (f'{PWM}/pwm0/enable', '1'), (f'{PWM}/pwm1/duty_cycle', '25000'),
        (f'{PWM}/pwm1/enable', '1'),
        (f'{PWM}/pwm1/duty_cycle', '0'), ('sys/class/gpio/gpio6/value', '1'),
        (f'{PWM}/pwm1/duty_cycle', '12500'),
        (f'{PWM}/pwm0/enable', '0'), (f'{PWM}/pwm1/duty_cycle', '0'),
        (f'{PWM}/pwm1/enable', '0'), ('sys/class/gpio/gpio6/value', '0'),
        ('sys/class/gpio/gpio5/value', '0'), ('sys/class/gpio/gpio6/value', '0')]


def test_gpiod_direction_without_the_package_is_a_parameter_error(tmp_path):
    if importlib.util.find_spec('gpiod') is not None:
        pytest.skip('gpiod is installed here: the missing-package path cannot be shown')
    with pytest.raises(ValueError, match='gpiod package'):
        driver(tmp_path, direction='gpiod')


def test_duty_uses_the_measured_supply(tmp_path):
    d, kernel, _, root = driver(tmp_path, supply=True)
    k = float(read_attr(f'{root}/{IIO}/in_voltage_scale')) * 1e-3 * 100.0   # supply V per LSB
    set_raw(root, 3, 29789)   # about 150 V
    d.read(0.0)
    d.write(0, 60.0, 0.0, 0.0)
    assert int(read_attr(f'{root}/{PWM}/pwm0/duty_cycle')) == round(60.0 / (29789 * k) * 50000)
    set_raw(root, 3, 23831)   # the supply sags to about 120 V: the duty follows
    d.read(0.001)
    assert int(read_attr(f'{root}/{PWM}/pwm0/duty_cycle')) == round(60.0 / (23831 * k) * 50000)
    d.close()


# -- IIO and calibration --------------------------------------------------------

def test_sysfs_adc_reads_raw_plus_offset_times_scale_in_millivolts(tmp_path):
    dev = tmp_path / 'sys/bus/iio/devices/iio:device1'
    dev.mkdir(parents=True)
    (dev / 'in_voltage0_raw').write_text('1000\n')
    (dev / 'in_voltage0_scale').write_text('0.5\n')
    (dev / 'in_voltage0_offset').write_text('10\n')
    (dev / 'in_voltage2_raw').write_text('-20\n')
    (dev / 'in_voltage_scale').write_text('1.25\n')   # shared by channel 2
    adc = SysfsAdc(str(tmp_path), [(1, 0), (1, 2)])
    assert adc.read() == pytest.approx([1010 * 0.5e-3, -20 * 1.25e-3])


def test_calibration_linear_table_and_inverse():
    lin = Calibration(gain=2.0, offset=-1.0)
    assert lin(0.75) == 0.5 and lin.inverse(0.5) == 0.75
    tab = Calibration(table=[[0.0, 0.0], [1.0, 10.0], [3.0, 20.0]])
    assert tab(0.5) == 5.0 and tab(2.0) == 15.0          # interpolated
    assert tab(4.0) == 25.0 and tab(-1.0) == -10.0       # end segments extended
    assert tab.inverse(15.0) == 2.0
    falling = Calibration(table=[[0.0, 1.0], [2.0, -1.0]])
    assert falling(0.5) == 0.5 and falling.inverse(0.5) == 0.5
    for bad in ({'table': [[0.0, 0.0], [0.0, 1.0]]}, {'table': [[0, 0], [1, 1], [2, 0]]},
                {'gain': 0.0}, {'gain': 1.0, 'table': [[0, 0], [1, 1]]}, {}):
        with pytest.raises(ValueError):
            Calibration(**bad)


def test_calibration_file_errors_name_the_entry(tmp_path):
    f = tmp_path / 'c.yaml'
    f.write_text('position: {channel: 0, gain: 1.0}\n')
    with pytest.raises(ValueError, match='missing'):
        load_calibration(str(f))
    f.write_text(CAL + 'supply: {channel: -1, gain: 1.0}\n')
    with pytest.raises(ValueError, match='supply'):
        load_calibration(str(f))


def test_driver_measures_through_iio_scale_and_calibration(tmp_path):
    d, _, _, root = driver(tmp_path)
    k = float(read_attr(f'{root}/{IIO}/in_voltage_scale')) * 1e-3   # V per LSB
    set_raw(root, 0, 32768)     # mid-scale: 1.65 V -> 0 mm
    set_raw(root, 1, 45000)
    set_raw(root, 2, 10000)
    n, t, y, i_l, i_u, phi_l, phi_u = d.read(0.0)
    assert (n, t) == (0.0, 0.0)
    assert y == pytest.approx(3.0303030303e-3 * 32768 * k - 5.0e-3, abs=1e-12)
    assert i_l == pytest.approx(15.151515152 * 45000 * k - 25.0)
    assert i_u == pytest.approx(-25.0 + 25.0 * 10000 * k / 1.65)
    d.close()


def test_reconstructed_flux_matches_the_fake_devices_true_flux(tmp_path):
    """Seed 002 Eq. (19): flux from measured current and position equals the
    model's state flux, up to the ADC resolution."""
    root, cal = tree(tmp_path, supply=True)
    model = make_model('peterson2006')
    fake = FakeDevice(root, load_calibration(cal), 'peterson2006')
    state = [1.0e-3, 0.0, 0.02, 0.05]   # in flight, both coils carrying flux
    fake.write_adc(state)
    d = Driver(check({'root': root, 'calibration_file': cal, 'model': 'peterson2006',
                      'current_limit': 30.0}), write_attr, lambda line: None)
    m = d.read(0.0)
    phi_l, phi_u = model.fluxes(state)
    assert m[2] == pytest.approx(state[0], abs=1e-5)
    assert m[5] == pytest.approx(phi_l, rel=2e-3) and m[6] == pytest.approx(phi_u, rel=2e-3)
    d.close()


def _scan_tree(tmp_path, fifo):
    dev = tmp_path / 'sys/bus/iio/devices/iio:device0'
    (dev / 'scan_elements').mkdir(parents=True)
    (dev / 'buffer').mkdir()
    for name, text in (('buffer/enable', '0'), ('buffer/length', '2'),
                       ('in_voltage_scale', '2.0'), ('in_voltage3_offset', '5')):
        (dev / name).write_text(text)
    # channel 3 (index 0): signed 12 bits in 16, shifted 4; channel 1 (index 1):
    # big-endian unsigned 16; channel 7 (index 2): unused, enabled by someone else
    for ch, index, typ, en in ((3, 0, 'le:s12/16>>4', '0'), (1, 1, 'be:u16/16>>0', '0'),
                               (7, 2, 'le:u32/32>>0', '1')):
        (dev / f'scan_elements/in_voltage{ch}_en').write_text(en)
        (dev / f'scan_elements/in_voltage{ch}_index').write_text(str(index))
        (dev / f'scan_elements/in_voltage{ch}_type').write_text(typ)
    (tmp_path / 'dev').mkdir()
    path = str(tmp_path / 'dev/iio:device0')
    if fifo:
        os.mkfifo(path)
    else:
        open(path, 'wb').close()
    return dev, path


def _scan(a, b):
    return struct.pack('<H', (a & 0xfff) << 4) + struct.pack('>H', b)


@pytest.mark.parametrize('fifo', [False, True])
def test_buffered_adc_decodes_the_newest_scan(tmp_path, fifo):
    dev, path = _scan_tree(tmp_path, fifo)
    writer = os.open(path, os.O_RDWR) if fifo else None
    adc = BufferedAdc(str(tmp_path), 0, [1, 3], buffer_length=16)
    assert read_attr(str(dev / 'scan_elements/in_voltage7_en')) == '0'
    assert read_attr(str(dev / 'buffer/enable')) == '1'
    assert read_attr(str(dev / 'buffer/length')) == '16'
    assert adc.scan_size == 4 and adc.read() is None

    def put(data):
        if fifo:
            os.write(writer, data)
        else:
            with open(path, 'ab') as f:
                f.write(data)
    put(_scan(-3, 100) + _scan(-7, 200) + _scan(11, 300)[:3])   # two and a half scans
    # values in order [channel 1, channel 3]: (raw + offset) * 2 mV
    assert adc.read() == pytest.approx([200 * 2e-3, (-7 + 5) * 2e-3])
    assert adc.read() == pytest.approx([200 * 2e-3, (-7 + 5) * 2e-3])   # nothing new
    put(_scan(11, 300)[3:])
    assert adc.read() == pytest.approx([300 * 2e-3, (11 + 5) * 2e-3])
    assert adc.scans == 3
    adc.close()
    assert read_attr(str(dev / 'buffer/enable')) == '0'
    if writer is not None:
        os.close(writer)


def test_scan_type_parsing():
    assert parse_type('be:s14/16X2>>2') == (True, True, 14, 2, 2, 2)
    with pytest.raises(ValueError):
        parse_type('le:s20/16>>0')


# -- commands and safety --------------------------------------------------------

def test_rejected_commands_never_reach_the_pwm(tmp_path):
    d, kernel, _, _ = driver(tmp_path)
    d.read(0.0)
    d.write(0, 10.0, 0.0, 0.0)
    d.read(0.001)
    before = list(kernel.writes)
    for cmd, cause in (((1, math.nan, 0.0), 'non_finite'), ((1, 0.0, math.inf), 'non_finite'),
                       ((0.5, 1.0, 0.0), 'bad_index'), ((5, 1.0, 0.0), 'future'),
                       ((0, 1.0, 0.0), 'stale')):
        with pytest.raises(Rejected) as err:
            d.write(*cmd, 0.001)
        assert err.value.cause == cause
    assert kernel.writes == before
    assert d.rejected == {'non_finite': 2, 'bad_index': 1, 'future': 1, 'stale': 1}
    assert d.status()['rejected'] == dict(d.rejected)
    d.close()


def test_late_commands_are_applied_and_counted(tmp_path):
    d, _, _, root = driver(tmp_path)
    for k in range(3):
        d.read(k * 0.001)
    d.write(0, 20.0, 0.0, 0.0025)   # sample 0 while sample 2 has been measured
    assert d.status()['late_commands'] == 1
    assert read_attr(f'{root}/{PWM}/pwm0/duty_cycle') == str(round(20.0 / 200.0 * 50000))
    d.close()


def test_voltage_limit_clips_and_logs_one_line_per_episode(tmp_path):
    d, _, log, root = driver(tmp_path, voltage_limit=100.0)
    d.read(0.0)
    for n in range(3):
        d.write(n, 150.0, -0.0, n * 0.001)
        d.read((n + 1) * 0.001)
    assert read_attr(f'{root}/{PWM}/pwm0/duty_cycle') == str(round(100.0 / 200.0 * 50000))
    d.write(3, 50.0, 0.0, 0.004)
    d.read(0.005)
    d.write(4, 0.0, 120.0, 0.005)
    assert sum('voltage_limit' in line for line in log) == 2
    assert d.safety.trips['voltage_limit'] == 2 and not d.safety.safe
    d.close()


def test_current_limit_latches_the_safe_state(tmp_path):
    d, _, log, root = driver(tmp_path, current_limit=10.0)
    set_raw(root, 0, 32768)
    set_raw(root, 1, _current_raw(0.0))
    set_raw(root, 2, 32768)
    d.read(0.0)
    d.write(0, 50.0, 50.0, 0.0)
    assert pwm_state(root, 0)['enable'] == '1'
    set_raw(root, 1, _current_raw(11.0))
    d.read(0.001)
    assert [pwm_state(root, ch)['enable'] for ch in (0, 1)] == ['0', '0']
    assert pwm_state(root, 0)['duty_cycle'] == '0'
    set_raw(root, 1, _current_raw(0.0))   # the current is back, the trip stays
    d.read(0.002)
    d.write(1, 50.0, 50.0, 0.002)
    d.read(0.003)
    assert pwm_state(root, 0)['enable'] == '0'
    assert sum(line.startswith('SAFETY TRIP current_limit') for line in log) == 1
    assert 'i_l = 11' in log[0] and 'latched' in log[0]
    assert d.status()['fault'].startswith('current_limit')
    d.close()


def test_watchdog_switches_off_and_a_valid_command_clears_it(tmp_path):
    d, _, log, root = driver(tmp_path, watchdog_timeout=0.05)
    set_raw(root, 1, _current_raw(0.0))
    set_raw(root, 2, 32768)
    d.read(0.0)
    d.write(0, 40.0, 0.0, 0.0)
    d.read(0.04)
    assert pwm_state(root, 0)['enable'] == '1'
    for k in range(3):   # one trip, however many samples pass
        d.read(0.06 + k * 0.01)
    assert pwm_state(root, 0) == dict(pwm_state(root, 0), enable='0', duty_cycle='0')
    assert sum(line.startswith('SAFETY TRIP watchdog') for line in log) == 1
    assert d.status()['warning'] == 'watchdog'
    d.write(4, 40.0, 0.0, 0.1)
    assert pwm_state(root, 0)['enable'] == '1' and not d.safety.safe
    assert any('watchdog cleared' in line for line in log)
    d.close()


def test_emergency_stop_is_latched(tmp_path):
    d, _, log, root = driver(tmp_path)
    set_raw(root, 1, _current_raw(0.0))
    set_raw(root, 2, 32768)
    d.read(0.0)
    d.write(0, 40.0, 40.0, 0.0)
    d.emergency_stop(True)
    assert [pwm_state(root, ch)['enable'] for ch in (0, 1)] == ['0', '0']
    d.emergency_stop(False)   # no re-arming from the topic
    d.read(0.001)
    d.write(1, 40.0, 40.0, 0.001)
    assert [pwm_state(root, ch)['enable'] for ch in (0, 1)] == ['0', '0']
    assert [line.split(':')[0] for line in log] == ['SAFETY TRIP emergency_stop']
    d.close()


def test_undervoltage_holds_the_coils_off_until_the_supply_returns(tmp_path):
    d, _, log, root = driver(tmp_path, supply=True, supply_min=100.0)
    set_raw(root, 1, _current_raw(0.0))
    set_raw(root, 2, 32768)
    set_raw(root, 3, 9930)   # 50 V
    d.read(0.0)
    d.write(0, 40.0, 0.0, 0.0)
    assert pwm_state(root, 0)['enable'] == '0'
    set_raw(root, 3, 39718)   # 200 V
    d.read(0.001)
    assert pwm_state(root, 0)['enable'] == '1'
    assert [line.split(':')[0] for line in log] == ['SAFETY TRIP undervoltage',
                                                    'safety']
    d.close()


def test_an_exception_trips_and_disables_the_pwm(tmp_path):
    d, _, log, root = driver(tmp_path)
    set_raw(root, 1, _current_raw(0.0))
    set_raw(root, 2, 32768)
    d.read(0.0)
    d.write(0, 40.0, 40.0, 0.0)
    set_raw(root, 0, 'EIO')   # the position ADC fails (its file is kept open: no vanishing)
    with pytest.raises(ValueError):
        d.read(0.001)
    assert [pwm_state(root, ch)['enable'] for ch in (0, 1)] == ['0', '0']
    assert log[-1].startswith('SAFETY TRIP exception: ValueError')
    assert d.status()['fault'].startswith('exception')


# -- the guard's heartbeat, the heartbeat line -------------------------------------

def guard_link():
    """A link as the guard hands it to the driver, and the pipe's read end."""
    beats, w = os.pipe()
    fcntl.fcntl(beats, fcntl.F_SETPIPE_SZ, PIPE_SIZE)
    return Link(w, RobustLock.create()), beats


def guarded(tmp_path, link):
    root, cal = tree(tmp_path)
    log = []
    p = check({'root': root, 'calibration_file': cal, 'supply_voltage': 200.0})
    return Driver(p, write_attr, log.append, link), log, root


def test_every_sample_beats_and_a_dead_guard_trips_guard_lost(tmp_path):
    link, beats = guard_link()
    d, log, root = guarded(tmp_path, link)
    d.read(0.0)
    d.write(0, 40.0, 40.0, 0.0)
    d.read(0.001)
    assert os.read(beats, 64) == b'..'
    assert [pwm_state(root, ch)['enable'] for ch in (0, 1)] == ['1', '1']
    os.close(beats)   # the guard has died
    with pytest.raises(GuardLost):
        d.read(0.002)
    assert [pwm_state(root, ch)['enable'] for ch in (0, 1)] == ['0', '0']
    assert log[-1].startswith('SAFETY TRIP guard_lost: the guard has died')
    assert d.status()['fault'].startswith('guard_lost')
    d.close()


def test_the_sampling_thread_holds_the_lock_and_close_ends_the_heartbeat(tmp_path):
    link, beats = guard_link()
    d, _, _ = guarded(tmp_path, link)
    sampler = threading.Thread(target=d.read, args=(0.0,))
    sampler.start()
    sampler.join()
    assert link.lock.acquire() is True   # its thread ended holding it: the guard wakes
    assert d.close() == []
    assert os.read(beats, 64) == b'.' and os.read(beats, 64) == b''   # end of file


def test_a_guard_that_stopped_reading_is_lost_after_pipe_size_beats():
    link, beats = guard_link()
    for _ in range(PIPE_SIZE):
        link.beat()
    with pytest.raises(GuardLost, match=f'has not read the last {PIPE_SIZE}'):
        link.beat()


def test_the_link_comes_from_the_environment_or_not_at_all(tmp_path):
    assert Link.from_environment({}) is None
    regular = os.open(tmp_path / 'f', os.O_CREAT | os.O_RDWR)
    for text in ('x', str(regular), '1,2,3'):
        with pytest.raises(ValueError, match=f'environment variable {ENV}'):
            Link.from_environment({ENV: text})
    os.close(regular)


def test_the_heartbeat_line_toggles_every_sample_and_rests_inactive(tmp_path):
    d, kernel, _, _ = driver(tmp_path, gpio_lines=(7,), heartbeat_gpio='sysfs',
                             heartbeat_line=7)
    for k in range(3):
        d.read(k * 0.001)
    d.close()
    assert [v for path, v in kernel.writes if path.startswith('sys/class/gpio/gpio7')] == \
        ['low', '1', '0', '1', '0']


def test_close_switches_both_coils_off_even_if_one_fails(tmp_path):
    d, kernel, _, root = driver(tmp_path)
    d.read(0.0)
    d.write(0, 40.0, 40.0, 0.0)
    os.rename(f'{root}/{PWM}/pwm0', f'{root}/gone')   # the first channel cannot be written
    errors = d.close()
    assert len(errors) == 1 and 'pwm0' in errors[0]
    assert pwm_state(root, 1)['enable'] == '0' and pwm_state(root, 1)['duty_cycle'] == '0'


def test_the_shipped_configuration_is_valid(tmp_path):
    root, _ = tree(tmp_path)
    config = os.path.join(os.path.dirname(__file__), '..', 'ros2_ws', 'src', 'emv_plant',
                          'config')
    with open(os.path.join(config, 'driver.yaml')) as f:
        params = yaml.safe_load(f)['/**']['ros__parameters']
    params.update(root=root, calibration_file=os.path.join(config, params['calibration_file']))
    p = check(params)
    assert p['mode'] == 'realtime' and p['voltage_limit'] == p['supply_voltage'] > 0.0
    assert set(p['calibration']) == {'position', 'current_l', 'current_u', 'supply'}


@pytest.mark.parametrize('params, name', [
    ({'sample_time': 0.5}, 'sample_time'), ({'mode': 'lockstep'}, 'mode'),
    ({'current_limit': 0.0}, 'current_limit'), ({'pwm_period': 50000.0}, 'pwm_period'),
    ({'calibration_file': '/nonexistent.yaml'}, 'calibration_file'),
    ({'flux_source': 'search_coil'}, 'flux_source'), ({'pwm_channel_u': 0}, 'pwm_channel_u'),
    ({'root': '/nonexistent-root'}, 'root'),
    ({'direction': 'sysfs', 'heartbeat_gpio': 'sysfs', 'heartbeat_line': 0}, 'heartbeat_line')])
def test_parameter_errors_name_the_parameter(tmp_path, params, name):
    root, cal = tree(tmp_path)
    with pytest.raises(ValueError, match=f"parameter '{name}'"):
        check(dict({'root': root, 'calibration_file': cal}, **params))
