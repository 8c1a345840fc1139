"""Seed 001: flatness-based voltage end-control (Chung, Koch, Lynch 2007, Sec. III-V).

Design (at start-up, from the model's parameters):

* the flat output ``y = x`` (Eq. (7)), its state map Eq. (8c) with scipy's
  Lambert W (branch -1) and the input map Eq. (11);
* the desired trajectory: quartic B-spline (order 5, 6 evenly spaced simple
  knots on ``[t0, tf]``, Eq. (25)) from the feasibility problem of Sec. IV,
  constraints (15)-(24) with ``|v| <= supply`` via Eq. (11), solved by SLSQP
  as the least-peak-voltage problem (both in :mod:`emv_controller.flat_trajectory`);
* the error dynamics Eq. (12) with Sec. V's gains, sampled by pole matching
  (the paper's rig ran at 50 kHz: at 10 kHz its poles are scaled with the
  sample rate, see :class:`FlatnessController`);
* a constant-gain Kalman position/velocity filter and the EWMA acceleration
  of Sec. V (:class:`emv_controller.end_control.VelocityFilter`);
* the open-loop preset the paper assumes but does not design: the supply on
  the catching coil from an onset found by shooting on the model, so that
  the coil carries ``i_c(t0)`` = 8.9 A (Eq. (23)) at the start position.

Coordinates: a core runs the opening event (wire ``y``); the paper's closing
equations hold in the catch frame ``x = -y`` (the lower coil at
``x = +y_seat`` plays the paper's coil 1).  Applies to the models with the
flux law of Eq. (1), i.e. ``chung2007`` (its eddy branch, Eqs. (26)-(28), is
ignored by the design as in the paper); the other models have other force
laws, for which Eqs. (8c) and (11) do not hold (ValueError).
"""

import control
import numpy as np

from emv_controller.end_control import EndControl
from emv_controller.flat_trajectory import DURATION

__all__ = ['FlatnessController', 'PAPER_GAINS']

#: Sec. V error-dynamics gains (k0 1/s^3, k1 1/s^2, k2 1/s)
PAPER_GAINS = (8.0e12, 1.02248e9, 6.0e4)
# Sec. VI: the paper's rig samples at 50 kHz
_PAPER_SAMPLE_TIME = 2.0e-5


