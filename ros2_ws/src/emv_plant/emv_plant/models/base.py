"""The interface every actuator model shares (pure Python, no ROS).

A model holds one paper's equations in the wire convention of CONTRACT.md:
``y`` = 0 at the spring-neutral midpoint, positive towards the upper (closing)
coil, seats at ``+y_seat`` (upper, valve closed) and ``-y_seat`` (lower,
valve open).  A model whose paper measures from a coil converts at this
boundary.  States are plain float sequences ``(y, v, phi_l, phi_u, ...)``:
numpy on a 4-element state costs ten times more than floats on the hot path.
"""

import copy
import math

__all__ = ['SCALE_NAMES', 'ActuatorModel', 'ModelParameterError']

#: the physical parameters a plant may deviate from its design in, by name
#: (plant_node's ``<name>_scale``)
SCALE_NAMES = ('mass', 'damping', 'stiffness', 'resistance', 'inductance')

#: coil current (A) below which flux and current carry no gap information
SELF_SENSING_MIN_CURRENT = 1.0e-6
# rounding (m) of a closed-form gap that still counts as within the stroke
_GAP_ROUNDING = 1.0e-12


class ModelParameterError(ValueError):
    """A model parameter is outside its physical range."""


class ActuatorModel:
    """Two-coil electromagnetic valve actuator.

    Subclasses set the class attributes and implement :meth:`derivatives`,
    :meth:`currents`, :meth:`flux_from_current` and :meth:`coil_resistance`.
    """

    #: model name as selected by the plant node's ``model`` parameter
    name = ''
    #: paper the equations come from
    reference = ''
    #: seat position (m); the armature moves on ``[-y_seat, +y_seat]``
    y_seat = 4.0e-3
    #: moving mass (kg)
    mass = 0.0
    #: supply voltage of the paper's rig (V), the node's default clip
    default_supply = 0.0
    #: names of the state components
    state_names = ('y', 'v', 'phi_l', 'phi_u')
    #: fastest time constant the explicit integrator must resolve (s);
    #: the simulator picks its substep from it
    fastest_time_constant = 1.0e-3
    #: scale name (:data:`SCALE_NAMES`) -> the attributes it multiplies
    scales = {}

    def derivatives(self, s, u_l, u_u, f_ext):
        """Return ds/dt for state ``s``, coil voltages and external force (N)."""
        raise NotImplementedError

    def currents(self, s):
        """Return the coil currents ``(i_l, i_u)`` (A) of state ``s``."""
        raise NotImplementedError

    def flux_from_current(self, i, gap):
        """Static flux linkage (Vs) of a coil carrying ``i`` at air gap ``gap`` (m).

        This is the map a bench uses to reconstruct flux from measured
        current and position (seed 002 Eq. (19), seed 003 Eq. (20)).
        """
        raise NotImplementedError

    def coil_resistance(self):
        """Return the coil resistance (Ohm)."""
        raise NotImplementedError

    def gap_from_flux(self, phi, i, margin=0.0):
        """Self-sensing: the air gap (m) at which a coil carrying ``i`` has flux
        linkage ``phi``, the inverse of :meth:`flux_from_current` over the gap.

        Returns NaN where it is not invertible: ``abs(i)`` below
        ``SELF_SENSING_MIN_CURRENT``, flux and current of opposite signs, or no
        gap within ``[-margin, 2 y_seat + margin]`` gives this flux (``margin``
        > 0 admits noisy readings just beyond the stroke).  This generic
        version finds the root with scipy's brentq (the flux falls
        monotonically with the gap at a fixed current); models override it
        with their closed form.
        """
        if not self._invertible(phi, i):
            return math.nan
        lo, hi = -margin - _GAP_ROUNDING, 2.0 * self.y_seat + margin + _GAP_ROUNDING

        def miss(gap):
            return self.flux_from_current(i, gap) - phi
        if miss(lo) * miss(hi) > 0.0:
            return math.nan
        # imported here: the models load without scipy (the driver's guard needs them)
        from scipy.optimize import brentq
        gap = brentq(miss, lo, hi, xtol=1e-15, rtol=4.0 * 2.220446049250313e-16)
        return self._in_stroke(gap, margin)

    def _invertible(self, phi, i):
        return abs(i) >= SELF_SENSING_MIN_CURRENT and phi * i > 0.0

    def _in_stroke(self, gap, margin):
        """``gap`` if it lies within ``[-margin, 2 y_seat + margin]`` (up to
        rounding, then clipped to it), else NaN."""
        lo, hi = -margin, 2.0 * self.y_seat + margin
        if not lo - _GAP_ROUNDING <= gap <= hi + _GAP_ROUNDING:
            return math.nan
        return min(max(gap, lo), hi)

    def stiffness_rate(self, s):
        """Largest local decay rate (1/s) of state ``s``; default: constant."""
        return 1.0 / self.fastest_time_constant

    def scaled(self, **factors):
        """A copy with physical parameters multiplied: a plant that is not its
        design model (``mass=1.1``, ``damping=2``, ...; see :attr:`scales` for
        what each multiplies).  Raises :class:`ModelParameterError` for an
        unknown name or a factor that is not positive."""
        m = copy.copy(self)
        for name, factor in factors.items():
            if name not in self.scales:
                raise ModelParameterError(f"unknown scale '{name}'; allowed: "
                                          f"{', '.join(SCALE_NAMES)}")
            if not factor > 0.0:
                raise ModelParameterError(f'scale {name} must be > 0, got {factor}')
            for attr in self.scales[name]:
                setattr(m, attr, getattr(self, attr) * factor)
        if not isinstance(getattr(type(self), 'fastest_time_constant'), property):
            # a constant of the class: the electrical time constant goes with L / R
            m.fastest_time_constant = (self.fastest_time_constant
                                       * factors.get('inductance', 1.0)
                                       / factors.get('resistance', 1.0))
        return m

    # -- derived helpers shared by all models -------------------------------

    def gaps(self, y):
        """Air gaps ``(lower, upper)`` (m) at position ``y``."""
        return y + self.y_seat, self.y_seat - y

    def seated_state(self, seat, hold_voltage):
        """State at rest on ``seat`` (+1 upper, -1 lower) with the held coil
        at the steady-state flux of ``hold_voltage`` (0: no flux)."""
        y = seat * self.y_seat
        i_hold = hold_voltage / self.coil_resistance()
        s = [y, 0.0] + [0.0] * (len(self.state_names) - 2)
        s[3 if seat > 0 else 2] = self.coil_state(i_hold, 0.0)
        return s

    def coil_state(self, i, gap):
        """Coil state component for current ``i`` at ``gap`` (default: its flux)."""
        return self.flux_from_current(i, gap)

    def fluxes(self, s):
        """Flux linkages ``(phi_l, phi_u)`` (Vs) of state ``s`` (default: states 2, 3)."""
        return s[2], s[3]

    def acceleration(self, s, u_l, u_u, f_ext):
        """Armature acceleration (m/s^2) of state ``s``."""
        return self.derivatives(s, u_l, u_u, f_ext)[1]
