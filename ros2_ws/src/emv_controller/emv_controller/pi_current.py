"""Seed 001 Sec. VII: PI current end-control, the paper's experimental baseline.

Outer loop (Sec. VII): ``i_pi = K_p e + K_I int e`` with the paper's
``K_p = 2500 A/m`` and ``K_I = 350 A/(m s)`` (printed "A/m^2", a unit
misprint: ``int e`` is in m s).  ``e`` is taken as the lag of the armature
behind the reference, ``x_d - x`` in the catch frame (the gap minus the
desired gap): it must raise the attracting current when the armature falls
behind.  The paper's ``y~ = y - y_d`` of Sec. III, used literally, would
pull harder the further the armature runs ahead (positive feedback).

These gains are far too small to carry the armature on their own: 2.5 A per
mm of lag, while holding it on the seat takes 1.8 A at a 40 um gap (see
tests).  The PI therefore corrects the open-loop current ``i_d(t)`` of the
same desired trajectory (Eq. (8c), Sec. IV), which the paper does not print.
Near the seat ``K_p dF/di`` is also far below the magnetic force's negative
stiffness ``dF/dx``: an armature that lags the reference there stalls and
falls back, one that runs ahead is pulled in (what lands, and how hard,
depends on the start; the paper's PI: 0.12 +- 0.045 m/s).

Inner loop: PI on the current, discretised exactly through the coil's flux
law (Eq. (1) plus the model's air-core ``l_0``, Eq. (5)): each sample the
voltage steps the flux from ``lambda(x, i_c)`` to ``lambda(x_next,
i_target)`` (``x_next`` predicted from the estimates), with ``i_target`` the
next command less ``(1 - w_c T)`` of the present current error.  For a
linear coil this is ``K_p,i = L w_c`` plus the resistive drop, the back-EMF
``dlambda/dx v`` (Eq. (6)) and ``L di_cmd/dt`` fed forward: a first-order
current loop of bandwidth ``w_c = current_bandwidth / T`` at every gap and
current, where a fixed-gain PI would see ``L/R`` vary tenfold.  The
integral ``K_I,i = R w_c`` removes the residual; it stops while the voltage
is clipped.  Preset, switch, landing: as
:class:`emv_controller.end_control.EndControl`.  Applies to the models of
Eq. (1) (``chung2007``).
"""

import math

from emv_controller.flat_trajectory import DURATION
from emv_controller.end_control import EndControl

__all__ = ['PICurrentController']


class PICurrentController(EndControl):
    """Seed 001 PI current end-control (Sec. VII).

    Parameters
    ----------
    model, sample_time, supply_voltage
        See :class:`emv_controller.base.EventController`.
    kp, ki : float
        Outer PI gains (A/m, A/(m s)); Sec. VII: 2500, 350.
    current_feedforward : bool
        Add the trajectory's open-loop current ``i_d`` to ``i_pi``.
    current_bandwidth : float
        Inner current loop bandwidth times the sample time (default 0.5: the
        current error halves each sample).
    catch_gap : float
        Within this gap (m) of the seat the current command is at least the
        holding current (``hold_voltage``): the trajectory ends on the seat
        with the current that just balances the spring, and an armature that
        touches with less fell off the seat again (the PI's gains are too
        small to pull it back).  0 disables it.
    start_gap, v0, i0, duration, v_land_max, u_pre, position_noise, force_noise
        Reference trajectory, preset and filter, as for
        :class:`emv_controller.flatness.FlatnessController`.
    held_plan : bool
        Also plan an event from a held seat (:class:`~emv_controller.end_control.EndControl`).
        On by default: with the paper's plan the PI arrives there too slowly,
        lags its reference and stalls 0.3 mm short of the seat.

    ``signals``: those of :class:`~emv_controller.end_control.EndControl` plus
    ``i_cmd`` (current command, A).
    """

    name = 'pi'
    reference = 'Chung, Koch, Lynch, IEEE TCST 15(2), 2007, Sec. VII'

    def __init__(self, model, sample_time, supply_voltage, kp=2500.0, ki=350.0,
                 current_feedforward=True, current_bandwidth=0.5, start_gap=1.45e-3, v0=None,
                 i0=8.9, duration=DURATION, v_land_max=0.1, u_pre=None,
                 position_noise=3.0e-5, force_noise=20.0, catch_gap=0.3e-3, held_plan=True):
        super().__init__(model, sample_time, supply_voltage)
        if not 0.0 < current_bandwidth <= 1.0:
            raise ValueError(f'current_bandwidth must be in (0, 1] per sample, '
                             f'got {current_bandwidth}')
        self.kp, self.ki = float(kp), float(ki)
        self.current_feedforward = bool(current_feedforward)
        self.w_c = float(current_bandwidth) / self.sample_time
        if not catch_gap >= 0.0:
            raise ValueError(f'catch_gap must be >= 0 m, got {catch_gap}')
        self.catch_gap = float(catch_gap)
        self._design(start_gap, v0, i0, duration, v_land_max, u_pre, position_noise,
                     force_noise, 1.0, held_plan)
        self._make_plans()
        self.start()

    def start(self, feedforward=None):
        """Reset phases and both integrators."""
        super().start(feedforward)
        self._int_e = self._int_i = 0.0
        self.i_cmd = math.nan

    def feedback(self, tau, x, v, acc, i_c, ref, off):
        """Outer PI -> current command -> inner PI -> voltage."""
        fl, ts, trajectory = self.flat, self.sample_time, self.plan.trajectory
        e = ref[0] + off - x                       # lag behind the reference (m)
        self._int_e += e * ts
        i_ff = trajectory.current(tau) if self.current_feedforward else 0.0
        i_pi = self.kp * e + self.ki * self._int_e
        i_cmd = max(i_ff + i_pi, 0.0)
        # current at the next sample: the error shrinks by the factor 1 - w_c T
        i_next = (trajectory.current(tau + ts) if self.current_feedforward else 0.0) + i_pi
        if fl.y_seat - x < self.catch_gap:          # near the seat: at least the holding current
            i_cmd, i_next = max(i_cmd, self.i_hold), max(i_next, self.i_hold)
        self.i_cmd = i_cmd
        err = i_cmd - i_c
        i_target = max(i_next - (1.0 - self.w_c * ts) * err, 0.0)
        # the flux step that gets there (Eq. (5)), at the position predicted for then
        gap, gap_next = fl.y_seat - x, fl.y_seat - (x + v * ts + 0.5 * acc * ts * ts)
        model = self.model
        u = ((model.flux_from_current(i_target, max(gap_next, 0.0))
              - model.flux_from_current(i_c, max(gap, 0.0))) / ts
             + fl.r * 0.5 * (i_c + i_target) + fl.r * self.w_c * self._int_i)
        if abs(u) < self.supply:                   # anti-windup: hold while clipped
            self._int_i += err * ts
        return u

    def extra_signals(self):
        return {'i_cmd': self.i_cmd}
