"""Seed 001: Chung, Koch, Lynch, solenoid valve with magnetic saturation.

Eq. (1) flux linkage ``lambda = lambda_s (1 - exp(-i f(x)))`` with
``f(x) = 2 C_1 / (C_2 - x) + C_3``, Eq. (3) coenergy force, Eq. (4)
Newton's law, Eq. (5) coil circuit; parameters of Sec. II
(lambda_s = 0.0763 Wb, C_1 = 2.30e-2 mm/A, C_2 = 4.04 mm, C_3 = 4.18e-4 1/A,
m = 0.2773 kg, k_s = 250.98 N/mm, B = 12.75 Ns/m, R_c = 0.52 Ohm, 42 V).

The paper's position ``x`` already is the wire's ``y`` (midpoint 0, closer
coil 1 at +4 mm).  Coil 2 (opener, lower) is the mirror image, ``f(-y)``.

The integrated coil states are the currents, as in the paper's Eq. (6):
in saturation the flux linkage approaches lambda_s to within float64's
resolution while the current still moves, so flux would not be a usable
state.  Eq. (1) has an incremental inductance ``dlambda/di`` that vanishes in deep
saturation (e.g. 42 V held on a seated coil drives 80 A, where it is
1e-42 H): no integrator can follow that.  A real coil keeps its air-core
inductance, so a position-independent ``l_0`` (default 10 uH: 2 % of the
unsaturated inductance at the widest gap, 1e-4 of it at the seat) is added
to the flux linkage.  Being independent of position it leaves the force of
Eq. (3) unchanged (the coenergy gains ``l_0 i^2 / 2``); ``l_0 = 0`` is Eq. (1)
exactly.  Where the coil is still too stiff for explicit steps the
simulator switches to an implicit integrator.

Optional eddy-current branch, Eqs. (26)-(28): a parallel ``R_e``, ``L_e``
path with ``i = i_c + i_e``.  The paper fits ``R_e(x, i_c)``, ``L_e(x, i_c)``
by FEA tables that it does not print, so constants are used:
``R_e = 10 Ohm``, ``L_e = 1 mH`` (time constant 0.1 ms, an assumption).
"""

import math

from emv_plant.models.base import ActuatorModel, ModelParameterError

__all__ = ['Chung2007', 'MAX_EXPONENT']

#: exp(-a) is floored here so the stiffness estimate stays finite
MAX_EXPONENT = 700.0


