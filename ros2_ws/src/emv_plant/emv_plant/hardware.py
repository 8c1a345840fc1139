"""One hardware interface for the real-time loop: the simulator or the driver.

Like a ros2_control hardware interface, both give per sample

- ``read(now, slot)``: the measurement ``(n, t, y, i_l, i_u, phi_l, phi_u)`` of
  CONTRACT.md taken at wall-clock instant ``now`` (None: no data this slot);
- ``write(n, u_l, u_u, now)``: apply and hold the command for sample ``n``
  (raises :class:`emv_plant.plant.Rejected` for one it refuses; counted);
- ``status()``: counters for logs and diagnostics; ``close()``: safe state,
  returns the errors met.

:class:`emv_plant.driver.Driver` is the real bench (sysfs PWM + IIO).
:class:`SimulatedHardware` is the simulator as a real-time HIL plant: each
read integrates one sample under the command held since the last one, so
the plant runs at the loop's rate (a skipped slot slows plant time, it never
jumps).  It alone also gives ``truth()`` and the ``contacts`` of the last
sample (the simulator-only topics).
"""

from emv_plant import driver as _driver
from emv_plant import parameters as _plant
from emv_plant.plant import Plant

__all__ = ['HARDWARE', 'SimulatedHardware']


class SimulatedHardware:
    """:class:`emv_plant.plant.Plant` behind the hardware interface."""

    def __init__(self, plant):
        self.plant = plant
        self.sample_time = plant.sim.sample_time
        #: contacts inside the sample the last read integrated
        self.contacts = []
        self._started = False

    def read(self, now, slot=None):
        """Integrate the sample just held (not before the first), then measure
        (``slot`` is not used: the plant advances one sample per read)."""
        if self._started:
            self.contacts = self.plant.tick()
        self._started = True
        return self.plant.measurement()

    def write(self, n, u_l, u_u, now):
        """Hold the command from now on (a late one is counted by the plant)."""
        self.plant.hold(n, u_l, u_u)

    def truth(self):
        """The simulator's :data:`~emv_common.schema.PLANT_TRUTH` row."""
        return self.plant.sim.truth()

    def status(self):
        """The plant's counters."""
        return self.plant.status()

    def close(self):
        """Both coils to 0 V."""
        self.plant.held = (0.0, 0.0)
        return []


#: hardware name -> (parameter specs, check(values) -> params, make(params, log, link))
HARDWARE = {
    'simulator': (_plant.PARAMETERS, _plant.check,
                  lambda p, log, link: SimulatedHardware(Plant(p))),
    'driver': (_driver.PARAMETERS, _driver.check,
               lambda p, log, link: _driver.Driver(p, log=log, link=link)),
}