class FlatnessController(EndControl):
    """Seed 001 end-control: preset pulse, then the flatness-based voltage Eq. (14).

    Parameters
    ----------
    model, sample_time, supply_voltage
        See :class:`emv_controller.base.EventController`.
    start_gap : float
        End-control start, distance from the catching seat (m); Eq. (15):
        x = 2.55 mm of the [-4, 4] mm range, i.e. 1.45 mm.
    v0 : float, optional
        Eq. (17); default the speed the preset delivers there (shooting on the
        model, :func:`~emv_controller.flat_trajectory.preset_onset`): the
        paper's 2.59 m/s is below the free flight's 2.60 m/s on this model,
        and the design only tolerates an inconsistent start when the feedback
        has voltage to spare.
    i0 : float
        Eq. (23): 8.9 A.
    duration, v_land_max : float
        ``t_f - t0`` = 1.84 ms (Sec. IV), Eq. (18): 0.1 m/s.
    gains : tuple
        ``(k0, k1, k2)`` of Eq. (12), default Sec. V's.
    pole_scale : float, optional
        Eq. (12)'s poles are multiplied by it; default ``min(1, 2e-5 / T)``:
        the paper's poles per sample of its 50 kHz rig (at 10 kHz the paper's
        own poles do not land, see tests).
    sampled : {'matched', 'direct'}
        'direct' applies the continuous gains at the samples (the paper's
        implementation; refused where that sampled loop is unstable);
        'matched' places the zero-order-hold Brunovsky loop (Appendix I,
        Eq. (30)) poles at ``exp(p T)``.
    acceleration : {'model', 'ewma'}
        ``xdd`` in Eq. (14): Eq. (4) with the measured current and the
        filter's disturbance force, or the EWMA of Sec. V.
    position_noise, force_noise, alpha : float
        Kalman filter assumptions and EWMA weight, see
        :class:`emv_controller.end_control.VelocityFilter`.
    u_pre : float, optional
        Constant preset voltage from the release; default the supply from the
        onset of :func:`~emv_controller.flat_trajectory.preset_onset` (the
        paper's +42 V pull-in, Sec. VII).
        On ``chung2007`` a constant 8.9 A preset arrives at 2.77 m/s, for
        which (15)-(24) are infeasible (ValueError).
    i_min : float
        Floor (A) on the current in Eq. (14)'s ``1 / i_c`` (Sec. III's singularity).
    held_plan : bool
        Also plan an event from a held seat (see :class:`EndControl`).  Off
        by default: Eq. (14)'s feedback absorbs the slower arrival of a held
        start with the paper's plan (landing 0.078 m/s, 0.087 m/s with the
        held plan: README), where the PI baseline needs the held plan.

    ``signals``: ``y_hat``, ``v_hat``, ``a_hat`` (estimates, wire frame),
    ``y_d``, ``y_r`` (reference, offset reference, wire frame), ``i_d``
    (open-loop current, Eq. (8c)), ``i_c`` (measured), ``tau`` (trajectory time, s).
    """

    name = 'flatness'
    reference = 'Chung, Koch, Lynch, IEEE TCST 15(2), 2007, Sec. III-V'

    def __init__(self, model, sample_time, supply_voltage, start_gap=1.45e-3, v0=None, i0=8.9,
                 duration=DURATION, v_land_max=0.1, gains=PAPER_GAINS, pole_scale=None,
                 sampled='matched', acceleration='model', position_noise=3.0e-5,
                 force_noise=20.0, alpha=0.8, u_pre=None, i_min=0.5, held_plan=False):
        super().__init__(model, sample_time, supply_voltage)
        if sampled not in ('matched', 'direct') or acceleration not in ('model', 'ewma'):
            raise ValueError(f'sampled must be matched/direct, acceleration model/ewma; '
                             f'got {sampled!r}, {acceleration!r}')
        self.acceleration = acceleration
        self.i_min = float(i_min)
        self._design(start_gap, v0, i0, duration, v_land_max, u_pre, position_noise,
                     force_noise, alpha, held_plan)
        scale = min(1.0, _PAPER_SAMPLE_TIME / self.sample_time) if pole_scale is None \
            else float(pole_scale)
        k0, k1, k2 = (float(k) for k in gains)
        self.gains = (k0 * scale ** 3, k1 * scale ** 2, k2 * scale)
        self.poles = np.roots([1.0, self.gains[2], self.gains[1], self.gains[0]])
        brunovsky = control.ss(np.diag([1.0, 1.0], 1), [[0.0], [0.0], [1.0]], np.eye(3), 0)
        self._zoh = control.sample_system(brunovsky, self.sample_time, method='zoh')
        if sampled == 'matched':
            k = control.place(self._zoh.A, self._zoh.B, np.exp(self.poles * self.sample_time))
            self.k = tuple(float(v) for v in np.ravel(k))
        else:
            self.k = self.gains
        if max(abs(np.linalg.eigvals(self.closed_loop().A))) >= 1.0:
            raise ValueError(f'gains {self.gains} give an unstable sampled loop at '
                             f'T = {self.sample_time} s; use sampled="matched" or a shorter T')
        self._make_plans()
        self.start()

    def closed_loop(self):
        """Discrete error loop of Eq. (12) at the sample time (zero-order hold).

        State ``(x~, xd~, xdd~)``; input the reference offset ``y_r - y_d``,
        output the position deviation ``y - y_d`` (the same map in the wire
        and the catch frame).
        """
        a, b = self._zoh.A, self._zoh.B
        return control.ss(a - b @ np.array([self.k]), b * self.k[0], [[1.0, 0.0, 0.0]], 0,
                          self.sample_time)

    def feedback(self, tau, x, v, acc, i_c, ref, off):
        """Eqs. (13)-(14) at the estimates, the measured current and the reference."""
        xd, vd, ad, jd = ref
        k0, k1, k2 = self.k
        x3 = jd - k2 * (acc - ad) - k1 * (v - vd) - k0 * (x - xd - off)          # Eq. (13)
        return self.flat.feedback_voltage(min(x, self.model.y_seat), v, acc, x3,
                                          max(i_c, self.i_min))                  # Eq. (14)
