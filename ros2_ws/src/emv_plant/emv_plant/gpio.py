"""Direction lines of an H-bridge power stage (seed 001's +V / 0 / -V modes).

One output line per coil: inactive = +V (positive voltage while the PWM is
on), active = -V.  Two back ends with the same ``set(active)`` /
``release()``:

* :class:`SysfsGpioLine`: the legacy ``/sys/class/gpio/gpioN/value``
  interface, file-backed and so testable under a fake root;
* :class:`GpiodLine`: the character device through libgpiod's Python
  binding (the optional ``gpiod`` package, v2 API), imported only when used.

:func:`line_off` drives a line another process set up inactive (the guard's
switch-off).  The same two back ends drive the optional heartbeat line.
"""

import os

from emv_plant.sysfs import Attribute, export, under, write_attr

__all__ = ['BACKENDS', 'GpiodLine', 'SysfsGpioLine', 'line_off', 'make_line']

BACKENDS = ('none', 'sysfs', 'gpiod')


class SysfsGpioLine:
    """GPIO ``line`` as an output through ``/sys/class/gpio`` below ``root``."""

    def __init__(self, root, line, write=write_attr, export_timeout=2.0):
        base = under(root, '/sys/class/gpio')
        self.path = _sysfs_path(root, line)
        self._write = write
        export(f'{base}/export', line, f'{self.path}/direction', timeout=export_timeout,
               write=write)
        write(f'{self.path}/direction', 'low')   # output, inactive, in one write
        # kept open (emv_plant.sysfs), unless a test records: a direction flip at a
        # release cost 30-45 us of a 100 us sample opening and closing it
        self._value = Attribute(f'{self.path}/value', writable=True) \
            if write is write_attr else None
        self.active = False

    def set(self, active):
        """Drive the line active (1) or inactive (0)."""
        if self._value is None:
            self._write(f'{self.path}/value', int(bool(active)))
        else:
            self._value.write(int(bool(active)))
        self.active = bool(active)

    def release(self):
        """Leave the line inactive (and close its file)."""
        self.set(False)
        if self._value is not None:
            self._value.close()
            self._value = None


class GpiodLine:
    """Line ``offset`` of the GPIO character device ``chip`` (e.g. ``/dev/gpiochip0``)."""

    def __init__(self, chip, offset):
        try:
            import gpiod
            from gpiod.line import Direction, Value
        except ImportError:
            raise ValueError("direction lines 'gpiod' need the gpiod package (libgpiod "
                             "Python binding, v2): pip install gpiod") from None
        self._values = (Value.INACTIVE, Value.ACTIVE)
        self.offset = offset
        self._request = gpiod.request_lines(chip, consumer='emv_driver', config={
            offset: gpiod.LineSettings(direction=Direction.OUTPUT,
                                       output_value=Value.INACTIVE)})
        self.active = False

    def set(self, active):
        """Drive the line active or inactive."""
        self._request.set_value(self.offset, self._values[bool(active)])
        self.active = bool(active)

    def release(self):
        """Leave the line inactive and give it back."""
        self.set(False)
        self._request.release()


def _sysfs_path(root, line):
    return under(root, f'/sys/class/gpio/gpio{line}')


def line_off(backend, root, chip, line, write=write_attr):
    """Drive ``line`` inactive without setting it up: sysfs writes ``value 0``
    if the line is exported (an unexported line drives nothing); gpiod
    requests the line inactive and gives it back, which succeeds only once
    the process that held it is gone."""
    if backend == 'sysfs':
        value = f'{_sysfs_path(root, line)}/value'
        if os.path.exists(value):
            write(value, 0)
    elif backend == 'gpiod':
        GpiodLine(under(root, chip), line).release()


def make_line(backend, root, chip, line, write=write_attr, export_timeout=2.0):
    """Direction line of ``backend`` (``'none'`` gives None)."""
    if backend == 'none':
        return None
    if backend == 'sysfs':
        return SysfsGpioLine(root, line, write, export_timeout)
    if backend == 'gpiod':
        return GpiodLine(under(root, chip), line)
    raise ValueError(f'direction backend must be one of {BACKENDS}, got {backend!r}')
