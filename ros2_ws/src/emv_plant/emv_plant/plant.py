"""The simulated bench behind plant_node, free of ROS: model, power stage,
sensors, and the command rules of CONTRACT.md (lock-step and real time).
"""

import math
from collections import Counter, deque

from emv_common.schema import MEASUREMENT
from emv_plant.actuator import Actuator
from emv_plant.models import make_model
from emv_plant.models.base import SCALE_NAMES
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator

__all__ = ['Plant', 'Rejected', 'check_command']

# integrated commands remembered to tell a late second delivery from a stale command
_REMEMBERED = 16


class Rejected(ValueError):
    """A voltage command that is not integrated; ``cause`` names why."""

    def __init__(self, cause, text):
        super().__init__(text)
        self.cause = cause


def check_command(n, u_l, u_u):
    """Raise :class:`Rejected` (``non_finite``, ``bad_index``) for a command no
    plant or driver may apply."""
    if not (math.isfinite(n) and math.isfinite(u_l) and math.isfinite(u_u)):
        raise Rejected('non_finite', f'non-finite command n={n} u_l={u_l} u_u={u_u}')
    if n != int(n):
        raise Rejected('bad_index', f'sample index {n} is not an integer')


class Plant:
    """Simulator + actuator + sensors built from checked plant_node parameters;
    ``compiled`` False runs the pure-Python reference simulator (benchmarks)."""

    def __init__(self, p, compiled=True):
        options = {'eddy_currents': True} if p['eddy_currents'] else {}
        self.model = make_model(p['model'], **options).scaled(
            **{name: p[f'{name}_scale'] for name in SCALE_NAMES})
        # coil heating: the resistance attributes at t = 0 and their growth (1/s)
        self._resistance = {a: getattr(self.model, a) for a in self.model.scales['resistance']}
        self._drift = p['resistance_drift'] / 100.0
        # compiled samples (emv_plant.kernels): equal to the Python ones to the bit
        self.sim = Simulator(self.model, p['sample_time'], p['initial_state'],
                             p['initial_hold_voltage'], p['gas_force_peak'], p['restitution'],
                             compiled=compiled)
        self.actuator = Actuator(p['supply_voltage'], p['pwm_bits'])
        self.sensors = Sensors(self.model, p['sensor_noise'], p['seed'],
                               p['position_noise_open'], p['position_noise_closed'],
                               p['current_noise'], p['position_lsb'], p['current_lsb'],
                               flux=p['flux_sensor'])
        self.rejected = Counter()
        #: further deliveries of a command already integrated (not rejections)
        self.duplicates = 0
        self._applied = deque(maxlen=_REMEMBERED)
        self.late = 0
        self.watchdog_trips = 0
        self.contacts = 0
        self.held = (0.0, 0.0)
        self._measurement = None

    def measurement(self):
        """The :data:`~emv_common.schema.MEASUREMENT` row read at the current sample.

        The reading (and its noise) is drawn once per sample, so a re-published
        sample is the same message.
        """
        if self._measurement is None or self._measurement[0] != self.sim.n:
            sim = self.sim
            y, i_l, i_u, phi_l, phi_u = self.sensors.read(sim.state)
            self._measurement = MEASUREMENT.row(n=float(sim.n), t=sim.t, y=y, i_l=i_l, i_u=i_u,
                                                phi_l=phi_l, phi_u=phi_u)
        return self._measurement

    def _voltages(self, u_l, u_u):
        return self.actuator.apply(u_l), self.actuator.apply(u_u)

    def command(self, n, u_l, u_u):
        """Lock-step: integrate one sample if ``n`` is the awaited sample.

        Returns the contacts inside the sample.  A command already integrated,
        delivered again (a controller answers a re-published or duplicated
        sample whose first answer was still in flight) is counted in
        :attr:`duplicates` and returns None: it is no fault, and counting it
        as rejected made a rogue-burst drill count 101 of 100.  Anything else
        raises :class:`Rejected` (counted in :attr:`rejected`).
        """
        if (n, u_l, u_u) in self._applied:
            self.duplicates += 1
            return None
        try:
            check_command(n, u_l, u_u)
            if n < self.sim.n:
                raise Rejected('stale', f'command for sample {int(n)}, awaiting {self.sim.n}')
            if n > self.sim.n:
                raise Rejected('future', f'command for sample {int(n)}, awaiting {self.sim.n}')
        except Rejected as err:
            self.rejected[err.cause] += 1
            raise
        self._applied.append((n, u_l, u_u))
        self.held = self._voltages(u_l, u_u)
        return self._step()

    def hold(self, n, u_l, u_u):
        """Real time: hold this command from now on; count it late if its sample
        has passed."""
        try:
            check_command(n, u_l, u_u)
        except Rejected as err:
            self.rejected[err.cause] += 1
            raise
        if n < self.sim.n:
            self.late += 1
        self.held = self._voltages(u_l, u_u)

    def release(self):
        """Real time: both coils to 0 V (the controller went silent); counted."""
        if self.held != (0.0, 0.0):
            self.held = (0.0, 0.0)
            self.watchdog_trips += 1

    def tick(self):
        """Real time: integrate one sample with the held command."""
        return self._step()

    def resistance_factor(self):
        """The coil resistance now over its value at t = 0 (``resistance_drift``)."""
        return 1.0 + self._drift * self.sim.t

    def _step(self):
        if self._drift:
            factor = self.resistance_factor()
            for attr, r0 in self._resistance.items():
                setattr(self.model, attr, r0 * factor)
        contacts = self.sim.step(*self.held)
        self.contacts += len(contacts)
        return contacts

    def status(self):
        """Counters for logs and diagnostics."""
        return {'sample': self.sim.n, 'contacts': self.contacts,
                'rejected': dict(self.rejected), 'duplicates': self.duplicates, 'late': self.late,
                'watchdog_trips': self.watchdog_trips,
                'clipped': self.actuator.clipped, 'stiff_samples': self.sim.stiff_samples,
                'resistance_factor': self.resistance_factor()}