class Chung2007(ActuatorModel):
    """Saturation model of seed 001, both coils, optional eddy branch."""

    name = 'chung2007'
    reference = 'Chung, Koch, Lynch, IEEE TCST 15(2), 2007, Eqs. (1)-(6), (26)-(28)'
    y_seat = 4.0e-3
    mass = 0.2773
    default_supply = 42.0
    state_names = ('y', 'v', 'i_l', 'i_u')
    lambda_s = 0.0763      # saturated flux linkage (Wb)
    c1 = 2.30e-2 * 1e-3    # m/A
    c2 = 4.04e-3           # m
    c3 = 4.18e-4           # 1/A
    k_s = 250.98e3         # N/m
    b = 12.75              # Ns/m
    r_c = 0.52             # Ohm
    #: damping: B; inductance: lambda_s and the air-core l_0 (the flux at a given
    #: current; the saturation current scale f(x) stays)
    scales = {'mass': ('mass',), 'damping': ('b',), 'stiffness': ('k_s',),
              'resistance': ('r_c',), 'inductance': ('lambda_s', 'l_0')}

    def __init__(self, eddy_currents=False, r_e=10.0, l_e=1.0e-3, l_0=1.0e-5):
        if r_e <= 0.0 or l_e <= 0.0:
            raise ModelParameterError('eddy branch needs r_e > 0 Ohm and l_e > 0 H')
        if l_0 < 0.0:
            raise ModelParameterError(f'air-core inductance l_0 must be >= 0 H, got {l_0}')
        self.l_0 = float(l_0)
        self.eddy = bool(eddy_currents)
        self.r_e = float(r_e)
        self.l_e = float(l_e)
        if self.eddy:
            self.state_names = ('y', 'v', 'i_l', 'i_u', 'i_e_l', 'i_e_u')

    def f(self, gap):
        """f of Eq. (1) at distance ``C_2 - x`` = ``gap + (C_2 - y_seat)``."""
        return 2.0 * self.c1 / (gap + self.c2 - self.y_seat) + self.c3

    def _coil(self, i, gap, gap_rate, e_volts):
        """One coil: flux (Vs), attractive force (N) and di/dt (A/s).

        ``e_volts`` is dlambda/dt (Eq. (5) or (26)); Eq. (6) solves
        dlambda/dt = lambda_s exp(-a) (f di/dt + i df/dgap dgap/dt) + l_0 di/dt
        for di/dt.
        """
        d = gap + self.c2 - self.y_seat
        f = 2.0 * self.c1 / d + self.c3
        df_dgap = -2.0 * self.c1 / (d * d)
        a = abs(i) * f
        unsat = math.exp(-min(a, MAX_EXPONENT))
        sat = self.lambda_s * unsat
        lam = self.lambda_s - sat
        force = self.lambda_s * (-df_dgap) / (f * f) * (1.0 - (1.0 + a) * unsat)
        di = (e_volts - sat * i * df_dgap * gap_rate) / (sat * f + self.l_0)
        return (lam if i >= 0.0 else -lam) + self.l_0 * i, force, di

    def derivatives(self, s, u_l, u_u, f_ext):
        """d/dt (y, v, i_l, i_u[, i_e_l, i_e_u]), Eqs. (4)-(6), (26)-(28)."""
        y, v, i_l, i_u = s[0], s[1], s[2], s[3]
        if self.eddy:
            ie_l, ie_u = s[4], s[5]
        else:
            ie_l = ie_u = 0.0
        e_l = u_l - self.r_c * (i_l + ie_l)
        e_u = u_u - self.r_c * (i_u + ie_u)
        _, f_l, di_l = self._coil(i_l, self.y_seat + y, v, e_l)
        _, f_u, di_u = self._coil(i_u, self.y_seat - y, -v, e_u)
        dv = (f_u - f_l - self.k_s * y - self.b * v + f_ext) / self.mass
        if not self.eddy:
            return v, dv, di_l, di_u
        return (v, dv, di_l, di_u,
                (e_l - self.r_e * ie_l) / self.l_e,
                (e_u - self.r_e * ie_u) / self.l_e)

    def currents(self, s):
        """Coil terminal currents ``i_c + i_e`` (Eq. (27))."""
        if self.eddy:
            return s[2] + s[4], s[3] + s[5]
        return s[2], s[3]

    def fluxes(self, s):
        """Flux linkages of Eq. (1) from the magnetising currents."""
        g_l, g_u = self.gaps(s[0])
        return self.flux_from_current(s[2], g_l), self.flux_from_current(s[3], g_u)

    def coil_state(self, i, gap):
        """The coil state is the current itself."""
        return i

    def force(self, i, gap):
        """Eq. (3): attractive force (N) of a coil carrying ``i`` at ``gap``."""
        return self._coil(i, gap, 0.0, 0.0)[1]

    def flux_from_current(self, i, gap):
        """Eq. (1), signed like the current, plus the air-core ``l_0 i``."""
        lam = self.lambda_s * (1.0 - math.exp(-abs(i) * self.f(gap)))
        return (lam if i >= 0.0 else -lam) + self.l_0 * i

    def gap_from_flux(self, lam, i, margin=0.0):
        """Closed-form inverse of Eq. (1) (with ``l_0``) over the gap:
        f = -ln(1 - (|lambda| - l_0 |i|) / lambda_s) / |i|, then
        gap = 2 C_1 / (f - C_3) - (C_2 - y_seat).  ``i`` is the magnetising
        current (with eddy currents the terminal current differs from it).
        NaN where not invertible (see ActuatorModel.gap_from_flux), which
        includes deep saturation, where the flux no longer depends on the gap
        within float64 resolution.
        """
        if not self._invertible(lam, i):
            return math.nan
        a = abs(i)
        unsat = 1.0 - (abs(lam) - self.l_0 * a) / self.lambda_s
        if not 0.0 < unsat < 1.0:
            return math.nan
        f = -math.log(unsat) / a
        if f <= self.c3:
            return math.nan
        return self._in_stroke(2.0 * self.c1 / (f - self.c3) - self.c2 + self.y_seat, margin)

    def coil_resistance(self):
        """R_c = 0.52 Ohm."""
        return self.r_c

    @property
    def fastest_time_constant(self):
        """Unsaturated inductance at the widest gap over R_c (eddy: L_e / R_e)."""
        tau = self.lambda_s * self.f(2.0 * self.y_seat) / self.r_c
        return min(tau, self.l_e / (self.r_e + self.r_c)) if self.eddy else tau

    def stiffness_rate(self, s):
        """Largest local rate of Eq. (6) for either coil: R_c over the incremental
        inductance dlambda/di = lambda_s f exp(-i f) + l_0, plus the back-EMF
        rate |v| |df/dgap| / f (which grows as 1/gap near a seat, seed 002
        Sec. IV-C)."""
        rate = 1.0 / self.fastest_time_constant
        v = abs(s[1])
        for i, gap in ((s[2], s[0] + self.y_seat), (s[3], self.y_seat - s[0])):
            d = gap + self.c2 - self.y_seat
            f = 2.0 * self.c1 / d + self.c3
            unsat = math.exp(-min(abs(i) * f, MAX_EXPONENT))
            rate = max(rate, self.r_c / (self.lambda_s * f * unsat + self.l_0)
                       + v * 2.0 * self.c1 / (d * d * f))
        return rate
