"""Extended Kalman filter on the actuator model's own equations, with seat contact.

Prediction: the model's ``derivatives`` (any emv_plant model, including its
coil state convention: flux for seeds 000/002/003, current for seed 001)
integrated over the sample by classical RK4 under the zero-order hold of the
applied voltages, with the augmented force as the model's external force and
the augmented resistance as an effective voltage ``u - rho R i``.  The
covariance goes through ``F = I + J h + (J h)^2 / 2`` per substep, ``J`` the
continuous Jacobian by forward differences of ``derivatives`` (the model is
affine in the voltages, so one difference gives both coils' input columns
exactly).

Correction: position, both coil currents (``model.currents``) and, where a
flux sensor is fitted, both flux linkages (``model.fluxes``), processed as
scalar updates (the sensors' noises are independent), the measurement
Jacobian again by forward differences.  The currents carry the self-sensing
information: at a known flux the current depends strongly on the gap near
the seat (hoffmann2003: about 1.9 A/mm at the contact flux).

Seats, as emv_plant's simulator models them: an estimate on a seat stays
there (``y`` = seat, ``v`` = 0, no position or velocity uncertainty) while
its coil states evolve, until the model's acceleration points away from the
seat; a prediction that crosses a seat lands plastically; a correction that
carries the estimate past a seat is clipped onto it (and lands if it moves
into the seat).

Written by hand rather than with filterpy: filterpy's
``ExtendedKalmanFilter`` has no notion of a constraint such as the seats (the
hybrid seated / in-flight prediction above), and its prediction is a linear
``F x`` (or a user ``predict_x``) without the model's RK4.  Its numpy matrix
work is not slower, though: measured on this 2-core machine under load, 5
states and 5 readings, filterpy 1.4.5 ``predict`` + ``update`` p50 55 us
against 85 us for the plain-float kernels here (second-order F, F P F' + Q,
five scalar updates).  The kernels stay plain functions so that they can be
compiled (numba, ``compiled`` below); numpy for the covariance alone would save
about a third of today's update.  UKF was not chosen: its 2n + 1 sigma points
would each need an RK4 step of the model, about ten times the cost of one
Jacobian.

``compiled=True`` runs :meth:`~ExtendedKalman.correct` and
:meth:`~ExtendedKalman.predict` as the numba kernels of
:mod:`emv_controller.kernels` (the same steps in the same order, equal to
these to rounding), for the models that have kernels; state and covariance
are then numpy arrays, the :class:`Estimate` plain floats as before, built
when :attr:`~ExtendedKalman.estimate` is read (building it every sample would
cost as much as the kernels).  :meth:`~ExtendedKalman.correct_state` is the
per-sample call that builds none.
"""

import math
from operator import mul

import numpy as np
from emv_plant.simulator import rk4_step

from emv_controller.base import Sample
from emv_controller.estimation import (DEFAULT_PROCESS, FLUX_FLOOR, Estimate, check_augment,
                                       position_sigma, predict_covariance, scalar_update,
                                       sensor_noise)

__all__ = ['ExtendedKalman', 'UNSEAT', 'UNSEATED_V']

#: standard deviations of a reading beyond which a seated estimate leaves its seat
UNSEAT = 5.0
#: velocity standard deviation (m/s) of an estimate that has just left a seat
UNSEATED_V = 0.1
# forward-difference steps: position (m), velocity (m/s), coil state (relative
# to max(abs(state), the coil state of 1 A at the seat))
_DY, _DV, _DC = 1.0e-9, 1.0e-4, 1.0e-7


