"""fake_device: a hardware-free actuator behind driver_node's files.

Builds a fake sysfs / dev tree under ``--root`` (PWM chip, IIO device with
raw, scale, scan elements and buffer files, GPIO export), then, on the wall
clock: emulates the kernel's export (an exported channel or line gets its
folder), reads the PWM files (and direction lines) of both coils, integrates
the actuator model with :class:`emv_plant.simulator.Simulator` under the
applied voltages ``+/- duty * supply`` (0 V while disabled), and writes the
ADC raw files from the true state through the inverse calibration.  It
prints one line per impact (the true impact velocity, which only the fake
knows), one line per change of a channel's ``enable`` as it saw it (with
the real-time instant, ns, taken after it read the file: the write came
before it), and a JSON summary at exit (SIGINT / SIGTERM).

It runs like a rig whose PWM and ADC share one clock: it wakes at every
boundary of its integration step (``--step``; run_testbench gives the
loop's sample time, at least 50 us), writes the ADC of the state at the
boundary (a conversion triggered by the PWM period: a reading is 0 to one
step old), latches the duties and directions the files hold now (a PWM takes
a new duty at the start of its period: a command acts 0 to one step after
it is written) and integrates the step that starts there under them, ahead
of its boundary.  It
reads the files again only after the driver wrote one (inotify on the tree's
folders).
Before this it polled: a measurement up to a poll old and a command acting
up to a poll late, 130 us each at 10 kHz, a delay the designs do not hold
(docs/realtime.md).

The armature rests on its initial seat until the PWM channel of that seat's
coil is first enabled; the simulation then starts with that coil in the
steady state of the voltage first applied to it (as if it had been holding for a long
time; 0 V: released at that instant, the seed papers' idealisation).

Run: ``fake_device --root /tmp/bench --calibration calibration_example.yaml``
(``ros2 run emv_plant fake_device ...``); it writes ``<root>/fake_device.ready``
once the tree exists.  No ROS: it speaks only files, kept open and written
in place after start-up as the driver does (:class:`emv_plant.sysfs.Attribute`).
Put the tree on a tmpfs (``/dev/shm``): on a disk every write costs journal
writes.
"""

import argparse
import json
import math
import os
import signal
import sys
import time

from inotify_simple import INotify, flags

from emv_plant.calibration import load_calibration
from emv_plant.driver import PARAMETERS
from emv_plant.iio import device_path
from emv_plant.models import MODELS, make_model
from emv_plant.realtime import Timing, pin_to_cpu, precise_sleep
from emv_plant.simulator import Simulator
from emv_plant.sysfs import Attribute, under

__all__ = ['FakeDevice', 'main', 'make_tree']

_DEFAULTS = {s.name: s.default for s in PARAMETERS}
READY = 'fake_device.ready'
_PWM_FILES = {'period': '0', 'duty_cycle': '0', 'enable': '0', 'polarity': 'normal'}
_GPIO_FILES = {'direction': 'in', 'value': '0'}
# samples one iteration integrates at most; beyond, the fake has fallen behind
_MAX_CATCH_UP = 1000


def _put(path, text):
    """Create (or replace) the file at ``path`` whole: the tree's set-up."""
    tmp = f'{path}.tmp'
    with open(tmp, 'w') as f:
        f.write(text)
    os.replace(tmp, path)


def _files(folder, files):
    os.makedirs(folder, exist_ok=True)
    for name, text in files.items():
        _put(f'{folder}/{name}', text)


def make_tree(root, calibration, pwm_chip=0, pwm_channels=(0, 1), bits=16, vref=3.3,
              exported=False, gpio=True):
    """Create the fake tree; return the IIO scale (mV per LSB).

    ``calibration`` is ``{quantity: ChannelMap}``.  With ``exported`` the
    PWM channels exist at once; otherwise they appear when exported.
    """
    scale = vref * 1e3 / (1 << bits)
    chip = under(root, f'/sys/class/pwm/pwmchip{pwm_chip}')
    _files(chip, {'export': '', 'unexport': '', 'npwm': str(max(pwm_channels) + 1)})
    if exported:
        for ch in pwm_channels:
            _files(f'{chip}/pwm{ch}', _PWM_FILES)
    if gpio:
        _files(under(root, '/sys/class/gpio'), {'export': '', 'unexport': ''})
    for device in sorted({c.device for c in calibration.values()}):
        dev = device_path(root, device)
        _files(dev, {'name': 'fake-adc', 'in_voltage_scale': f'{scale:.9f}'})
        _files(f'{dev}/buffer', {'enable': '0', 'length': '2'})
        os.makedirs(under(root, '/dev'), exist_ok=True)
        _put(under(root, f'/dev/iio:device{device}'), '')
        channels = sorted(c.channel for c in calibration.values() if c.device == device)
        for k, ch in enumerate(channels):
            _put(f'{dev}/in_voltage{ch}_raw', '0')
            _files(f'{dev}/scan_elements', {f'in_voltage{ch}_en': '0',
                                            f'in_voltage{ch}_index': str(k),
                                            f'in_voltage{ch}_type': f'le:u{bits}/16>>0'})
    return scale


