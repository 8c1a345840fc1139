"""driver_node's parameters: defaults, allowed ranges and their tests (pure
Python, light: the guard reads the outputs' parameters from here without
loading the driver's numerical stack)."""

import os

from emv_common.parameters import Spec, finite, one_of
from emv_plant.gpio import BACKENDS
from emv_plant.models import MODELS
from emv_plant.pwm import POLARITIES

__all__ = ['FLUX_SOURCES', 'PARAMETERS']

FLUX_SOURCES = ('reconstructed', 'search_coil', 'none')


def _int_in(lo, hi):
    return lambda x: type(x) is int and lo <= x <= hi


PARAMETERS = (
    Spec('root', '/', 'an existing folder', lambda x: isinstance(x, str) and os.path.isdir(x),
         'prefix of /sys and /dev (a fake tree in tests)'),
    Spec('calibration_file', '', 'path of a calibration YAML',
         lambda x: isinstance(x, str) and x != '', 'ADC channels and their calibration'),
    Spec('model', 'hoffmann2003', ' | '.join(sorted(MODELS)), one_of(*MODELS),
         'actuator model: flux map (seed 002 Eq. 19 / seed 003 Eq. 20) and default supply'),
    Spec('sample_time', 1.0e-3, '[2e-5, 0.01] s', finite(2.0e-5, 0.01),
         'period of the measurement timer (wall clock)'),
    Spec('mode', 'realtime', 'realtime', one_of('realtime'),
         'a driver runs on the wall clock only'),
    Spec('adc', 'sysfs', 'sysfs | buffered', one_of('sysfs', 'buffered'),
         'IIO access: in_voltageY_raw per sample, or the /dev/iio:deviceX buffer'),
    Spec('adc_buffer_length', 64, 'integer in [2, 65536]', _int_in(2, 65536),
         'buffered: scans the kernel buffer holds'),
    Spec('pwm_chip', 0, 'integer >= 0', _int_in(0, 1 << 16), 'pwmchipN'),
    Spec('pwm_channel_l', 0, 'integer >= 0', _int_in(0, 1 << 16), 'PWM channel of the lower coil'),
    Spec('pwm_channel_u', 1, 'integer >= 0', _int_in(0, 1 << 16), 'PWM channel of the upper coil'),
    Spec('pwm_period', 50000, 'integer in [100, 1e9] ns', _int_in(100, 10 ** 9),
         'PWM period (ns); 50000 = 20 kHz'),
    Spec('pwm_polarity', 'normal', ' | '.join(POLARITIES), one_of(*POLARITIES),
         'PWM output polarity'),
    Spec('max_duty', 1.0, '[0, 1]', finite(0.0, 1.0), 'duty cycles are clipped to this'),
    Spec('command_delay', 1, '0 | 1', one_of(0, 1),
         'samples after which a command acts: 1 where it is written after the read and '
         'update of its sample and the PWM takes it at its next period; lqr with an '
         "estimator then predicts over it (docs/realtime.md)"),
    Spec('measurement_delay', 0, '0 | 1', one_of(0, 1),
         'samples by which a reading is older than its sample: 1 where the ADC converts '
         'at the PWM period before the read (the fake device: 1.1 samples); lqr with an '
         'estimator then corrects the state of that sample and predicts on from it'),
    Spec('direction', 'none', ' | '.join(BACKENDS), one_of(*BACKENDS),
         'H-bridge direction lines: none (negative commands give 0 V), sysfs GPIO, gpiod'),
    Spec('direction_line_l', 0, 'integer >= 0', _int_in(0, 1 << 16),
         'GPIO line: lower coil negative'),
    Spec('direction_line_u', 1, 'integer >= 0', _int_in(0, 1 << 16),
         'GPIO line: upper coil negative'),
    Spec('gpio_chip', '/dev/gpiochip0', 'a /dev path', lambda x: isinstance(x, str) and x != '',
         'gpiod: the GPIO character device (below root)'),
    Spec('heartbeat_gpio', 'none', ' | '.join(BACKENDS), one_of(*BACKENDS),
         'heartbeat output for a hardware watchdog: none, sysfs GPIO, gpiod'),
    Spec('heartbeat_line', 2, 'integer >= 0', _int_in(0, 1 << 16),
         'GPIO line the sampling loop toggles every sample'),
    Spec('supply_voltage', 0.0, '(0, 1000] V, or 0 for the model\'s rig supply',
         finite(0.0, 1000.0), 'nominal supply: duty reference when no supply channel'),
    Spec('voltage_limit', 0.0, '[0, 1000] V, 0 = supply_voltage', finite(0.0, 1000.0),
         'hard limit of the applied command'),
    Spec('current_limit', 10.0, '(0, 1000] A', finite(0.0, 1000.0, lo_open=True),
         'measured coil current beyond this: coils off, latched'),
    Spec('watchdog_timeout', 0.05, '(0, 10] s', finite(0.0, 10.0, lo_open=True),
         'no valid command for this long: coils off until the next one'),
    Spec('supply_min', 0.0, '[0, 1000] V, 0 = half the supply_voltage', finite(0.0, 1000.0),
         'measured supply below this: coils off'),
    Spec('flux_source', 'reconstructed', ' | '.join(FLUX_SOURCES), one_of(*FLUX_SOURCES),
         'phi_l, phi_u: from current and position, search-coil channels, or NaN'),
    Spec('export_timeout', 2.0, '(0, 60] s', finite(0.0, 60.0, lo_open=True),
         'wait this long for udev after exporting a PWM channel or GPIO line'),
)
