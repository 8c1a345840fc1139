"""Run estimators beside a controller's valve event and score them (no ROS).

The estimator is not in the loop: a controller core runs one event with
:func:`emv_controller.closed_loop.simulate_event`, every sample it was given
and every voltage applied are recorded, and the estimators replay them
afterwards, so the controller behaves exactly as without them.  Scores are
RMS errors against the simulator's truth over the samples where the true
armature is within a window of the landing seat, in flight and seated.
"""

import math
import time
from collections import namedtuple

from emv_controller.base import Sample, hold_voltage
from emv_controller.closed_loop import simulate_event

__all__ = ['Recording', 'Score', 'add_noise', 'record_event', 'replay', 'score']

#: samples as the core saw them, the voltages applied after each, the true
#: (y, v) at each sample, the model state the plant started from and the
#: simulate_event result
Recording = namedtuple('Recording', 'samples voltages truth initial_state result')

#: RMS position (m) and velocity (m/s) error over the window (flight and
#: seated) and over its in-flight samples only, sample counts of both, and
#: the update times (s) of correct + predict per sample
Score = namedtuple('Score', 'y_rms v_rms y_rms_flight v_rms_flight samples flight_samples '
                            'update_times')


class _Tap:
    """A controller core whose samples are recorded on the way in."""

    def __init__(self, core):
        self.core = core
        self.samples = []

    def start(self, feedforward=None):
        self.samples = []
        self.core.start(feedforward)

    def update(self, sample):
        self.samples.append(sample)
        return self.core.update(sample)

    def __getattr__(self, name):
        return getattr(self.core, name)


def record_event(core, model, held=True, direction='open', **options):
    """One event of ``core`` on ``model`` (``options`` as simulate_event's),
    recorded for :func:`replay` in the opening direction the core sees: a
    closing event's samples come mirrored by base.Mirrored, and its voltages
    and truth are mirrored here alike."""
    tap = _Tap(core)
    result = simulate_event(tap, model, held=held, direction=direction, **options)
    sign = 1.0 if direction == 'open' else -1.0
    voltages = [(r['u_l'], r['u_u'])[::int(sign)] for r in result.trace]
    truth = [(sign * r['y'], sign * r['v']) for r in result.trace]
    initial = model.seated_state(1, hold_voltage(model) if held else 0.0)
    return Recording(tap.samples, voltages, truth, initial, result)


def add_noise(recording, sensors):
    """The recording's samples as ``sensors`` would read them: Gaussian noise on
    position and currents (drawn in the order of emv_plant.sensors.Sensors),
    flux as the sensors' flux source gives it.  The recording must be of exact
    sensors with a flux sensor (noise off, flux 'measured')."""
    model, gauss, out = sensors.model, sensors.rng.gauss, []
    ys = model.y_seat
    for s in recording.samples:
        y = s.y + gauss(0.0, sensors.position_sigma(s.y))
        i_l = s.i_l + gauss(0.0, sensors.current_sigma)
        i_u = s.i_u + gauss(0.0, sensors.current_sigma)
        phi_l, phi_u = s.phi_l, s.phi_u
        if sensors.flux == 'reconstructed':
            g_l, g_u = model.gaps(min(max(y, -ys), ys))
            phi_l, phi_u = model.flux_from_current(i_l, g_l), model.flux_from_current(i_u, g_u)
        elif sensors.flux == 'none':
            phi_l = phi_u = math.nan
        out.append(Sample(s.k, s.t, y, i_l, i_u, phi_l, phi_u))
    return recording._replace(samples=out)


def replay(estimator, recording):
    """Estimates of ``estimator`` over the recording (after each correction)
    and the wall time (s) of each correct + predict."""
    estimator.reset(recording.initial_state)
    estimates, times = [], []
    clock = time.perf_counter
    for sample, (u_l, u_u) in zip(recording.samples, recording.voltages):
        t0 = clock()
        estimates.append(estimator.correct(sample))
        estimator.predict(u_l, u_u)
        times.append(clock() - t0)
    return estimates, times


def score(estimates, recording, y_seat, window=0.3e-3, times=()):
    """:class:`Score` of position / velocity estimates (objects with ``y``, ``v``
    or ``(y, v)`` pairs) over the samples whose true position lies within
    ``window`` of the lower seat."""
    err, flight = [], []
    for est, (y, v) in zip(estimates, recording.truth):
        if y + y_seat > window:
            continue
        ey, ev = (est.y, est.v) if hasattr(est, 'y') else est
        e = (ey - y, ev - v)
        err.append(e)
        if y > -y_seat or v != 0.0:
            flight.append(e)

    def rms(rows, i):
        return math.sqrt(sum(r[i] ** 2 for r in rows) / len(rows)) if rows else math.nan
    return Score(rms(err, 0), rms(err, 1), rms(flight, 0), rms(flight, 1), len(err), len(flight),
                 tuple(times))
