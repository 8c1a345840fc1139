"""A PD controller on position with a fixed preset: the smallest complete
core of the bench's interface (emv_controller.interface.ControllerCore).

Opening direction only (the bench mirrors closing events): the armature
leaves the upper seat and is caught by the lower coil.

* release: the upper coil is emptied (``release_voltage``), the lower gets
  a fixed preset voltage, a share of the supply;
* feedback, once the armature is within ``switch_gap`` of the lower seat:
  ``u_l = u_hold + kp * (y - y_r) + kd * (v - v_r)`` (V, with y in m) on a
  reference that approaches the seat at ``landing_speed``, velocity from
  differences of y (noisy: 0.1 mm of sensor noise is 1 m/s at 10 kHz);
* landed within 10 um of the seat: the full supply while it is off the seat
  or the coil below the hold current, else the hold voltage.

Its defaults land hoffmann2003 from a held seat at 0.13 m/s in 4.1 ms
(``emv_controller.closed_loop.simulate_event``, no noise): worse than the
papers' cores, which is what the scorecard is for.
"""

from emv_controller.base import EventController, hold_voltage, landed


class PDController(EventController):
    """PD on position after a fixed preset (a template, not a paper's design)."""

    name = 'pd'
    reference = 'template of docs/examples/emv_pd_controller (not from a paper)'

    def __init__(self, model, sample_time, supply_voltage, preset_share=0.35,
                 switch_gap=2.0e-3, landing_speed=0.05, kp=1.0e4, kd=10.0):
        super().__init__(model, sample_time, supply_voltage)
        if not 0.0 <= preset_share <= 1.0:
            raise ValueError(f'pd: preset_share = {preset_share} is not in [0, 1]')
        self.u_preset = preset_share * self.supply
        self.u_hold = hold_voltage(model)
        self.switch_gap, self.landing_speed = switch_gap, landing_speed
        self.kp, self.kd = kp, kd
        self.start()

    def start(self, feedforward=None):
        super().start(feedforward)      # phase, switch, signals: the base's reset
        self._y_prev = None

    def update(self, s):
        y_seat = self.model.y_seat
        v = 0.0 if self._y_prev is None else (s.y - self._y_prev) / self.sample_time
        self._y_prev = s.y
        u_u = self.release_voltage(s)
        if self.phase == 'landed' or landed(s.y, y_seat):
            # hold what touched: the full supply while the armature is off the
            # seat or the coil below the hold current (the hold voltage alone
            # would take the coil's L/R to get there, and the spring pulls a
            # bouncing armature off meanwhile)
            self.phase = 'landed'
            held = landed(s.y, y_seat) and s.i_l >= self.u_hold / self.model.coil_resistance()
            return self.clip(self.u_hold if held else self.supply), u_u
        if self.switch_index is None and s.y + y_seat < self.switch_gap:
            self.phase, self.switch_index = 'feedback', s.k
            self.y_fb, self.v_fb = s.y, v
        if self.switch_index is None:
            self.phase = 'preset' if s.k else 'release'
            return self.clip(self.u_preset), u_u
        t = (s.k - self.switch_index) * self.sample_time
        y_r = max(-y_seat, self.y_fb - self.landing_speed * t)
        v_r = -self.landing_speed if y_r > -y_seat else 0.0
        self.signals = {'y_r': y_r, 'v_hat': v}
        return self.clip(self.u_hold + self.kp * (s.y - y_r) + self.kd * (v - v_r)), u_u
