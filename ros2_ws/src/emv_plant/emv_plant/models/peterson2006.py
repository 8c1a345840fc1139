"""Seeds 002/003: Peterson et al., two-coil flux model.

Seed 003 Sec. III with Table I (m = 0.27 kg, k_s = 158e3 N/m, b = 7.53 kg/s,
l = 4 mm, r = 6 Ohm, k_b = 4e-5 m), in seed 003's convention
``k_a = 29.92e-6``, ``F = lambda^2 / (2 k_a)``,
``dlambda/dt = V - r lambda (k_b + gap) / k_a``.  Seed 002 writes the same
force as ``lambda^2 / (4 k_a')`` with ``k_a' = k_a / 2 = 14.96e-6`` (its
Eqs. (5), (7)); both describe one actuator.

The papers measure ``z`` from the lower coil (0..2l); the wire carries
``y = z - l``.
"""

import math

from emv_plant.models.base import ActuatorModel

__all__ = ['Peterson2006']


class Peterson2006(ActuatorModel):
    """Flux model of seeds 002/003 with both coils."""

    name = 'peterson2006'
    reference = ('Peterson, Stefanopoulou, Freudenberg, ACC 2004, Eqs. (5)-(8); '
                 'Peterson, Grizzle, Stefanopoulou, IEEE TCST 14(2), 2006, Sec. III')
    y_seat = 4.0e-3        # l (m): half the travel
    mass = 0.27            # m (kg)
    default_supply = 180.0  # seed 003 Sec. IV: 180 V supply
    k_s = 158.0e3          # spring constant (N/m)
    b = 7.53               # damping (kg/s)
    r = 6.0                # coil resistance (Ohm)
    k_a = 29.92e-6         # seed 003 convention (N m^2 / A^2)
    k_b = 4.0e-5           # (m)
    # slowest inductance 2 k_a' / (k_b + 2 l) at the widest gap
    fastest_time_constant = k_a / (r * (k_b + 2.0 * y_seat))
    #: inductance: k_a (L = 2 k_a / (k_b + gap) and the force lambda^2 / (2 k_a)
    #: of the same coil)
    scales = {'mass': ('mass',), 'damping': ('b',), 'stiffness': ('k_s',),
              'resistance': ('r',), 'inductance': ('k_a',)}

    def derivatives(self, s, u_l, u_u, f_ext):
        """d/dt (y, v, lambda_l, lambda_u), seed 003 Sec. III."""
        y, v, lam_l, lam_u = s[0], s[1], s[2], s[3]
        ka = self.k_a
        f_mag = (lam_u * lam_u - lam_l * lam_l) / (2.0 * ka)
        dv = (f_mag - self.k_s * y - self.b * v + f_ext) / self.mass
        c = self.r / ka
        return (v, dv,
                u_l - c * lam_l * (self.k_b + self.y_seat + y),
                u_u - c * lam_u * (self.k_b + self.y_seat - y))

    def currents(self, s):
        """Seed 002 Eq. (8): i = lambda (k_b + gap) / (2 k_a') ."""
        g_l, g_u = self.gaps(s[0])
        return (s[2] * (self.k_b + g_l) / self.k_a,
                s[3] * (self.k_b + g_u) / self.k_a)

    def force_map(self, i, gap):
        """Seed 002 Eq. (4): F_mag(i, gap) = k_a' i^2 / (k_b + gap)^2 (N)."""
        return 0.5 * self.k_a * i * i / (self.k_b + gap) ** 2

    def flux_from_current(self, i, gap):
        """Seed 002 Eq. (19) / seed 003 Eq. (20): lambda = sqrt(2 k_a F_mag(i, gap)),
        signed like the current."""
        lam = (2.0 * self.k_a * self.force_map(i, gap)) ** 0.5
        return lam if i >= 0.0 else -lam

    def gap_from_flux(self, lam, i, margin=0.0):
        """Closed-form inverse of seed 002 Eq. (8): gap = i k_a / lambda - k_b
        (NaN where not invertible, see ActuatorModel.gap_from_flux)."""
        if not self._invertible(lam, i):
            return math.nan
        return self._in_stroke(i * self.k_a / lam - self.k_b, margin)

    def coil_resistance(self):
        """r = 6 Ohm."""
        return self.r
