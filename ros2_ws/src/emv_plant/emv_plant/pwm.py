"""One channel of the Linux PWM sysfs interface (pure Python, no ROS).

``/sys/class/pwm/pwmchipN/pwmM/{period,duty_cycle,polarity,enable}``, times
in nanoseconds.  The kernel rejects every state with ``duty_cycle > period``
or ``period = 0`` (EINVAL) and a polarity change while enabled (EBUSY), so
:meth:`PwmChannel.setup` writes, reading the current state first:
``enable 0`` (if enabled), ``duty_cycle 0`` (if a period is set: always
valid then), ``period``, ``polarity`` (if it differs), and leaves the
channel disabled.  Afterwards only ``duty_cycle`` (0 <= duty <= period)
and ``enable`` change; :meth:`PwmChannel.disable` writes ``duty_cycle 0``
then ``enable 0``.  Values already in the file are not written again,
except by :meth:`PwmChannel.off_steps`, the guard's switch-off of a channel
another process drove.
"""

from emv_plant.sysfs import Attribute, export, read_attr, under, write_attr

__all__ = ['PwmChannel']

POLARITIES = ('normal', 'inversed')
# attributes written every sample, kept open
_HOT = ('duty_cycle', 'enable')


class PwmChannel:
    """Output ``channel`` of ``pwmchip<chip>`` below ``root``.

    Parameters
    ----------
    root : str
        Prefix of ``/sys`` (``/`` on a bench).
    chip, channel : int
    period_ns : int
        PWM period (ns), > 0.
    polarity : {'normal', 'inversed'}
    write : callable
        ``write(path, value)``; tests pass a recording one.
    """

    def __init__(self, root, chip, channel, period_ns, polarity='normal', write=write_attr):
        if not (isinstance(period_ns, int) and period_ns > 0):
            raise ValueError(f'PWM period must be a positive integer of ns, got {period_ns!r}')
        if polarity not in POLARITIES:
            raise ValueError(f'PWM polarity must be one of {POLARITIES}, got {polarity!r}')
        self.chip_path = under(root, f'/sys/class/pwm/pwmchip{chip}')
        self.path = f'{self.chip_path}/pwm{channel}'
        self.channel = channel
        self.period = period_ns
        self.polarity = polarity
        self._write = write
        # the per-sample attributes kept open (emv_plant.sysfs), unless a test records
        self._open = {} if write is write_attr else None
        self.duty_ns = None
        self.enabled = None

    def _set(self, name, value):
        if self._open is None or name not in _HOT:
            self._write(f'{self.path}/{name}', value)
            return
        attr = self._open.get(name)
        if attr is None:
            attr = self._open[name] = Attribute(f'{self.path}/{name}', writable=True)
        attr.write(value)

    def close(self):
        """Release the attributes kept open (the channel stays as it is)."""
        for attr in (self._open or {}).values():
            attr.close()
        if self._open:
            self._open.clear()

    def setup(self, export_timeout=2.0):
        """Export the channel (retrying while udev sets permissions) and set
        period and polarity in the order the kernel accepts; leaves it disabled
        at duty 0."""
        export(f'{self.chip_path}/export', self.channel, f'{self.path}/period',
               timeout=export_timeout, write=self._write)
        if read_attr(f'{self.path}/enable') != '0':
            self._set('enable', 0)
        if read_attr(f'{self.path}/period') != '0':
            self._set('duty_cycle', 0)
        self._set('period', self.period)
        if read_attr(f'{self.path}/polarity') != self.polarity:
            self._set('polarity', self.polarity)
        self.duty_ns, self.enabled = 0, False

    def apply(self, duty):
        """Output duty cycle ``duty`` in [0, 1] (enabling the channel if needed)."""
        if not 0.0 <= duty <= 1.0:
            raise ValueError(f'duty cycle {duty!r} outside [0, 1]')
        ns = round(duty * self.period)
        if ns != self.duty_ns:
            self._set('duty_cycle', ns)
            self.duty_ns = ns
        if not self.enabled:
            self._set('enable', 1)
            self.enabled = True

    def disable(self):
        """Duty 0, then disabled: the output sits at its inactive level.

        Before :meth:`setup` completed only ``enable 0`` is written.
        """
        if self.duty_ns is None:
            self._set('enable', 0)
            self.enabled = False
            return
        if self.duty_ns != 0:
            self._set('duty_cycle', 0)
            self.duty_ns = 0
        if self.enabled is not False:
            self._set('enable', 0)
            self.enabled = False

    def off_steps(self):
        """``duty_cycle 0``, then ``enable 0``, as two steps for
        :func:`emv_plant.safety.attempt`, whatever this object last wrote."""
        return [lambda: self._set('duty_cycle', 0), lambda: self._set('enable', 0)]

    def is_enabled(self):
        """What the ``enable`` file says now (an unexported channel is off)."""
        try:
            return read_attr(f'{self.path}/enable') != '0'
        except FileNotFoundError:
            return False
