"""The driver's safety layer, independent of what the controller sends
(pure Python, no ROS).

Safe state: both PWM channels at duty 0 and disabled (outputs at their
inactive level, the bridge switches open: the coil current decays through
the freewheeling diodes), direction lines inactive.  Conditions:

========================  =========================================  ==========
trip                      condition                                  clears
========================  =========================================  ==========
``voltage_limit``         a command beyond +/- ``voltage_limit``:    (a limit)
                          clipped to it, the coils stay on
``current_limit``         a measured coil current beyond             restart
                          +/- ``current_limit``
``emergency_stop``        ``true`` on the emergency-stop topic       restart
``exception``             any error inside the driver                restart
``watchdog``              no valid command for ``watchdog_timeout``  next valid
                          (armed by the first valid command)         command
``undervoltage``          measured supply below ``supply_min``       supply back
``guard_lost``            the guard's heartbeat pipe is closed or    restart
                          full (:mod:`emv_plant.heartbeat`)
========================  =========================================  ==========

Latched trips hold the safe state until the driver restarts (no reset
topic: a stuck publisher could not re-arm the coils).  Every trip is logged
once, with one line naming what, the value and the limit; a voltage-limit
episode (consecutive clipped commands) is one trip.
"""

from collections import Counter

__all__ = ['LATCHING', 'Safety', 'attempt']

LATCHING = ('current_limit', 'emergency_stop', 'exception', 'guard_lost')


def attempt(steps):
    """Call every one of ``steps`` even if some fail (switching off: the other
    coil must still go off); return the failures as ``'Type: message'``."""
    errors = []
    for step in steps:
        try:
            step()
        except Exception as err:
            errors.append(f'{type(err).__name__}: {err}')
    return errors


class Safety:
    """Limits, watchdog and trip bookkeeping.

    Parameters
    ----------
    voltage_limit, current_limit : float
        Hard limits (V, A) on the command and on each measured coil current.
    watchdog_timeout : float
        Seconds without a valid command before the coils go safe.
    supply_min : float
        Measured supply (V) below which the coils stay off.
    log : callable
        ``log(line)`` for each trip (the node passes its error logger).
    """

    def __init__(self, voltage_limit, current_limit, watchdog_timeout, supply_min, log=print):
        self.voltage_limit = float(voltage_limit)
        self.current_limit = float(current_limit)
        self.watchdog_timeout = float(watchdog_timeout)
        self.supply_min = float(supply_min)
        self.log = log
        #: trips per kind
        self.trips = Counter()
        #: kind of the latched trip ('' while none)
        self.latched = ''
        #: non-latching conditions holding the coils off now
        self.holding = set()
        self.last_command = None
        self._limiting = False

    @property
    def safe(self):
        """True while the coils must be off."""
        return bool(self.latched or self.holding)

    def trip(self, kind, text):
        """Count and log a trip of ``kind``; latch it if it latches."""
        self.trips[kind] += 1
        if kind in LATCHING:
            self.latched = self.latched or kind
            action = 'coils off (PWM disabled), latched until driver_node restarts'
        elif kind == 'voltage_limit':
            action = 'clipped to the limit'
        else:
            self.holding.add(kind)
            action = 'coils off (PWM disabled) until it clears'
        self.log(f'SAFETY TRIP {kind}: {text}; {action}')

    def _clear(self, kind, text):
        if kind in self.holding:
            self.holding.discard(kind)
            self.log(f'safety: {kind} cleared ({text})')

    def limit(self, u_l, u_u):
        """``(u_l, u_u)`` clipped to +/- ``voltage_limit`` (one trip per episode)."""
        lim = self.voltage_limit
        over = abs(u_l) > lim or abs(u_u) > lim
        if over and not self._limiting:
            self.trip('voltage_limit', f'command u_l = {u_l:.4g} V, u_u = {u_u:.4g} V beyond '
                      f'+/-{lim:.4g} V')
        self._limiting = over
        return max(-lim, min(lim, u_l)), max(-lim, min(lim, u_u))

    def command(self, now):
        """A valid command arrived at ``now`` (s, monotonic): feed the watchdog."""
        self.last_command = now
        self._clear('watchdog', 'valid command received')

    def check(self, now, i_l, i_u, supply):
        """Check one sample's measured currents (A) and supply (V) at ``now``."""
        lim = self.current_limit
        for name, i in (('i_l', i_l), ('i_u', i_u)):
            if not abs(i) <= lim and not self.latched:   # NaN trips too
                self.trip('current_limit', f'measured {name} = {i:.4g} A beyond +/-{lim:.4g} A')
        if not supply >= self.supply_min:
            if 'undervoltage' not in self.holding:
                self.trip('undervoltage', f'measured supply {supply:.4g} V below '
                          f'{self.supply_min:.4g} V')
        else:
            self._clear('undervoltage', f'supply {supply:.4g} V')
        if (self.last_command is not None and 'watchdog' not in self.holding
                and now - self.last_command > self.watchdog_timeout):
            self.trip('watchdog', f'no valid command for {now - self.last_command:.4g} s '
                      f'(timeout {self.watchdog_timeout:.4g} s)')