class FakeDevice:
    """The simulated actuator behind the files (see the module docstring)."""

    def __init__(self, root, calibration, model, supply=0.0, step=1.0e-4,
                 initial_state='closed', pwm_chip=0, pwm_channels=(0, 1),
                 direction_lines=None, bits=16, vref=3.3):
        self.root = root
        self.cal = calibration
        self.model = make_model(model)
        self.supply = supply or self.model.default_supply
        self.step = step
        self.initial_state = initial_state
        self.bits = bits
        self.scale = make_tree(root, calibration, pwm_chip, pwm_channels, bits, vref)
        self.chip = under(root, f'/sys/class/pwm/pwmchip{pwm_chip}')
        self.pwm = [f'{self.chip}/pwm{ch}' for ch in pwm_channels]
        self.gpio = under(root, '/sys/class/gpio')
        self.lines = direction_lines
        self.sim = None
        self.contacts = []
        self.t0 = None
        self.iterations = 0
        self.poll_period = Timing('poll_period')
        self._last_poll = None
        #: most samples one iteration had to integrate, and iterations that fell
        #: more than _MAX_CATCH_UP samples behind (the rest of those samples is lost)
        self.most_behind = 0
        self.lost_samples = 0
        self._now = None
        self._raw = {}
        # (quantity, volts from its value, raw file) of each ADC channel
        self._adc = [(name, c.calibration.inverse,
                      f'{device_path(root, c.device)}/in_voltage{c.channel}_raw')
                     for name, c in calibration.items()]
        self._value = {}        # ADC quantity -> the value its file shows
        self._enabled = (False, False)
        self._open = {}         # path -> Attribute
        # whether the driver wrote since the last iteration: inotify on the tree's
        # folders, so an iteration without a write reads no file (the PWM, direction
        # and export files it read every time cost 40 us of a 100 us sample)
        self._notify = INotify(nonblocking=True)
        self._folders = {}      # watch descriptor -> folder
        for folder in (self.chip, self.gpio):
            self._watch(folder)
        self._u = (0.0, 0.0)    # the coil voltages latched at the last step boundary
        self._applied = None    # voltages() as the files held at the last change
        self.shown = None        #: the state the ADC files show (at the last boundary)
        # the compiled kernel loads (or compiles) now, not in the first sample
        Simulator(self.model, step, initial_state, compiled=True)
        seat = 1 if initial_state == 'closed' else -1
        self.write_adc(self.model.seated_state(seat, 0.0))
        _put(f'{root}/{READY}', str(os.getpid()))

    def _watch(self, folder):
        if os.path.isdir(folder) and folder not in self._folders.values():
            self._folders[self._notify.add_watch(folder, flags.MODIFY | flags.MOVED_TO)] = folder

    def _take_changes(self):
        """True if the driver wrote a file since the last call; the caller then
        reads every file again.  (Not only those the events name: a direction
        line and a duty written just after the events were read would otherwise
        latch the new duty with the old direction, a pulse of the wrong polarity.)"""
        return any(event.wd in self._folders for event in self._notify.read(timeout=0))

    def _exports(self):
        for export, template, files in ((f'{self.chip}/export', f'{self.chip}/pwm{{}}',
                                         _PWM_FILES),
                                        (f'{self.gpio}/export', f'{self.gpio}/gpio{{}}',
                                         _GPIO_FILES)):
            attr = self._file(export, writable=True)
            text = attr.read() if attr else ''
            if text:
                folder = template.format(int(text))
                if not os.path.isdir(folder):
                    _files(folder, files)
                    self._watch(folder)
                attr.clear()

    def _file(self, path, writable=False):
        """The file at ``path`` kept open (None while it does not exist): its
        writers write it in place, so a kept descriptor sees every value."""
        attr = self._open.get(path)
        if attr is None:
            try:
                attr = self._open[path] = Attribute(path, writable)
            except FileNotFoundError:
                return None
        return attr

    def _read(self, path):
        attr = self._file(path)
        if attr is None:
            raise FileNotFoundError(path)
        return attr.read()

    def voltages(self):
        """``(u_l, u_u, enabled_l, enabled_u)``: coil voltages the PWM (and
        direction) files apply now, and which channels are enabled."""
        out, enabled = [], [False, False]
        for k, path in enumerate(self.pwm):
            try:
                if self._read(f'{path}/enable') != '1':
                    out.append(0.0)
                    continue
                enabled[k] = True
                duty = int(self._read(f'{path}/duty_cycle')) / int(self._read(f'{path}/period'))
            except (OSError, ValueError, ZeroDivisionError):
                out.append(0.0)
                continue
            negative = False
            if self.lines is not None:
                try:
                    negative = self._read(f'{self.gpio}/gpio{self.lines[k]}/value') == '1'
                except FileNotFoundError:
                    pass
            out.append(-duty * self.supply if negative else duty * self.supply)
        return out[0], out[1], enabled[0], enabled[1]

    def write_adc(self, state):
        """Write the raw ADC files of what the sensors read of model ``state``."""
        if state == self.shown:
            return              # (a held seat: the same values)
        self.shown = list(state)
        m = self.model
        i_l, i_u = m.currents(state)
        phi_l, phi_u = m.fluxes(state)
        values = {'position': state[0], 'current_l': i_l, 'current_u': i_u,
                  'supply': self.supply, 'flux_l': phi_l, 'flux_u': phi_u}
        top, scale = (1 << self.bits) - 1, self.scale
        for name, inverse, path in self._adc:
            value = values[name]
            if self._value.get(name) == value:
                continue             # (the supply: constant)
            self._value[name] = value
            raw = min(max(round(inverse(value) * 1e3 / scale), 0), top)
            if self._raw.get(name) != raw:   # only what changed
                self._file(path, writable=True).write(raw)
                self._raw[name] = raw

    def poll(self, now):
        """One iteration at ``now`` (s, monotonic), just after a step boundary.

        First the ADC shows the state at this boundary (a conversion triggered
        by the PWM period), integrated in the iteration before, so the files
        change as the boundary passes, not one integration later; then what
        the files apply now is latched for the step that starts here (a PWM
        takes a new duty at the start of its period) and that step is
        integrated ahead.  (Integrating first and writing after, the ADC
        lagged its boundary by 35 us p50 and, at a 50 us step, by 50-450 us
        near the seat, varying from sample to sample: positions a varying part
        of a sample old, which made the loop's impact figures wrong.)"""
        self.iterations += 1
        if self._last_poll is not None:
            self.poll_period.add(now - self._last_poll)
        self._last_poll = self._now = now
        if self.sim is not None:
            if not self._catch_up(now):
                return                  # woke before the boundary
            self.write_adc(self.sim.state)
        if self._take_changes() or self._applied is None:
            # (in flight the ADC writes alone take most of a 50 us step: the files'
            # voltages are worked out again only when the driver wrote one)
            self._exports()
            self._applied = self.voltages()
            self._report_enables(self._applied[2:])
        u_l, u_u, on_l, on_u = self._applied
        if self.sim is None:
            seat = 1 if self.initial_state == 'closed' else -1
            if not (on_u if seat > 0 else on_l):
                return
            self.sim = Simulator(self.model, self.step, self.initial_state, compiled=True)
            self.sim.state = self.model.seated_state(seat, max(u_u if seat > 0 else u_l, 0.0))
            self.t0 = self._started_at = now
            self.write_adc(self.sim.state)
        self._u = (u_l, u_u)
        self._integrate()               # the step that starts at this boundary, ahead

    def _catch_up(self, now):
        """Integrate the steps whose boundaries passed unseen (the device fell
        behind) so that the state ahead is this boundary's; False before it."""
        behind = int((now - self.t0) / self.step) - self.sim.n
        if behind < 0:
            return False
        self.most_behind = max(self.most_behind, behind)
        if behind > _MAX_CATCH_UP:     # lost: the clock moves on without them
            self.lost_samples += behind - _MAX_CATCH_UP
            self.t0 += (behind - _MAX_CATCH_UP) * self.step
        for _ in range(min(behind, _MAX_CATCH_UP)):
            self._integrate()
        return True

    def _integrate(self):
        for c in self.sim.step(*self._u):
            self.contacts.append(c)
            print(f"fake_device: impact on {'upper' if c.seat > 0 else 'lower'} seat at "
                  f't = {c.t:.6f} s, v = {c.v:+.4f} m/s', flush=True)

    def next_boundary(self):
        """Monotonic instant (s) of the next step boundary (the state integrated
        ahead is due there), or None before the start."""
        return None if self.sim is None else self.t0 + self.sim.n * self.step

    def _report_enables(self, enabled):
        if enabled != self._enabled:
            seen = time.time_ns()
            for path, was, on in zip(self.pwm, self._enabled, enabled):
                if on != was:
                    print(f"fake_device: {os.path.basename(path)} {'enabled' if on else 'disabled'}"
                          f' at real time {seen} ns', flush=True)
            self._enabled = enabled

    def summary(self):
        """What happened, for the caller (JSON-serialisable)."""
        sim = self.sim
        wall = self._now - self._started_at if sim else 0.0
        shown = sim.t - self.step if sim else 0.0    # (the last step is integrated ahead)
        poll = self.poll_period.figures()
        return {'contacts': [{'t': c.t, 'v': c.v, 'seat': c.seat} for c in self.contacts],
                'seat': sim.seat if sim else (1 if self.initial_state == 'closed' else -1),
                'y': self.shown[0] if sim else math.nan, 't': shown,
                'iterations': self.iterations, 'step': self.step,
                # its own real time: simulated over wall time, and how far it fell behind
                'realtime_factor': shown / wall if wall > 0.0 else None,
                'most_behind_samples': self.most_behind, 'lost_samples': self.lost_samples,
                'poll_period_p50_s': poll['poll_period_p50_s'],
                'poll_period_p99_s': poll['poll_period_p99_s'],
                'poll_period_max_s': poll['poll_period_max_s']}


