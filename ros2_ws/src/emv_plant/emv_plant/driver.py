"""The real bench behind driver_node, free of ROS: PWM outputs, IIO inputs,
calibration, flux reconstruction and the safety layer, on the wall clock.

Per sample (:meth:`Driver.read`): beat the guard's heartbeat and toggle the
heartbeat line (each if there is one), read the ADC channels, calibrate,
check the safety limits, re-apply the held command with the newly measured
supply, and return the measurement ``(n, t, y, i_l, i_u, phi_l, phi_u)`` of
CONTRACT.md (``n``: the caller's slot, ``t``: the instant it was taken,
from the first sample, so a skipped slot shows as a gap in ``n``; NaN for
flux that is not measured).  The caller
(driver_node's sampling thread) supplies the wall-clock instants.  Flux is
reconstructed from the measured current and position through the model's
static map (seed 002 Eq. (19), seed 003 Eq. (20)), read from search-coil
channels, or absent.  A command (:meth:`Driver.write`) is applied at once
and held: duty = ``|u|`` / measured supply, clipped to ``max_duty``; a
negative voltage needs a direction line (H-bridge) and is otherwise applied
as 0 V (counted).
"""

import math
import os
from collections import Counter

from emv_common.parameters import ParameterError, check_specs
from emv_common.schema import MEASUREMENT
from emv_plant.calibration import OPTIONAL, REQUIRED, load_calibration
from emv_plant.driver_parameters import FLUX_SOURCES, PARAMETERS
from emv_plant.gpio import make_line
from emv_plant.heartbeat import GuardLost
from emv_plant.iio import BufferedAdc, SysfsAdc
from emv_plant.models import MODELS, make_model
from emv_plant.plant import Rejected, check_command
from emv_plant.pwm import PwmChannel
from emv_plant.realtime import Timing
from emv_plant.safety import Safety, attempt
from emv_plant.sysfs import write_attr

__all__ = ['Driver', 'FLUX_SOURCES', 'PARAMETERS', 'check']

_LATENCY_WINDOW = 256   # samples a command may lag its measurement and still be timed


def _resolve(path):
    """A relative calibration file: the working folder, else this package's config."""
    if os.path.isabs(path) or os.path.exists(path) or not path:
        return path
    try:
        from ament_index_python.packages import get_package_share_directory
        shared = os.path.join(get_package_share_directory('emv_plant'), 'config', path)
    except (ImportError, LookupError, ValueError):
        return path
    return shared if os.path.exists(shared) else path


def check(values):
    """Validate driver_node parameters; load the calibration; fill defaults.

    Returns the parameter dict with ``calibration`` (``{quantity: ChannelMap}``)
    added.  Raises :class:`ParameterError` naming the parameter.
    """
    p = check_specs(PARAMETERS, values)
    model = MODELS[p['model']]
    p['supply_voltage'] = p['supply_voltage'] or model.default_supply
    p['voltage_limit'] = p['voltage_limit'] or p['supply_voltage']
    p['supply_min'] = p['supply_min'] or 0.5 * p['supply_voltage']
    p['calibration_file'] = _resolve(p['calibration_file'])
    try:
        cal = load_calibration(p['calibration_file'])
    except ValueError as err:
        raise ParameterError(f"parameter 'calibration_file' = {p['calibration_file']!r} is "
                             f'invalid: {err}') from None
    if p['flux_source'] == 'search_coil' and not {'flux_l', 'flux_u'} <= set(cal):
        raise ParameterError("parameter 'flux_source' = 'search_coil' is invalid: the "
                             'calibration file has no flux_l / flux_u channels')
    if p['adc'] == 'buffered' and len({c.device for c in cal.values()}) > 1:
        raise ParameterError("parameter 'adc' = 'buffered' is invalid: the calibrated "
                             'channels are on more than one IIO device')
    if p['pwm_channel_l'] == p['pwm_channel_u']:
        raise ParameterError(f"parameter 'pwm_channel_u' = {p['pwm_channel_u']} is invalid: "
                             'the same channel as pwm_channel_l')
    if p['heartbeat_gpio'] == p['direction'] != 'none' and \
            p['heartbeat_line'] in (p['direction_line_l'], p['direction_line_u']):
        raise ParameterError(f"parameter 'heartbeat_line' = {p['heartbeat_line']} is invalid: "
                             'a direction line')
    p['calibration'] = cal
    return p


