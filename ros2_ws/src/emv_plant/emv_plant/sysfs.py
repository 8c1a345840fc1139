"""Reading and writing Linux sysfs attributes under a configurable root
(``/`` on a bench, a temporary folder in tests).

Set-up paths open, read or write an attribute whole and close it each time
(:func:`read_attr`, :func:`write_attr`).  The per-sample path keeps its few
attributes open (:class:`Attribute`): a read is ``pread`` at offset 0 (sysfs
regenerates an attribute on every read from offset 0), a write is ``pwrite``
of the value and a newline at offset 0 (sysfs stores take a trailing
newline).  Opening and closing cost about 20 us per attribute here, a fifth
of a 10 kHz sample.  A fake tree's regular files are written in place the
same way; a shorter value leaves old bytes after its newline, so every
reader takes the first line only.
"""

import os
import time

__all__ = ['Attribute', 'export', 'read_attr', 'under', 'write_attr']


def under(root, path):
    """``path`` (absolute, as on a bench) below ``root``."""
    return os.path.join(root, path.lstrip('/'))


def read_attr(path):
    """Text of the attribute at ``path``: its first line, stripped."""
    with open(path) as f:
        return f.readline().strip()


def write_attr(path, value):
    """Write ``value`` (str or int) to the attribute at ``path``."""
    with open(path, 'w') as f:
        f.write(str(value))


class Attribute:
    """One attribute kept open for reads and writes at offset 0 (module docstring)."""

    _SIZE = 64    # bytes read: every attribute of the bench is shorter

    def __init__(self, path, writable=False):
        self.path = path
        self.fd = os.open(path, os.O_RDWR if writable else os.O_RDONLY)

    def read(self):
        """The first line, stripped."""
        return os.pread(self.fd, self._SIZE, 0).split(b'\n', 1)[0].decode().strip()

    def write(self, value):
        """Store ``value`` (str or int)."""
        os.pwrite(self.fd, f'{value}\n'.encode(), 0)

    def clear(self):
        """Empty the file (a fake tree's export files)."""
        os.ftruncate(self.fd, 0)

    def close(self):
        os.close(self.fd)


def export(export_path, number, ready_path, timeout=2.0, poll=0.01, write=write_attr):
    """Export ``number`` through ``export_path`` (a PWM channel, a GPIO line)
    unless ``ready_path`` exists, then wait until ``ready_path`` is writable.

    After an export the kernel creates the attribute folder at once, but udev
    sets its owner and mode a moment later: opening it for writing is retried
    every ``poll`` seconds on ``FileNotFoundError`` / ``PermissionError`` for
    up to ``timeout`` seconds.  Raises ``TimeoutError`` naming the path.
    """
    if not os.path.exists(ready_path):
        write(export_path, number)
    end = time.monotonic() + timeout
    while True:
        try:
            with open(ready_path, 'r+'):
                return
        except (FileNotFoundError, PermissionError) as err:
            if time.monotonic() >= end:
                raise TimeoutError(f'{ready_path} not writable {timeout} s after exporting '
                                   f'{number} through {export_path}: {err}') from None
        time.sleep(poll)
