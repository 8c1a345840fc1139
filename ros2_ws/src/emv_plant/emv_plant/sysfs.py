"""Reading and writing Linux sysfs attributes under a configurable root
(``/`` on a bench, a temporary folder in tests).

An attribute is opened, read or written whole and closed each time: that
works for sysfs (which regenerates an attribute on every read from offset 0)
and for the regular files of a fake tree (whose writers replace them whole).
"""

import os
import time

__all__ = ['export', 'read_attr', 'under', 'write_attr']


def under(root, path):
    """``path`` (absolute, as on a bench) below ``root``."""
    return os.path.join(root, path.lstrip('/'))


def read_attr(path):
    """Text of the attribute at ``path``, stripped."""
    with open(path) as f:
        return f.read().strip()


def write_attr(path, value):
    """Write ``value`` (str or int) to the attribute at ``path``."""
    with open(path, 'w') as f:
        f.write(str(value))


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
