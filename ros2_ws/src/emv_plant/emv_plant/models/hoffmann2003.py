"""Seed 000: Hoffmann, Peterson, Stefanopoulou, two-coil flux model.

Eqs. (1)-(7) with the printed parameters (m = 0.2 kg, G = 6 kg/s,
D = 150000 N/m, R = 50 Ohm, Y_u = -Y_l = 4.1 mm, h = 0.1 mm,
L_f = 0.06 Vs/A, dL_f = 0.027 Vs/A, Y_f = 0.5 mm).

Two variants:

* ``hoffmann2003`` (as simulated, the default for this paper): the magnetic
  force entering Newton's law is ``f_mag / m``.  Only this reading reproduces
  the paper's printed linearisation A0 at the contact point (all entries but
  the sign of A21, a misprint: it is -150000 1/s^2) and the Fig. 4 threshold
  (the unstable equilibria are reachable with 200 V only for Y0 <= -3.25 mm).
* ``hoffmann2003_printed``: Eq. (1) with ``F = f_mag`` as printed.  Holding
  the armature at a seat then needs 235.7 V, more than the 200 V supply.
"""

import math

from emv_plant.models.base import ActuatorModel

__all__ = ['Hoffmann2003', 'Hoffmann2003Printed']


class Hoffmann2003(ActuatorModel):
    """Seed 000 model as the paper simulated it (force ``f_mag / m``)."""

    name = 'hoffmann2003'
    reference = 'Hoffmann, Peterson, Stefanopoulou, IEEE TCST 11(2), 2003, Eqs. (1)-(7)'
    y_seat = 4.1e-3 - 0.1e-3
    mass = 0.2
    default_supply = 200.0
    damping = 6.0          # G (kg/s)
    stiffness = 150000.0   # D (N/m)
    resistance = 50.0      # R (Ohm)
    l_f = 0.06             # L_f (Vs/A)
    dl_f = 0.027           # Delta L_f (Vs/A)
    y_f = 0.5e-3           # Y_f (m)
    #: divisor of f_mag in Newton's law (m for the as-simulated reading)
    force_divisor = mass
    # fastest electrical pole R / (L_f - dL_f) at a wide gap
    fastest_time_constant = (l_f - dl_f) / resistance
    #: mass: m in Newton's law (the force map's divisor stays the design's:
    #: it is part of the as-simulated force law); inductance: L_f and dL_f
    scales = {'mass': ('mass',), 'damping': ('damping',), 'stiffness': ('stiffness',),
              'resistance': ('resistance',), 'inductance': ('l_f', 'dl_f')}

    def inductance(self, gap):
        """Coil inductance L_f - dL_f (1 - exp(-gap / Y_f)) (Vs/A)."""
        return self.l_f - self.dl_f * (1.0 - math.exp(-gap / self.y_f))

    def f_mag(self, phi, gap):
        """Printed magnetic force map f_mag(Phi, gap)."""
        e = math.exp(-gap / self.y_f)
        den = self.l_f - self.dl_f * (1.0 - e)
        return self.dl_f * phi * phi * e / (2.0 * self.y_f * den * den)

    def derivatives(self, s, u_l, u_u, f_ext):
        """Eqs. (4)-(7): d/dt (Y, V, Phi_l, Phi_u)."""
        y, v, phi_l, phi_u = s[0], s[1], s[2], s[3]
        g_l = y + self.y_seat
        g_u = self.y_seat - y
        e_l = math.exp(-g_l / self.y_f)
        e_u = math.exp(-g_u / self.y_f)
        den_l = self.l_f - self.dl_f * (1.0 - e_l)
        den_u = self.l_f - self.dl_f * (1.0 - e_u)
        k = self.dl_f / (2.0 * self.y_f * self.force_divisor)
        f_l = -k * phi_l * phi_l * e_l / (den_l * den_l)
        f_u = k * phi_u * phi_u * e_u / (den_u * den_u)
        m = self.mass
        dv = (-self.stiffness * y - self.damping * v + f_l + f_u + f_ext) / m
        return (v, dv,
                u_l - self.resistance * phi_l / den_l,
                u_u - self.resistance * phi_u / den_u)

    def currents(self, s):
        """f_I of both coils: I = Phi / L(gap)."""
        g_l, g_u = self.gaps(s[0])
        return s[2] / self.inductance(g_l), s[3] / self.inductance(g_u)

    def flux_from_current(self, i, gap):
        """Phi = L(gap) I, the inverse of f_I."""
        return self.inductance(gap) * i

    def gap_from_flux(self, phi, i, margin=0.0):
        """Closed-form inverse of Phi = L(gap) I: gap = -Y_f ln(1 - (L_f - Phi / I) / dL_f)
        (NaN where not invertible, see ActuatorModel.gap_from_flux)."""
        if not self._invertible(phi, i):
            return math.nan
        arg = 1.0 - (self.l_f - phi / i) / self.dl_f
        if arg <= 0.0:
            return math.nan
        return self._in_stroke(-self.y_f * math.log(arg), margin)

    def coil_resistance(self):
        """R = 50 Ohm."""
        return self.resistance


class Hoffmann2003Printed(Hoffmann2003):
    """Seed 000 model with Eq. (1) as printed (force ``f_mag``)."""

    name = 'hoffmann2003_printed'
    force_divisor = 1.0
