"""Linearisation of an actuator model at the contact point (numpy).

Generic over the models of emv_plant: the equilibrium coil state that holds
the armature at the lower seat is found by root finding on the model's own
acceleration, and the Jacobian by central differences of
``model.derivatives``, so every controller designs itself from whatever
model it is started with.
"""

from collections import namedtuple

import numpy as np
from scipy.optimize import brentq

__all__ = ['Linearisation', 'linearise_at_contact']

#: continuous-time model (x = (y - y0, v, c - c0), u = u_l - u0): dx/dt = A x + B u
Linearisation = namedtuple('Linearisation', 'A B C y0 c0 u0 state')


def _equilibrium_coil_state(model, y0):
    def accel(c):
        s = [y0, 0.0] + [0.0] * (len(model.state_names) - 2)
        s[2] = c
        return model.derivatives(s, 0.0, 0.0, 0.0)[1]
    hi = 1e-3
    while accel(hi) > 0.0:      # the lower coil pulls down: grow until it beats the spring
        hi *= 2.0
        if hi > 1e6:
            raise ValueError(f'{model.name}: no coil state holds y = {y0}')
    return brentq(accel, 0.0, hi, xtol=1e-15, rtol=1e-14)


def linearise_at_contact(model, y0=None):
    """Linearise ``model`` (lower coil, upper coil off) at its equilibrium at ``y0``.

    Parameters
    ----------
    model : emv_plant ActuatorModel
    y0 : float, optional
        Equilibrium position (m); default the contact point ``-y_seat``
        (seed 000 Sec. V: ``Y0 = Y_l + h``).

    Returns
    -------
    Linearisation
        ``A`` (3x3), ``B`` (3x1), ``C`` (1x3, position), the equilibrium
        position ``y0``, coil state ``c0`` and voltage ``u0`` (V), and the
        full equilibrium model state.
    """
    y0 = -model.y_seat if y0 is None else float(y0)
    c0 = _equilibrium_coil_state(model, y0)
    state = [y0, 0.0] + [0.0] * (len(model.state_names) - 2)
    state[2] = c0
    # the voltage that keeps the coil state steady: d(coil)/dt = 0 at u0
    d0 = model.derivatives(state, 0.0, 0.0, 0.0)[2]
    d1 = model.derivatives(state, 1.0, 0.0, 0.0)[2]
    u0 = -d0 / (d1 - d0)
    steps = (1e-9, 1e-6, max(abs(c0), 1e-3) * 1e-6)

    def f(x, u):
        s = list(state)
        s[0], s[1], s[2] = y0 + x[0], x[1], c0 + x[2]
        return model.derivatives(s, u0 + u, 0.0, 0.0)[:3]
    a = np.zeros((3, 3))
    for j, h in enumerate(steps):
        e = np.zeros(3)
        e[j] = h
        a[:, j] = (np.array(f(e, 0.0)) - np.array(f(-e, 0.0))) / (2.0 * h)
    b = ((np.array(f(np.zeros(3), 1.0)) - np.array(f(np.zeros(3), -1.0))) / 2.0).reshape(3, 1)
    c = np.array([[1.0, 0.0, 0.0]])
    return Linearisation(a, b, c, y0, c0, u0, state)