def main(argv=None):
    """Entry point of the ``fake_device`` executable."""
    ap = argparse.ArgumentParser(prog='fake_device', description=__doc__.split('\n')[0])
    ap.add_argument('--root', required=True, help='fake tree folder (created)')
    ap.add_argument('--calibration', required=True, help='the driver\'s calibration YAML')
    ap.add_argument('--model', default=_DEFAULTS['model'], choices=sorted(MODELS))
    ap.add_argument('--supply', type=float, default=0.0, help='V; 0 = the model\'s rig supply')
    ap.add_argument('--step', type=float, default=1.0e-4, help='integration sample (s)')
    ap.add_argument('--initial-state', default='closed', choices=('closed', 'open'))
    ap.add_argument('--pwm-chip', type=int, default=_DEFAULTS['pwm_chip'])
    ap.add_argument('--pwm-channels', type=int, nargs=2,
                    default=(_DEFAULTS['pwm_channel_l'], _DEFAULTS['pwm_channel_u']))
    ap.add_argument('--direction-lines', type=int, nargs=2, default=None,
                    help='sysfs GPIO lines of the lower / upper coil (H-bridge)')
    ap.add_argument('--poll', type=float, default=3.0e-4,
                    help='s slept between iterations until the armature is released; '
                    'then the device wakes at every step boundary')
    ap.add_argument('--summary', help='also write the JSON summary to this file')
    ap.add_argument('--priority', type=int, default=0,
                    help='SCHED_FIFO priority (0: leave it): the physics, which on a rig '
                    'never waits for the CPU')
    ap.add_argument('--cpu', type=int, default=-1,
                    help='the CPU it runs on (-1: any), apart from the real-time loop')
    a = ap.parse_args(argv)
    try:
        cal = load_calibration(a.calibration)
    except ValueError as err:
        print(f'fake_device: {err}', file=sys.stderr)
        return 2
    os.makedirs(a.root, exist_ok=True)
    dev = FakeDevice(a.root, cal, a.model, a.supply, a.step, a.initial_state, a.pwm_chip,
                     tuple(a.pwm_channels), a.direction_lines)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    print(f'fake_device: {dev.model.name}, supply {dev.supply} V, tree {a.root}', flush=True)
    if a.priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
        except OSError as err:
            print(f'fake_device: not at SCHED_FIFO {a.priority}: {err}', file=sys.stderr)
    try:
        pin_to_cpu(a.cpu)
    except (OSError, ValueError) as err:
        print(f'fake_device: not on CPU {a.cpu}: {err}', file=sys.stderr)
    pause = a.poll
    precise_sleep()    # a pause as asked, not 50 us more
    while not stop:
        dev.poll(time.monotonic())
        wake = dev.next_boundary()
        time.sleep(pause if wake is None else max(wake - time.monotonic(), 0.0))
    summary = json.dumps(dev.summary())
    print('fake_device summary: ' + summary, flush=True)
    if a.summary:
        with open(a.summary, 'w') as f:
            f.write(summary + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
