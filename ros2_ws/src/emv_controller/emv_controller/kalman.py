"""Steady-state Kalman filter on the contact-point linearisation (python-control dlqe).

The linear model is :func:`emv_controller.linearise.linearise_at_contact`'s
(seed 000 Sec. V: position deviation, velocity, lower coil state deviation,
lower coil voltage), extended by the upper coil (off at the contact point,
so decoupled: its force is quadratic in its flux), the upper coil voltage
and the augmented states of :mod:`emv_controller.estimation`.  Measurements
are position, both coil currents and, with a flux sensor, both fluxes,
linearised at the same point.  Zero-order-hold discretisation of the plant
and of the process-noise inputs (``control.sample_system``), the gain from
``control.dlqe`` with the sensors' covariances.  The position noise is taken
at the contact point (seed 000 Sec. VIII: the open-end 0.09 mm).

``dlqe`` returns the one-step predictor gain ``L = A P C' (C P C' + R)^-1``
and the a-priori covariance ``P``; this filter corrects first (gain
``K = P C' (C P C' + R)^-1``, a-posteriori covariance ``(I - K C) P``) and
then predicts, so ``A K = L``.  Where the flux sensor reads NaN a second
gain designed without it is used.
"""

import math

import control
import numpy as np

from emv_controller.base import float_rows
from emv_controller.estimation import (DEFAULT_PROCESS, FLUX_FLOOR, Estimate, check_augment,
                                       position_sigma, sensor_noise)
from emv_controller.linearise import linearise_at_contact

__all__ = ['LinearKalman', 'linear_model']

# central-difference steps for the upper coil and measurement Jacobians
_DY, _DC = 1.0e-9, 1.0e-7
# speed (m/s) at which the augmented force's random walk is taken
_SPEED = 1.0


def linear_model(model, sample_time, noise, process=DEFAULT_PROCESS, augment=('force',)):
    """The linear filter's discrete model at the contact point.

    Returns a dict with ``A``, ``B`` (inputs u_l - u0, u_u), ``G`` (process
    noise inputs: both voltages, force, augmented rates) of the ZOH model,
    ``QN``, the measurement rows ``C`` and ``R`` (position, i_l, i_u[, phi_l,
    phi_u]), the readings ``z0`` at the contact point and the linearisation.
    """
    augment = check_augment(augment)
    lin = linearise_at_contact(model)
    n = 4 + len(augment)
    s0 = list(lin.state)

    def deriv(ds, u_u=0.0):
        s = list(s0)
        for j, v in ds.items():
            s[j] += v
        return model.derivatives(s, lin.u0, u_u, 0.0)
    hc = _DC * max(abs(lin.c0), abs(model.coil_state(1.0, 0.0)))
    a = np.zeros((n, n))
    a[:3, :3] = lin.A
    a[3, 3] = (deriv({3: hc})[3] - deriv({3: -hc})[3]) / (2.0 * hc)
    b = np.zeros((n, 2))
    b[:3, 0] = lin.B[:, 0]
    b[3, 1] = deriv({}, 1.0)[3] - deriv({})[3]
    g = [b[:, 0], b[:, 1], np.eye(n)[1] / model.mass]
    q = [process.voltage, process.voltage, process.force]
    for k, name in enumerate(augment):
        j = 4 + k
        if name == 'force':
            a[1, j] = 1.0 / model.mass
            g.append(np.eye(n)[j])
            # a fixed gain: the speed-proportional share at 1 m/s, a typical
            # speed through the last millimetre
            q.append(math.hypot(process.force_rate, process.force_slope * _SPEED))
        else:   # resistance: effective voltage -rho R i0 = -rho u0 on the lower coil
            a[:, j] = -lin.u0 * b[:, 0]
            g.append(np.eye(n)[j])
            q.append(process.resistance_rate)
    g = np.column_stack(g)
    sysd = control.sample_system(control.ss(a, np.hstack([b, g]), np.eye(n), 0.0),
                                 sample_time, method='zoh')
    ad, bg = np.asarray(sysd.A), np.asarray(sysd.B)

    def readings(j, h):
        s = list(s0)
        s[j] += h
        return model.currents(s) + model.fluxes(s)
    z0 = (lin.y0,) + tuple(readings(0, 0.0))
    c = np.zeros((5, n))
    c[0, 0] = 1.0
    for j, h in ((0, _DY), (2, hc), (3, hc)):
        c[1:, j] = (np.array(readings(j, h)) - np.array(readings(j, -h))) / (2.0 * h)
    rows = 5 if noise.use_flux else 3
    r = np.diag([position_sigma(noise, lin.y0, model.y_seat) ** 2, noise.current ** 2,
                 noise.current ** 2, noise.flux ** 2, noise.flux ** 2])
    return {'A': ad, 'B': bg[:, :2], 'G': bg[:, 2:], 'QN': np.diag(np.square(q)),
            'C': c[:rows], 'R': r[:rows, :rows], 'z0': z0[:rows], 'lin': lin,
            'augment': augment}


def kalman_gain(a, g, c, qn, rn):
    """Filter gain ``K``, a-posteriori covariance and dlqe's ``(L, P, E)``."""
    l_gain, p, e = control.dlqe(a, g, c, qn, rn)
    p = np.asarray(p)
    k = p @ c.T @ np.linalg.inv(c @ p @ c.T + rn)
    return k, (np.eye(len(a)) - k @ c) @ p, (np.asarray(l_gain), p, e)


