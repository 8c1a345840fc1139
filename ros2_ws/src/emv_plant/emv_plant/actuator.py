"""The power stage between a voltage command and the coils (pure Python).

Commands are clipped to plus/minus the supply voltage; with ``pwm_bits`` > 0
the applied voltage is the supply times a duty cycle quantised to
``2**pwm_bits`` steps per polarity (seed 001's H-bridge gives +V / 0 / -V).
"""

__all__ = ['Actuator']


class Actuator:
    """Clip and quantise coil voltage commands; count the clipped ones."""

    def __init__(self, supply_voltage, pwm_bits=0):
        if not supply_voltage > 0.0:
            raise ValueError(f'supply_voltage must be > 0 V, got {supply_voltage}')
        if not 0 <= pwm_bits <= 24:
            raise ValueError(f'pwm_bits must be in [0, 24], got {pwm_bits}')
        self.supply = float(supply_voltage)
        self.steps = 2 ** int(pwm_bits) if pwm_bits else 0
        self.clipped = 0

    def apply(self, u):
        """Voltage (V) the coil sees for command ``u`` (V, finite)."""
        s = self.supply
        if u > s or u < -s:
            self.clipped += 1
            u = s if u > 0.0 else -s
        if self.steps:
            u = round(u / s * self.steps) * s / self.steps
        return u