class ExtendedKalman:
    """EKF on the model's equations (opening direction, see emv_controller.estimation).

    Parameters
    ----------
    model : emv_plant ActuatorModel
        The model the filter believes (not necessarily the plant's).
    sample_time : float
        Sample period (s).
    sensors : emv_plant.sensors.Sensors, optional
        Where the measurement noise comes from (default: the default sensors).
    augment : sequence of str
        Augmented states (:data:`~emv_controller.estimation.AUGMENTED`).
    process : ProcessNoise
        Process noise and augmented-state priors.
    flux_floor : float
        Flux standard deviation (Vs) of a noise-free flux sensor.
    rate_step : float
        RK4 substeps are chosen so that h times ``model.stiffness_rate`` is at
        most this (at most ``max_substeps`` per sample).
    compiled : bool
        Run correct / predict as numba kernels (:mod:`emv_controller.kernels`,
        compiled or loaded from numba's cache here, at construction).
    """

    name = 'ekf'

    def __init__(self, model, sample_time, sensors=None, augment=('force',),
                 process=DEFAULT_PROCESS, flux_floor=FLUX_FLOOR, rate_step=1.0, max_substeps=16,
                 compiled=False):
        if not sample_time > 0.0:
            raise ValueError(f'sample_time must be > 0 s, got {sample_time}')
        self.model = model
        self.sample_time = float(sample_time)
        self.noise = sensor_noise(model, sensors, flux_floor)
        self.process = process
        self.augment = check_augment(augment)
        self.state_names = tuple(model.state_names) + self.augment
        self.n_model = nm = len(model.state_names)
        self.n = len(self.state_names)
        self._i_force = nm + self.augment.index('force') if 'force' in self.augment else None
        self._i_rho = nm + self.augment.index('resistance') if 'resistance' in self.augment \
            else None
        self.y_seat = model.y_seat
        self.resistance = model.coil_resistance()
        self.rate_step = float(rate_step)
        self.max_substeps = int(max_substeps)
        self._coil_scale = abs(model.coil_state(1.0, 0.0))
        # measurement Jacobian columns: every model state but the velocity
        self._h_columns = (0,) + tuple(range(2, nm))
        self._kernels = self._ep = None
        if compiled:
            from emv_controller import kernels
            self._kernels, self._ep = kernels, kernels.ekf_params(self)
        self.reset(model.seated_state(1, 0.0))
        if compiled:   # the first calls outside any sample
            self.predict(0.0, 0.0)
            self.correct(Sample(0, 0.0, *((model.y_seat,) + (math.nan,) * 4)))
            self.reset(model.seated_state(1, 0.0))

    # -- interface -------------------------------------------------------------

    def reset(self, state, keep_parameters=False):
        """Start from model state ``state`` (opening coordinates), e.g.
        ``model.seated_state(+1, hold_voltage)`` at the release.

        On a seat the position and velocity are known exactly; in mid-stroke
        they get the position sensor's and a 1 m/s standard deviation.  The
        augmented force restarts at 0; with ``keep_parameters`` the augmented
        resistance keeps its estimate from the last event.
        """
        n, nm, pn = self.n, self.n_model, self.process
        y = float(state[0])
        self.seat = 1 if y >= self.y_seat else -1 if y <= -self.y_seat else 0
        x = [float(c) for c in state[:nm]] + [0.0] * (n - nm)
        x[0] = min(max(y, -self.y_seat), self.y_seat)
        var = [0.0] * n
        if not self.seat:
            var[0], var[1] = position_sigma(self.noise, y, self.y_seat) ** 2, 1.0
        for j in range(2, nm):
            var[j] = (pn.coil0 * max(abs(x[j]), self._coil_scale)) ** 2
        if self._i_force is not None:
            var[self._i_force] = pn.force0 ** 2
        if self._i_rho is not None:
            if keep_parameters:
                x[self._i_rho] = self._x[self._i_rho]
            var[self._i_rho] = pn.resistance0 ** 2
        p = [[v if i == j else 0.0 for j in range(n)] for i, v in enumerate(var)]
        self._x, self._p = x, p
        if self._kernels is not None:
            self._x, self._p = np.array(x), np.array(p)
            self._xe, self._pe, self._seat_e = self._x.copy(), self._p.copy(), self.seat
        self._est = self._estimate()
        return self._est

    @property
    def estimate(self):
        """The :class:`Estimate` of the last reset or correction."""
        if self._est is None:
            self._est = self._estimate()
        return self._est

    def correct(self, sample):
        """Fold in one :class:`~emv_controller.base.Sample`; returns the :class:`Estimate`.

        NaN readings (no flux sensor) are skipped; flux that is not
        'measured' (reconstructed from current and position) carries no
        information of its own and is ignored.
        """
        if self._kernels is not None:
            self.correct_state(sample)
            return self.estimate
        x, p, nm = self._x, self._p, self.n_model
        s = x[:nm]
        out0 = self._outputs(s)
        cols = []
        for j in self._h_columns:
            h = _DY if j == 0 else _DC * max(abs(s[j]), self._coil_scale)
            sp = list(s)
            sp[j] += h
            cols.append((j, [(a - b) / h for a, b in zip(self._outputs(sp), out0)]))
        noise = self.noise
        r_i = noise.current * noise.current
        r_f = noise.flux * noise.flux
        readings = [(sample.i_l, 0, r_i), (sample.i_u, 1, r_i)]
        if noise.use_flux:
            readings += [(sample.phi_l, 2, r_f), (sample.phi_u, 3, r_f)]
        if self.seat and self._left_seat(sample, out0):
            x, p = self._x, self._p
        x0 = x
        if not self.seat and math.isfinite(sample.y):
            sig = position_sigma(noise, x[0], self.y_seat)
            x, p = scalar_update(x, p, ((0, 1.0),), sample.y - x[0], sig * sig)
        for z, k, r in readings:
            if not math.isfinite(z):
                continue
            h = [(j, col[k]) for j, col in cols if col[k] != 0.0]
            innovation = z - out0[k] - sum([v * (x[j] - x0[j]) for j, v in h])
            x, p = scalar_update(x, p, h, innovation, r)
        self._x, self._p = x, p
        self._clip_to_stroke()
        self._est = self._estimate()
        return self._est

    def correct_state(self, sample):
        """:meth:`correct`, returning only the state (``state_names`` order, a
        list); with ``compiled`` the :attr:`estimate` is built when first read."""
        if self._kernels is None:
            return list(self.correct(sample).state)
        self.seat = self._seat_e = self._kernels.ekf_correct(
            self._x, self._p, self._xe, self._pe, self.seat, sample.y, sample.i_l, sample.i_u,
            sample.phi_l, sample.phi_u, self._ep)
        self._est = None
        return self._xe.tolist()

    def predicted_state(self):
        """The state after the last :meth:`predict` (``state_names`` order, a list)."""
        return self._x.tolist() if self._kernels is not None else list(self._x)

    def ahead(self, inputs):
        """The state after one sample per ``(u_l, u_u)`` of ``inputs``, the filter
        left where it is (a look-ahead over an I/O delay; ``state_names`` order)."""
        if self._kernels is not None:
            x, p, seat = self._x.copy(), self._p.copy(), self.seat
            for u_l, u_u in inputs:
                seat = self._kernels.ekf_predict(x, p, seat, u_l, u_u, self._ep)
            return x.tolist()
        saved = self._x, self._p, self.seat
        for u in inputs:
            self.predict(*u)
        x = list(self._x)
        self._x, self._p, self.seat = saved
        return x

    def predict(self, u_l, u_u):
        """Propagate over one sample with ``u_l``, ``u_u`` (V) held."""
        if self._kernels is not None:
            self.seat = self._kernels.ekf_predict(self._x, self._p, self.seat, u_l, u_u, self._ep)
            return
        x, nm = self._x, self.n_model
        d = x[self._i_force] if self._i_force is not None else 0.0
        rho = x[self._i_rho] if self._i_rho is not None else 0.0
        s = x[:nm]

        def free(z):
            return self._rhs(z, u_l, u_u, d, rho)

        def seated(z):
            return (0.0, 0.0) + tuple(free(z)[2:])
        m, t = self.model, self.sample_time
        n_sub = min(max(math.ceil(t * m.stiffness_rate(s) / self.rate_step), 1),
                    self.max_substeps)
        h = t / n_sub
        was_seated = self.seat
        if self.seat:
            s1 = self._seated_sample(s, free, seated, t, n_sub)
        else:
            s1 = self._free_sample(s, free, seated, h, n_sub)
        f, q = self._transition(s, u_l, u_u, d, rho, h, n_sub, was_seated and self.seat)
        self._p = predict_covariance(f, self._p, q)
        self._x = list(s1) + x[nm:]
        if self.seat:
            self._pin()

    # -- model pieces ------------------------------------------------------------

    def _rhs(self, s, u_l, u_u, d, rho):
        if rho:
            i_l, i_u = self.model.currents(s)
            u_l -= rho * self.resistance * i_l
            u_u -= rho * self.resistance * i_u
        return self.model.derivatives(s, u_l, u_u, d)

    def _outputs(self, s):
        """Predicted readings ``(i_l, i_u, phi_l, phi_u)`` of model state ``s``."""
        i_l, i_u = self.model.currents(s)
        if not self.noise.use_flux:
            return i_l, i_u, 0.0, 0.0
        phi_l, phi_u = self.model.fluxes(s)
        return i_l, i_u, phi_l, phi_u

    def _transition(self, s, u_l, u_u, d, rho, h, n_sub, seated):
        """Discrete transition ``F`` and process noise ``Q`` (row lists) over the
        sample, on a seat (position and velocity fixed) or in flight."""
        n, nm, pn = self.n, self.n_model, self.process
        f0 = self._rhs(s, u_l, u_u, d, rho)
        # continuous Jacobian: model columns by forward differences
        cols = []
        for j in range(nm):
            step = _DY if j == 0 else _DV if j == 1 else _DC * max(abs(s[j]), self._coil_scale)
            sp = list(s)
            sp[j] += step
            cols.append([(a - b) / step for a, b in zip(self._rhs(sp, u_l, u_u, d, rho), f0)])
        jac = [list(row) + [0.0] * (n - nm) for row in zip(*cols)] + \
            [[0.0] * n for _ in range(n - nm)]
        # input columns: d(coil rate)/d(own coil voltage), exact (affine in u)
        du = [a - b for a, b in zip(self._rhs(s, u_l + 1.0, u_u + 1.0, d, rho), f0)]
        lower = [du[i] if i >= 2 and i % 2 == 0 else 0.0 for i in range(nm)] + [0.0] * (n - nm)
        upper = [du[i] if i >= 3 and i % 2 == 1 else 0.0 for i in range(nm)] + [0.0] * (n - nm)
        inv_m = 1.0 / self.model.mass
        i_l, i_u = self.model.currents(s)
        if self._i_force is not None:
            jac[1][self._i_force] = inv_m
        if self._i_rho is not None:
            r = self.resistance
            for i in range(nm):
                jac[i][self._i_rho] = -r * (i_l * lower[i] + i_u * upper[i])
        if seated:
            jac[0] = [0.0] * n
            jac[1] = [0.0] * n
        f1 = _taylor2(jac, h)
        f = f1
        for _ in range(n_sub - 1):
            f = _matmul(f1, f)
        # process noise: inputs held over the sample; to second order only the
        # velocity's response to a coil voltage and the position's to a force
        t = self.sample_time
        rel = pn.resistance_noise * self.resistance
        half = 0.5 * t * t
        q = [[0.0] * n for _ in range(n)]
        gs = [[half * pn.force * inv_m, t * pn.force * inv_m]]
        for sigma, col in ((math.hypot(pn.voltage, rel * i_l), lower),
                           (math.hypot(pn.voltage, rel * i_u), upper)):
            g = [t * sigma * a for a in col]
            g[1] = half * sigma * sum(map(mul, jac[1], col))
            gs.append(g)
        for g in gs:
            nz = [(i, a) for i, a in enumerate(g) if a]
            for i, a in nz:
                qi = q[i]
                for j, b in nz:
                    qi[j] += a * b
        force_rate = math.hypot(pn.force_rate, pn.force_slope * s[1])
        for index, rate in ((self._i_force, force_rate), (self._i_rho, pn.resistance_rate)):
            if index is not None:
                q[index][index] += (rate * t) ** 2
        return f, q

    # -- seats -------------------------------------------------------------------

    def _pull(self, free, s):
        """Acceleration of the armature at ``s`` away from the current seat."""
        return -self.seat * free(s)[1]

    def _seated_sample(self, s, free, seated, t, n_sub):
        """One sample on a seat; leaves it (the instant interpolated on the
        pull-off acceleration) once the force pulls the armature off."""
        s1 = _integrate(seated, s, t / n_sub, n_sub)
        pull1 = self._pull(free, s1)
        if pull1 <= 0.0:
            return s1
        pull0 = self._pull(free, s)
        w = 0.0 if pull0 >= 0.0 else pull0 / (pull0 - pull1)
        self.seat = 0
        rest = (1.0 - w) * t
        return _integrate(free, [a + w * (b - a) for a, b in zip(s, s1)], rest / n_sub, n_sub)

    def _free_sample(self, s, free, seated, h, n_sub):
        """One sample in flight; a seat crossed inside a substep is a plastic
        impact (the instant interpolated on the position), after which the rest
        of the sample runs on the seat."""
        ys = self.y_seat
        for k in range(n_sub):
            s1 = rk4_step(free, s, h)
            side = 1 if s1[0] >= ys else -1 if s1[0] <= -ys else 0
            if side:
                w = (side * ys - s[0]) / (s1[0] - s[0]) if s1[0] != s[0] else 0.0
                hit = [a + w * (b - a) for a, b in zip(s, s1)]
                rest = (n_sub - k - w) * h
                hit[0], hit[1] = side * ys, 0.0
                self.seat = side
                return self._seated_sample(hit, free, seated, rest, 1)
            s = s1
        return s

    def _left_seat(self, sample, out0):
        """A seated estimate whose readings say the gap has opened leaves the seat.

        On the seat the filter trusts the model's hold; if the real armature
        was pulled off (a touch with too little flux), the seated estimate
        would never follow it.  The held coil's current tells at once: at a
        known flux the current grows with the gap (hoffmann2003: about 1.9 A
        per mm at the contact flux), so a current :data:`UNSEAT` standard
        deviations above the seated prediction, or a position that many off
        the seat, releases the estimate (position and velocity uncertain
        again) before the correction.
        """
        k = 0 if self.seat < 0 else 1
        i = (sample.i_l, sample.i_u)[k]
        noise = self.noise
        off_current = math.isfinite(i) and i - out0[k] > UNSEAT * noise.current
        sig = position_sigma(noise, self._x[0], self.y_seat)
        off_position = math.isfinite(sample.y) and abs(sample.y - self._x[0]) > UNSEAT * sig
        if not (off_current or off_position):
            return False
        self.seat = 0
        self._p[0][0], self._p[1][1] = sig * sig, UNSEATED_V ** 2
        return True

    def _pin(self):
        """On a seat: position and velocity exactly known, uncorrelated."""
        p = self._p
        p[0] = [0.0] * self.n
        p[1] = [0.0] * self.n
        for row in p:
            row[0] = row[1] = 0.0

    def _clip_to_stroke(self):
        x, ys = self._x, self.y_seat
        if self.seat or -ys < x[0] < ys:
            return
        side = 1 if x[0] > 0.0 else -1
        x[0] = side * ys
        if x[1] * side >= 0.0:      # moving into the seat: it has landed
            x[1] = 0.0
            self.seat = side
            self._pin()

    def _estimate(self):
        x, p, seat = self._x, self._p, self.seat
        if self._kernels is not None:   # the snapshot of the last correction
            x, p, seat = self._xe.tolist(), self._pe.tolist(), self._seat_e
        phi_l, phi_u = self.model.fluxes(x)
        force = x[self._i_force] if self._i_force is not None else 0.0
        return Estimate(x[0], x[1], x[2], x[3], phi_l, phi_u, force, seat, tuple(x),
                        tuple(map(tuple, p)))


def _integrate(rhs, s, h, n_sub):
    for _ in range(n_sub):
        s = rk4_step(rhs, s, h)
    return s


def _taylor2(jac, h):
    """I + J h + (J h)^2 / 2 (row lists), the square only in the mechanical
    rows: the position's is the velocity's Jacobian row (dy/dt = v for every
    model), the velocity's one row product; in the coil rows it is below 2 %
    of the first-order term at the models' electrical time constants
    (R / L h <= 0.16)."""
    f = [[a * h for a in row] for row in jac]
    for i, row in enumerate(f):
        row[i] += 1.0
    half = 0.5 * h * h
    cols = list(zip(*jac))
    v2 = [half * sum(map(mul, jac[1], c)) for c in cols]
    f[0] = [a + half * b for a, b in zip(f[0], jac[1])]
    f[1] = [a + b for a, b in zip(f[1], v2)]
    return f


def _matmul(a, b):
    """A B (row lists); rows of A that are zero stay zero."""
    cols = list(zip(*b))
    zero = [0.0] * len(cols)
    return [[sum(map(mul, row, c)) for c in cols] if any(row) else zero for row in a]