class LinearKalman:
    """Steady-state Kalman filter of the contact-point linearisation.

    Parameters as :class:`emv_controller.ekf.ExtendedKalman`; ``constrain``
    (default True) clips the estimate to the stroke (a velocity into a seat
    the estimate rests on is zeroed); off for a purely linear filter.

    Attributes
    ----------
    design : dict
        :func:`linear_model`'s matrices plus ``K``, ``P`` (a posteriori) and
        ``dlqe`` (python-control's ``L, P, E``) for the full measurement set.
    """

    name = 'kalman'

    def __init__(self, model, sample_time, sensors=None, augment=('force',),
                 process=DEFAULT_PROCESS, flux_floor=FLUX_FLOOR, constrain=True):
        self.model = model
        self.sample_time = float(sample_time)
        self.noise = sensor_noise(model, sensors, flux_floor)
        d = linear_model(model, sample_time, self.noise, process, augment)
        self.augment = d['augment']
        self.state_names = tuple(model.state_names[:4]) + self.augment
        self.n = n = len(self.state_names)
        d['K'], d['P'], d['dlqe'] = kalman_gain(d['A'], d['G'], d['C'], d['QN'], d['R'])
        self.design = d
        lin = d['lin']
        self._y0, self._c0, self._u0 = lin.y0, lin.c0, lin.u0
        self._ad, self._bd = float_rows(d['A']), float_rows(d['B'])
        self._c, self._z0 = float_rows(d['C']), d['z0']
        self._k = float_rows(d['K'])
        self._cov = float_rows(d['P'])
        # without the flux readings (NaN on the wire): position and currents only
        k3, p3, _ = kalman_gain(d['A'], d['G'], d['C'][:3], d['QN'], d['R'][:3, :3])
        self._k3, self._cov3 = float_rows(k3), float_rows(p3)
        self._i_force = 4 + self.augment.index('force') if 'force' in self.augment else None
        self.constrain = bool(constrain)
        self.y_seat = model.y_seat
        self._extra = [0.0] * (len(model.state_names) - 4)
        self.reset(model.seated_state(1, 0.0))

    def reset(self, state, keep_parameters=False):
        """Start from model state ``state`` (see ExtendedKalman.reset)."""
        keep = self._x[4:] if keep_parameters else [0.0] * (self.n - 4)
        self._x = [state[0] - self._y0, state[1], state[2] - self._c0, state[3]] + keep
        if self._i_force is not None:
            self._x[self._i_force] = 0.0
        self.seat = 0
        self.estimate = self._estimate(self._cov)
        return self.estimate

    def correct(self, sample):
        """x += K (z - z0 - C x); returns the :class:`Estimate`."""
        x, n = self._x, self.n
        z = (sample.y, sample.i_l, sample.i_u, sample.phi_l, sample.phi_u)
        full = len(self._z0) == 5 and math.isfinite(z[3]) and math.isfinite(z[4])
        k, cov, m = (self._k, self._cov, 5) if full else (self._k3, self._cov3, 3)
        c, z0 = self._c, self._z0
        e = [z[i] - z0[i] - sum(c[i][j] * x[j] for j in range(n)) for i in range(m)]
        x = [x[i] + sum(k[i][j] * e[j] for j in range(m)) for i in range(n)]
        self.seat = 0
        if self.constrain:
            y = x[0] + self._y0
            for side in (1, -1):
                if side * y >= self.y_seat:
                    x[0] = side * self.y_seat - self._y0
                    x[1] = x[1] if side * x[1] < 0.0 else 0.0
                    self.seat = side
        self._x = x
        self.estimate = self._estimate(cov)
        return self.estimate

    def correct_state(self, sample):
        """:meth:`correct`, returning the state (``state_names`` order, a list)."""
        return list(self.correct(sample).state)

    def predicted_state(self):
        """The state after the last :meth:`predict` (the model's first four states)."""
        x = self._x
        return [x[0] + self._y0, x[1], x[2] + self._c0, x[3]]

    def ahead(self, inputs):
        """The state after one sample per ``(u_l, u_u)`` of ``inputs``, the filter
        left where it is (see ExtendedKalman.ahead)."""
        saved = self._x
        for u in inputs:
            self.predict(*u)
        x = self.predicted_state()
        self._x = saved
        return x

    def predict(self, u_l, u_u):
        """x = A x + B (u_l - u0, u_u)."""
        a, b, x = self._ad, self._bd, self._x
        du, uu = u_l - self._u0, u_u
        self._x = [sum(a[i][j] * x[j] for j in range(self.n)) + b[i][0] * du + b[i][1] * uu
                   for i in range(self.n)]

    def _estimate(self, cov):
        x = self._x
        s = [x[0] + self._y0, x[1], x[2] + self._c0, x[3]] + self._extra
        phi_l, phi_u = self.model.fluxes(s)
        force = x[self._i_force] if self._i_force is not None else 0.0
        return Estimate(s[0], s[1], s[2], s[3], phi_l, phi_u, force, self.seat,
                        tuple(s[:4]) + tuple(x[4:]), cov)
