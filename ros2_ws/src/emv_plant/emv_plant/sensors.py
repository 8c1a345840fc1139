"""What the bench's sensors read from the simulated actuator (pure Python).

Position noise follows seed 000 Sec. VIII: a mean noise amplitude of 0.09 mm
at the fully open end and 0.06 mm at the closed end, linear in between.  The
paper's "mean noise amplitude" is read as the mean absolute deviation of a
Gaussian, so the standard deviation is that amplitude times sqrt(pi/2).
Currents get Gaussian noise of ``current_noise`` (A, standard deviation).
Optional ADC quantisation rounds each reading to its least significant bit.

Flux linkage is either ``measured`` (a search coil: the true flux plus the
quantisation of ``flux_lsb``), ``reconstructed`` from the measured current and
position through the model's static map (seed 002 Eq. (19), seed 003
Eq. (20)), or ``none`` (the bench has no flux sensor: NaN on the wire).
"""

import math
import random

__all__ = ['FLUX_SOURCES', 'Sensors']

FLUX_SOURCES = ('measured', 'reconstructed', 'none')
_MAD_TO_SIGMA = math.sqrt(math.pi / 2.0)


def _quantise(x, lsb):
    return round(x / lsb) * lsb if lsb > 0.0 else x


class Sensors:
    """Position, current and flux readings with seeded noise."""

    def __init__(self, model, noise=False, seed=0, position_noise_open=0.09e-3,
                 position_noise_closed=0.06e-3, current_noise=0.01, position_lsb=0.0,
                 current_lsb=0.0, flux_lsb=0.0, flux='measured'):
        if flux not in FLUX_SOURCES:
            raise ValueError(f'flux source must be one of {FLUX_SOURCES}, got {flux!r}')
        for name, value in (('position_noise_open', position_noise_open),
                            ('position_noise_closed', position_noise_closed),
                            ('current_noise', current_noise), ('position_lsb', position_lsb),
                            ('current_lsb', current_lsb), ('flux_lsb', flux_lsb)):
            if not value >= 0.0:
                raise ValueError(f'{name} must be >= 0, got {value}')
        self.model = model
        self.noise = bool(noise)
        self.rng = random.Random(seed)
        self.sigma_open = position_noise_open * _MAD_TO_SIGMA
        self.sigma_closed = position_noise_closed * _MAD_TO_SIGMA
        self.current_sigma = current_noise
        self.position_lsb = position_lsb
        self.current_lsb = current_lsb
        self.flux_lsb = flux_lsb
        self.flux = flux

    def position_sigma(self, y):
        """Standard deviation (m) of the position noise at ``y``."""
        ys = self.model.y_seat
        w = min(max((y + ys) / (2.0 * ys), 0.0), 1.0)   # 0 open .. 1 closed
        return self.sigma_open + w * (self.sigma_closed - self.sigma_open)

    def read(self, state):
        """Return ``(y, i_l, i_u, phi_l, phi_u)`` as the sensors read ``state``."""
        model = self.model
        y = state[0]
        i_l, i_u = model.currents(state)
        if self.noise:
            gauss = self.rng.gauss
            y += gauss(0.0, self.position_sigma(y))
            i_l += gauss(0.0, self.current_sigma)
            i_u += gauss(0.0, self.current_sigma)
        y = _quantise(y, self.position_lsb)
        i_l = _quantise(i_l, self.current_lsb)
        i_u = _quantise(i_u, self.current_lsb)
        if self.flux == 'measured':
            phi_l, phi_u = (_quantise(p, self.flux_lsb) for p in model.fluxes(state))
        elif self.flux == 'reconstructed':
            g_l, g_u = model.gaps(min(max(y, -model.y_seat), model.y_seat))
            phi_l = model.flux_from_current(i_l, g_l)
            phi_u = model.flux_from_current(i_u, g_u)
        else:
            phi_l = phi_u = math.nan
        return y, i_l, i_u, phi_l, phi_u
