"""ADC channels through the Linux Industrial I/O (IIO) interface (pure Python).

Per the kernel's IIO ABI a channel reads ``(raw + offset) * scale``
millivolts, with ``in_voltageY_raw``, ``in_voltageY_scale`` (or the shared
``in_voltage_scale``) and the optional ``in_voltageY_offset`` in
``/sys/bus/iio/devices/iio:deviceX/``.  Two ways to read:

* :class:`SysfsAdc`: one ``in_voltageY_raw`` read per channel and sample
  (each read is a conversion: simple, slow, samples not simultaneous);
* :class:`BufferedAdc`: the device's triggered buffer, scans read from
  ``/dev/iio:deviceX`` at the trigger's rate (``scan_elements/*_en``,
  ``*_index``, ``*_type`` = ``[be|le]:[s|u]bits/storagebits[Xrepeat]>>shift``,
  ``buffer/length``, ``buffer/enable``); the newest complete scan is used.
  In a fake tree ``/dev/iio:deviceX`` may be a regular file or a FIFO.

Scale and offset are read once, at start-up.
"""

import glob
import os
import re

from emv_plant.sysfs import Attribute, read_attr, under, write_attr

__all__ = ['BufferedAdc', 'ScanElement', 'SysfsAdc', 'device_path', 'parse_type']

_TYPE = re.compile(r'^(be|le):([su])(\d+)/(\d+)(?:X(\d+))?>>(\d+)$')


def device_path(root, device):
    """sysfs folder of IIO device number ``device`` below ``root``."""
    return under(root, f'/sys/bus/iio/devices/iio:device{device}')


def _scale_offset(dev, channel):
    """``(scale, offset)`` of ``in_voltage<channel>`` (mV per LSB, LSB)."""
    for name in (f'in_voltage{channel}_scale', 'in_voltage_scale'):
        if os.path.exists(f'{dev}/{name}'):
            scale = float(read_attr(f'{dev}/{name}'))
            break
    else:
        raise ValueError(f'{dev}: no in_voltage{channel}_scale or in_voltage_scale')
    path = f'{dev}/in_voltage{channel}_offset'
    return scale, float(read_attr(path)) if os.path.exists(path) else 0.0


class SysfsAdc:
    """``channels`` = ``[(device, channel), ...]`` read through sysfs."""

    def __init__(self, root, channels):
        self.attrs, self.factors = [], []
        try:
            for device, channel in channels:
                dev = device_path(root, device)
                scale, offset = _scale_offset(dev, channel)
                self.attrs.append(Attribute(f'{dev}/in_voltage{channel}_raw'))
                self.factors.append((offset, scale * 1e-3))
        except BaseException:
            self.close()
            raise

    def read(self):
        """Voltages (V) of the channels, in order."""
        return [(int(a.read()) + off) * k for a, (off, k) in zip(self.attrs, self.factors)]

    def close(self):
        """Release the channels' files."""
        for a in self.attrs:
            a.close()
        self.attrs = []


class ScanElement:
    """Layout of one channel inside a buffered scan."""

    def __init__(self, index, type_text):
        self.index = index
        (self.big_endian, self.signed, self.bits, self.storage_bytes, self.repeat,
         self.shift) = parse_type(type_text)
        self.offset = 0   # byte offset inside a scan, set by BufferedAdc

    def decode(self, scan):
        """Integer value of this element (its first repeat) in ``scan`` bytes."""
        chunk = scan[self.offset:self.offset + self.storage_bytes]
        word = int.from_bytes(chunk, 'big' if self.big_endian else 'little') >> self.shift
        word &= (1 << self.bits) - 1
        if self.signed and word >> (self.bits - 1):
            word -= 1 << self.bits
        return word


def parse_type(text):
    """``(big_endian, signed, bits, storage_bytes, repeat, shift)`` of a scan type."""
    m = _TYPE.match(text.strip())
    if not m or int(m.group(4)) % 8 or int(m.group(3)) > int(m.group(4)):
        raise ValueError(f"IIO scan type '{text}' not understood "
                         "(expected [be|le]:[s|u]bits/storagebits[Xrepeat]>>shift)")
    return (m.group(1) == 'be', m.group(2) == 's', int(m.group(3)), int(m.group(4)) // 8,
            int(m.group(5) or 1), int(m.group(6)))


class BufferedAdc:
    """``channels`` (all of IIO ``device``) read from its triggered buffer.

    Enables exactly these scan elements (disabling the others), sets
    ``buffer/length`` and enables the buffer; :meth:`close` disables it.
    """

    def __init__(self, root, device, channels, buffer_length=64, write=write_attr):
        dev = device_path(root, device)
        self._dev, self._write = dev, write
        scan = f'{dev}/scan_elements'
        if read_attr(f'{dev}/buffer/enable') != '0':
            write(f'{dev}/buffer/enable', 0)   # scan elements change only while disabled
        wanted = {f'{scan}/in_voltage{c}_en' for c in channels}
        for en in sorted(glob.glob(f'{scan}/*_en')):
            on = en in wanted
            if read_attr(en) != str(int(on)):
                write(en, int(on))
        missing = [c for c in channels if not os.path.exists(f'{scan}/in_voltage{c}_en')]
        if missing:
            raise ValueError(f'{scan}: no scan element for channel(s) {missing}')
        elements = {c: ScanElement(int(read_attr(f'{scan}/in_voltage{c}_index')),
                                   read_attr(f'{scan}/in_voltage{c}_type'))
                    for c in set(channels)}
        align, pos = 1, 0
        for e in sorted(elements.values(), key=lambda e: e.index):   # kernel packing rule
            pos = -(-pos // e.storage_bytes) * e.storage_bytes
            e.offset = pos
            pos += e.storage_bytes * e.repeat
            align = max(align, e.storage_bytes)
        size = -(-pos // align) * align
        self.scan_size = size
        self.elements = [elements[c] for c in channels]
        self.factors = [_scale_offset(dev, c) for c in channels]
        write(f'{dev}/buffer/length', buffer_length)
        write(f'{dev}/buffer/enable', 1)
        self._fd = os.open(under(root, f'/dev/iio:device{device}'), os.O_RDONLY | os.O_NONBLOCK)
        self._pending = b''
        self._last = None
        self.scans = 0

    def read(self):
        """Voltages (V) of the newest complete scan; the previous one if none came
        since the last call; None before the first."""
        data = self._pending
        while True:
            try:
                chunk = os.read(self._fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            data += chunk
        whole = len(data) // self.scan_size
        if whole:
            self.scans += whole
            end = whole * self.scan_size
            scan = data[end - self.scan_size:end]
            self._last = [(e.decode(scan) + off) * scale * 1e-3
                          for e, (scale, off) in zip(self.elements, self.factors)]
            data = data[end:]
        self._pending = data
        return self._last

    def close(self):
        """Disable the buffer and close the device."""
        try:
            self._write(f'{self._dev}/buffer/enable', 0)
        finally:
            os.close(self._fd)
