"""The valvetrain supervisor's logic, free of ROS.

Runs the engine-like schedule (events alternate open / close, ``dwell``
samples between one event's end and the next release), the gas-force
scenario of seed 000 Sec. VII (the peak grows by ``gas_force_step`` every
``gas_force_every`` openings up to ``gas_force_max``, opposing (+) or
aiding (-) the opening: with 2 N, 10 and 20 N it reaches 20 N at the 100th
opening), and one learner per direction.  A record that never arrives, arrives twice or
has the wrong shape is skipped; a learned feedforward with NaN or beyond
the supply is never released.
"""

import math

from emv_ilc.metrics import H, event_metrics, leave_time

__all__ = ['Supervisor']

OPEN, CLOSE = -1, 1


class Supervisor:
    """Schedule, gas scenario and learners of one run.

    Parameters
    ----------
    cycles : int
        Number of valve events (a cycle is one full armature travel, seed 000).
    first_event : int
        -1 (open, the valve starts closed) or +1.
    dwell_samples : int
        Samples from an event's last sample to the next release.
    learners : dict
        ``{-1: learner or None, +1: learner or None}``; a learner has
        ``feedforward() -> (u_pre, y_r)`` and ``update(header, rows, metrics) -> info``.
    """

    def __init__(self, cycles, first_event, dwell_samples, sample_time, supply_voltage,
                 learners, gas_force_step=0.0, gas_force_every=10, gas_force_sign=1.0,
                 gas_force_max=20.0):
        self.cycles = int(cycles)
        self.next_event = first_event
        self.dwell = int(dwell_samples)
        self.sample_time = float(sample_time)
        self.supply = float(supply_voltage)
        self.learners = learners
        self.gas_step = float(gas_force_step) * (1.0 if gas_force_sign >= 0 else -1.0)
        self.gas_every = int(gas_force_every)
        self.gas_max = float(gas_force_max)
        self.cycle = 0
        self.openings = 0             # opening events commanded so far
        self._gas = {}                # cycle -> the peak it ran with
        self.waiting = None           # (cycle, event) commanded, record not yet in
        self.results = []
        self.skipped = []
        self.last_n = None

    @property
    def done(self):
        """True when every cycle has a result or was skipped."""
        return self.cycle >= self.cycles and self.waiting is None

    def gas_force_peak(self):
        """Peak gas force (N, signed) for the next event: the j-th opening (from 1)
        runs at ``step * (j // every)``, at most ``gas_force_max``; a closing keeps
        the last opening's (the force acts during openings only)."""
        j = self.openings + (self.next_event == OPEN)
        peak = min(abs(self.gas_step) * (j // self.gas_every), self.gas_max)
        return math.copysign(peak, self.gas_step) if self.gas_step else 0.0

    def feedforward(self, event):
        """Checked feedforward of the next ``event``, or None for the controller's own."""
        learner = self.learners.get(event)
        if learner is None:
            return None
        u_pre, y_r = learner.feedforward()
        values = list(u_pre) + list(y_r)
        if not all(map(math.isfinite, values)) or any(abs(u) > self.supply for u in u_pre):
            raise ValueError(f'learner for event {event} produced an invalid feedforward')
        return u_pre, y_r

    def next_command(self):
        """``(cycle, event, n_start)`` of the next event, or None when done.

        The first event releases at sample 0; each further one ``dwell`` samples
        after the last sample of the previous record, so a lock-step run does
        not depend on the machine's speed.
        """
        if self.cycle >= self.cycles or self.waiting is not None:
            return None
        n_start = 0 if self.last_n is None else self.last_n + self.dwell
        cmd = (self.cycle, self.next_event, n_start)
        self._gas[self.cycle] = self.gas_force_peak()
        self.waiting = cmd[:2]
        return cmd

    def record(self, header, rows, contacts, truth):
        """Ingest an event record; return its metrics dict, or None if skipped.

        ``contacts``: ``(t, v, seat)``; ``truth``: ``(t, seat)`` in time order.
        """
        cycle, event = int(header[0]), int(header[1])
        if self.waiting != (cycle, event) or not rows:
            self.skipped.append((cycle, event, 'unexpected'))
            return None
        self.waiting = None
        self.last_n = int(rows[-1][1])
        t_leave = leave_time(truth, -event, rows[0][2])
        m = event_metrics(header, rows, self.sample_time, contacts, t_leave,
                          self._gas.pop(cycle, 0.0))
        learner = self.learners.get(event)
        if learner is not None:
            m['ilc'] = learner.update(header, rows, m)
        self.results.append(m)
        self._advance(event)
        if int(header[H.i_seat]) == self.next_event:
            # a miss caught on the seat it left: that direction again
            self.next_event = -self.next_event
        return m

    def state(self):
        """Schedule and learners after the last finished cycle, JSON-ready."""
        return {'cycle': self.cycle, 'next_event': self.next_event, 'last_n': self.last_n,
                'openings': self.openings,
                'results': len(self.results), 'skipped': [list(s) for s in self.skipped],
                'learners': {str(e): lr.state() for e, lr in self.learners.items() if lr}}

    def restore(self, state):
        """Continue a run from :meth:`state` (raises ValueError if it does not fit)."""
        learned = state['learners']
        if set(learned) != {str(e) for e, lr in self.learners.items() if lr}:
            raise ValueError(f'state has learners for events {sorted(learned)}, this run '
                             f'learns {sorted(str(e) for e, lr in self.learners.items() if lr)}')
        if int(state['next_event']) not in (OPEN, CLOSE):
            raise ValueError(f"state's next event {state['next_event']} is not -1 or +1")
        for e, lr in self.learners.items():
            if lr:
                lr.restore(learned[str(e)])
        self.cycle, self.next_event = int(state['cycle']), int(state['next_event'])
        self.openings = int(state['openings'])
        self.last_n = None if state['last_n'] is None else int(state['last_n'])
        self.skipped = [tuple(s) for s in state['skipped']]
        self.waiting = None

    def resync(self, reason, n_now):
        """The awaited cycle is lost (no record, the controller or the plant
        restarted): skip it; the next release is ``dwell`` samples after the
        plant's sample ``n_now``, or at sample 0 when the plant is new (``n_now``
        None, or 0): its first event releases at t = 0 like a run's first one,
        before a released armature (``initial_hold_voltage`` 0) falls."""
        self.skip(reason)
        self.last_n = int(n_now) if n_now else None

    def skip(self, reason):
        """The awaited record did not come: log it as skipped and go on."""
        if self.waiting is not None:
            self.skipped.append(self.waiting + (reason,))
            self._advance(self.waiting[1])
            self.waiting = None

    def _advance(self, event):
        self.cycle += 1
        self.openings += event == OPEN
        self.next_event = -event
