"""What the state estimators share: noise models, the estimate, Kalman kernels.

An estimator runs in the opening direction like every controller core
(:mod:`emv_controller.base`): it is reset at the release with the known
seated state, then alternates ``correct(sample)`` (a
:class:`~emv_controller.base.Sample`, possibly mirrored) and
``predict(u_l, u_u)`` with the voltages applied over the coming sample
(zero-order hold).

Its state is the model's own state (``y, v`` and the coil states,
``model.state_names``) followed by optional augmented states
(:data:`AUGMENTED`), switched on by the ``augment`` option:

* ``force``: a random-walk force (N, positive towards the upper seat) added
  to the model's external force: the unknown gas force of seed 000 Sec. VII
  (up to about 20 N during an opening flight) or any unmodelled force.
* ``resistance``: the relative deviation of both coil resistances from the
  model's (a random walk): an effective voltage ``u - rho R i`` on each coil.

The kernels below work on plain floats, matrices as lists of row lists:
numpy on these 4-7 element states costs several times more per sample, and
plain functions can later be compiled (numba) one by one.
"""

import math
from collections import namedtuple
from operator import mul

from emv_plant.sensors import Sensors

__all__ = ['AUGMENTED', 'DEFAULT_PROCESS', 'Estimate', 'FLUX_FLOOR', 'ProcessNoise',
           'SensorNoise', 'check_augment', 'position_sigma', 'predict_covariance',
           'scalar_update', 'sensor_noise']

#: augmented states an estimator can switch on, in state order
AUGMENTED = ('force', 'resistance')

#: one estimate, opening-direction coordinates: position (m), velocity (m/s),
#: the model's coil states and both flux linkages (Vs), the augmented force
#: (N, 0 when off), the seat the estimate rests on (+1 upper, -1 lower, 0 in
#: flight), the full state tuple (``estimator.state_names``) and its error
#: covariance (tuple of row tuples)
Estimate = namedtuple('Estimate', 'y v c_l c_u phi_l phi_u force seat state covariance')

#: measurement noise: position standard deviation (m) at the open (lower) and
#: closed (upper) seat, linear in between; current (A); flux (Vs, the floor of
#: a noise-free search coil or its quantisation); whether flux readings carry
#: information of their own ('measured'; 'reconstructed' flux is a function of
#: the current and position readings, 'none' is NaN)
SensorNoise = namedtuple('SensorNoise', 'position_open position_closed current flux use_flux')

#: process noise, each a piecewise-constant input over one sample: voltage on
#: each coil (V) plus ``resistance_noise`` times the coil's ``R i`` (an
#: uncertain resistance as white noise), force on the armature (N), rate of
#: the augmented force (N/s) plus its slope (N/m) times the speed (a gas force
#: changes with the valve lift, seed 000 Sec. VII), rate of the relative
#: resistance (1/s); prior
#: standard deviations at the release of the augmented force (N) and relative
#: resistance, and of the coil states relative to the seated state of ``reset``
ProcessNoise = namedtuple('ProcessNoise', 'voltage resistance_noise force force_rate '
                                          'force_slope resistance_rate force0 resistance0 coil0')

#: defaults: 0.5 V and 2 % of R i of unmodelled voltage, 0.2 N of unmodelled
#: force; the augmented force starts at 0 +- 20 N (seed 000 Sec. VII's gas
#: force) and changes by up to 5000 N/m of travel (its 20 N fall over the
#: 8 mm stroke, 2x) and 500 N/s at rest; resistance +- 5 %
DEFAULT_PROCESS = ProcessNoise(voltage=0.5, resistance_noise=0.02, force=0.2, force_rate=500.0,
                               force_slope=5000.0, resistance_rate=1.0, force0=20.0,
                               resistance0=0.05, coil0=0.01)

#: flux standard deviation (Vs) assumed for a search coil without noise or quantisation
FLUX_FLOOR = 1.0e-6


def sensor_noise(model, sensors=None, flux_floor=FLUX_FLOOR):
    """:class:`SensorNoise` of an :class:`emv_plant.sensors.Sensors` (default:
    its default configuration, seed 000 Sec. VIII's noise and a flux sensor).

    The standard deviations are the sensors' own whether or not their noise is
    switched on: the filter is designed for the bench's noise.  ADC
    quantisation adds ``lsb^2 / 12`` to each variance.
    """
    s = Sensors(model) if sensors is None else sensors

    def sd(sigma, lsb):
        return math.sqrt(sigma * sigma + lsb * lsb / 12.0)
    return SensorNoise(sd(s.sigma_open, s.position_lsb), sd(s.sigma_closed, s.position_lsb),
                       sd(s.current_sigma, s.current_lsb), sd(flux_floor, s.flux_lsb),
                       s.flux == 'measured')


def position_sigma(noise, y, y_seat):
    """Position standard deviation (m) at ``y``, as emv_plant.sensors.Sensors."""
    w = min(max((y + y_seat) / (2.0 * y_seat), 0.0), 1.0)
    return noise.position_open + w * (noise.position_closed - noise.position_open)


def check_augment(augment):
    """``augment`` as a tuple in state order; unknown names fail here."""
    augment = tuple(augment)
    unknown = [a for a in augment if a not in AUGMENTED]
    if unknown:
        raise ValueError(f'unknown augmented states {unknown}; allowed: {AUGMENTED}')
    return tuple(a for a in AUGMENTED if a in augment)


def predict_covariance(f, p, q):
    """``F P F' + Q``, matrices as lists of row lists, ``p`` symmetric.

    Inner products as ``sum(map(mul, ...))``: a generator expression over
    ``zip`` costs ten times more per 5-element product in CPython.
    """
    fp = [[sum(map(mul, fi, pj)) for pj in p] for fi in f]   # (F P)_ij = F_i . P_j
    n = len(f)
    out = [list(qi) for qi in q]
    for i in range(n):
        fpi, oi = fp[i], out[i]
        for j in range(i, n):
            v = sum(map(mul, fpi, f[j])) + oi[j]
            oi[j] = v
            out[j][i] = v
    return out


def scalar_update(x, p, h, innovation, r):
    """Kalman update of state ``x`` and covariance ``p`` (row lists) by one
    scalar measurement with sparse row ``h`` (``(index, value)`` pairs),
    ``innovation`` (measured minus predicted) and noise variance ``r``.

    Independent measurement noises let a vector update run as scalar ones
    (no matrix inverse).  Returns ``(x, p)``.
    """
    j, v = h[0]
    ph = [row[j] * v for row in p]
    for j, v in h[1:]:
        ph = [a + row[j] * v for a, row in zip(ph, p)]
    s = sum(ph[j] * v for j, v in h) + r
    k = [a / s for a in ph]
    x = [a + b * innovation for a, b in zip(x, k)]
    p = [[a - ki * b for a, b in zip(row, ph)] for row, ki in zip(p, k)]
    return x, p