class _Coil:
    """PWM channel plus optional direction line of one coil."""

    def __init__(self, pwm, line):
        self.pwm, self.line = pwm, line

    def apply(self, duty, negative):
        if self.line is not None and negative != self.line.active:
            self.pwm.apply(0.0)        # never a pulse of the old polarity
            self.line.set(negative)
        self.pwm.apply(duty)

    def off(self):
        self.pwm.disable()
        if self.line is not None and self.line.active:
            self.line.set(False)


class Driver:
    """PWM + IIO + safety of one actuator, built from :func:`check`'ed parameters.

    ``write(path, value)`` writes every sysfs attribute (tests record it);
    ``log(line)`` receives each safety trip; ``link`` is the heartbeat to the
    guard (:class:`emv_plant.heartbeat.Link`), beaten every sample, or None.
    """

    def __init__(self, p, write=write_attr, log=print, link=None):
        self.p = p
        self.sample_time = p['sample_time']
        self.model = make_model(p['model'])
        cal = p['calibration']
        self.quantities = [q for q in REQUIRED + OPTIONAL if q in cal]
        self._cal = [cal[q].calibration for q in self.quantities]
        channels = [(cal[q].device, cal[q].channel) for q in self.quantities]
        self.safety = Safety(p['voltage_limit'], p['current_limit'], p['watchdog_timeout'],
                             p['supply_min'], log)
        self.rejected = Counter()
        self.counts = Counter()     # late commands, clipped duties, negative commands, ...
        self.period = Timing('achieved_period')   # between ticks
        self.latency = Timing('command_latency')  # measurement n taken -> command n applied
        self._taken = [math.nan] * _LATENCY_WINDOW
        self._last_tick = None
        self._t0 = None             # instant of sample 0
        self.n = 0                  # next sample to measure
        self.held_n = -1
        self.held = (0.0, 0.0)
        self.supply = p['supply_voltage']
        self.coils = []
        self.adc = None
        self.beacon = None          # heartbeat GPIO line for a hardware watchdog
        self.link = link
        try:
            if p['adc'] == 'buffered':
                self.adc = BufferedAdc(p['root'], channels[0][0], [c for _, c in channels],
                                       p['adc_buffer_length'], write)
            else:
                self.adc = SysfsAdc(p['root'], channels)
            for side in ('l', 'u'):
                pwm = PwmChannel(p['root'], p['pwm_chip'], p[f'pwm_channel_{side}'],
                                 p['pwm_period'], p['pwm_polarity'], write)
                self.coils.append(_Coil(pwm, None))
                pwm.setup(p['export_timeout'])
                self.coils[-1].line = make_line(p['direction'], p['root'], p['gpio_chip'],
                                                p[f'direction_line_{side}'], write,
                                                p['export_timeout'])
            self.beacon = make_line(p['heartbeat_gpio'], p['root'], p['gpio_chip'],
                                    p['heartbeat_line'], write, p['export_timeout'])
        except BaseException:
            self.close()
            raise

    # -- sample ---------------------------------------------------------------

    def _guard(self, fn, *args):
        try:
            return fn(*args)
        except Exception as err:
            if not self.safety.latched:
                self.safety.trip('exception', f'{type(err).__name__}: {err}')
            self._off()
            raise

    def read(self, now, slot=None):
        """Measure at ``now`` (s, monotonic) the sample of the caller's ``slot``
        (its index on the caller's deadlines, skipped slots counted, so a
        skipped slot is a gap in ``n``; None: the next index), check safety,
        refresh the outputs; return the measurement tuple, or None before a
        buffered ADC delivered its first scan."""
        return self._guard(self._read, now, slot)

    def _read(self, now, slot):
        if self.link is not None:
            try:
                self.link.beat()
            except GuardLost as err:   # latched: _guard switches off, the node stops
                self.safety.trip('guard_lost', str(err))
                raise
        if self.beacon is not None:
            self.beacon.set(not self.beacon.active)
        volts = self.adc.read()
        if volts is None:
            self.counts['adc_no_data'] += 1
            return None
        if self._last_tick is not None:
            self.period.add(now - self._last_tick)
        self._last_tick = now
        if self._t0 is None:
            self._t0 = now
        n = self.n if slot is None else max(self.n, int(slot))
        self._taken[n % _LATENCY_WINDOW] = now
        x = dict(zip(self.quantities, (c(v) for c, v in zip(self._cal, volts))))
        y, i_l, i_u = x['position'], x['current_l'], x['current_u']
        self.supply = x.get('supply', self.p['supply_voltage'])
        self.safety.check(now, i_l, i_u, self.supply)
        if self.safety.safe or self.held_n < 0 or 'supply' in x:
            self._output()    # off at once after a trip; the duty follows a measured supply
        source = self.p['flux_source']
        if source == 'reconstructed':
            m = self.model
            g_l, g_u = m.gaps(min(max(y, -m.y_seat), m.y_seat))
            phi_l, phi_u = m.flux_from_current(i_l, g_l), m.flux_from_current(i_u, g_u)
        elif source == 'search_coil':
            phi_l, phi_u = x['flux_l'], x['flux_u']
        else:
            phi_l = phi_u = math.nan
        self.n = n + 1
        return MEASUREMENT.row(n=float(n), t=now - self._t0, y=y, i_l=i_l, i_u=i_u, phi_l=phi_l,
                               phi_u=phi_u)

    # -- command --------------------------------------------------------------

    def write(self, n, u_l, u_u, now):
        """Apply and hold voltage command ``n`` received at ``now``.

        Raises :class:`emv_plant.plant.Rejected` (``non_finite``, ``bad_index``,
        ``future``: not yet measured, ``stale``: not newer than the held one),
        counted in :attr:`rejected`; a rejected command never reaches the PWM.
        A command for a sample already passed is applied and counted late.
        """
        try:
            check_command(n, u_l, u_u)
            if n >= self.n:
                raise Rejected('future', f'command for sample {int(n)}, '
                               f'last measured {self.n - 1}')
            if n <= self.held_n:
                raise Rejected('stale', f'command for sample {int(n)}, holding {self.held_n}')
        except Rejected as err:
            self.rejected[err.cause] += 1
            raise
        if n < self.n - 1:
            self.counts['late_commands'] += 1
        if self.n - n <= _LATENCY_WINDOW:
            self.latency.add(now - self._taken[int(n) % _LATENCY_WINDOW])
        self.held_n = int(n)
        self.held = self.safety.limit(u_l, u_u)
        self.safety.command(now)
        self._guard(self._output)

    def emergency_stop(self, active):
        """``True`` latches the emergency stop; ``False`` changes nothing
        (re-arming needs a restart)."""
        if active and self.safety.latched != 'emergency_stop':
            self.safety.trip('emergency_stop', 'emergency-stop topic set')
            self._guard(self._off)

    # -- outputs --------------------------------------------------------------

    def _output(self):
        if self.safety.safe or self.held_n < 0:
            self._off()
            return
        for coil, u in zip(self.coils, self.held):
            if u < 0.0 and coil.line is None:
                self.counts['negative_to_zero'] += 1
                u = 0.0
            duty = abs(u) / self.supply
            if duty > self.p['max_duty']:
                self.counts['duty_clipped'] += 1
                duty = self.p['max_duty']
            coil.apply(duty, u < 0.0)

    def _off(self):
        for coil in self.coils:
            coil.off()

    def close(self):
        """Safe state, then release the lines and the ADC, then close the guard's
        heartbeat (its end tells the guard the loop stopped on purpose); every
        step is tried.  Returns the errors."""
        lines = [line for line in [c.line for c in self.coils] + [self.beacon]
                 if line is not None]
        return attempt([c.off for c in self.coils] + [line.release for line in lines] +
                       [c.pwm.close for c in self.coils] +
                       [x.close for x in (self.adc, self.link) if x is not None])

    def status(self):
        """Counters for logs and diagnostics: flat, except ``rejected`` and
        ``trips`` per cause (``emv_common.diagnostics`` flattens them); ``fault``
        names a latched trip, ``warning`` the conditions holding the coils off."""
        s = self.safety
        out = {'sample': self.n, 'held_sample': self.held_n,
               'rejected': dict(self.rejected), 'trips': dict(s.trips),
               'late_commands': self.counts['late_commands'],
               'fault': f'{s.latched} trip: coils off until restart' if s.latched else '',
               'warning': ', '.join(sorted(s.holding))}
        out.update({k: v for k, v in sorted(self.counts.items()) if k != 'late_commands'})
        out.update(self.period.figures())
        out.update(self.latency.figures())
        return out
