"""Calibration of the bench's ADC channels from YAML (pure Python, no ROS).

Each measured quantity names its IIO channel and maps the channel's voltage
``v`` (V, after the IIO scale) to SI units, either linearly,
``x = gain * v + offset``, or by a table of ``[v, x]`` points with strictly
increasing ``v``, interpolated linearly inside and extrapolated along the
end segments outside.  Example (``config/calibration_example.yaml``)::

    position:  {device: 0, channel: 0, gain: 2.424e-3, offset: -4.0e-3}
    current_l: {device: 0, channel: 1, gain: 20.0, offset: -33.0}
    current_u: {device: 0, channel: 2, table: [[0.0, -33.0], [3.3, 33.0]]}
    supply:    {device: 0, channel: 3, gain: 100.0}

``position`` (m), ``current_l``, ``current_u`` (A) are required; ``supply``
(V) and the search-coil fluxes ``flux_l``, ``flux_u`` (Vs) are optional.
"""

import bisect
import math

import yaml

__all__ = ['Calibration', 'ChannelMap', 'OPTIONAL', 'REQUIRED', 'load_calibration']

REQUIRED = ('position', 'current_l', 'current_u')
OPTIONAL = ('supply', 'flux_l', 'flux_u')


class Calibration:
    """Volts of one ADC channel -> SI value; :meth:`inverse` for fake devices."""

    def __init__(self, gain=None, offset=0.0, table=None):
        if (gain is None) == (table is None):
            raise ValueError('a calibration needs either gain (and offset) or table')
        if table is not None:
            pts = [(float(v), float(x)) for v, x in table]
            if len(pts) < 2 or any(b[0] <= a[0] for a, b in zip(pts, pts[1:])):
                raise ValueError('a calibration table needs >= 2 points with strictly '
                                 f'increasing voltage, got {table}')
            xs = [x for _, x in pts]
            if not (all(b > a for a, b in zip(xs, xs[1:]))
                    or all(b < a for a, b in zip(xs, xs[1:]))):
                raise ValueError(f'a calibration table must be strictly monotonic, got {table}')
            self.v, self.x = [v for v, _ in pts], xs
        else:
            gain, offset = float(gain), float(offset)
            if not (math.isfinite(gain) and gain != 0.0 and math.isfinite(offset)):
                raise ValueError(f'calibration gain must be finite and non-zero and offset '
                                 f'finite, got gain {gain}, offset {offset}')
            self.v, self.x = [0.0, 1.0], [offset, offset + gain]

    @staticmethod
    def _interp(xs, ys, q):
        k = min(max(bisect.bisect_right(xs, q), 1), len(xs) - 1)
        x0, x1, y0, y1 = xs[k - 1], xs[k], ys[k - 1], ys[k]
        return y0 + (y1 - y0) * (q - x0) / (x1 - x0)

    def __call__(self, volts):
        """SI value of channel voltage ``volts``."""
        return self._interp(self.v, self.x, volts)

    def inverse(self, value):
        """Channel voltage that reads as ``value``."""
        if self.x[-1] > self.x[0]:
            return self._interp(self.x, self.v, value)
        return self._interp(self.x[::-1], self.v[::-1], value)


class ChannelMap:
    """IIO device and channel index plus :class:`Calibration` of one quantity."""

    def __init__(self, name, device, channel, calibration):
        self.name, self.device, self.channel = name, device, channel
        self.calibration = calibration


def load_calibration(path):
    """``{quantity: ChannelMap}`` from the YAML file ``path``.

    Raises ``ValueError`` naming the file and the offending entry.
    """
    try:
        with open(path) as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f'calibration file {path}: {err}') from None
    if not isinstance(doc, dict):
        raise ValueError(f'calibration file {path}: expected a mapping of quantities')
    unknown = set(doc) - set(REQUIRED) - set(OPTIONAL)
    missing = set(REQUIRED) - set(doc)
    if unknown or missing:
        raise ValueError(f'calibration file {path}: unknown {sorted(unknown)}, missing '
                         f'{sorted(missing)}; allowed: {REQUIRED + OPTIONAL}')
    out = {}
    for name, entry in doc.items():
        try:
            entry = dict(entry)
            device, channel = entry.pop('device', 0), entry.pop('channel')
            if not (type(device) is int and device >= 0 and type(channel) is int
                    and channel >= 0):
                raise ValueError(f'device and channel must be integers >= 0, got '
                                 f'{device!r}, {channel!r}')
            out[name] = ChannelMap(name, device, channel, Calibration(**entry))
        except (TypeError, KeyError, ValueError) as err:
            raise ValueError(f'calibration file {path}, {name}: {err}') from None
    return out
