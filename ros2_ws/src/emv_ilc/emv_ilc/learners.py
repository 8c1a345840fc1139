"""One ILC learner per valve direction, built for the active inner loop.

Bridges the supervisor (event records in wire coordinates) and
:class:`emv_ilc.learning.ILCLearner` (opening-direction coordinates): a
closing event is mirrored (y -> -y) on the way in and its reference on the
way out, exactly as :class:`emv_controller.base.Mirrored` does for the cores.

Settings:

* ``paper``: seed 000 Sec. VI as printed: Eq. (9) desired trajectory, the
  linear flux response p_phi, T_r = (L_f + dL_f / 2) / R (hoffmann models).
* ``best`` (default): the event's energy (the preset level) from each
  outcome, :class:`EnergyLearner` (:mod:`emv_ilc.energy`): the fractured
  region near soft landing is bracketed, a late landing or a miss is
  learned from, and under noise the correction averages.
* ``svd``: seed 000's SVD learning with p_phi "determined by simulation"
  (Eq. (21)) at the first cycle's operating point on the nonlinear model, and
  a cubic landing plan at -0.03 m/s (:class:`emv_ilc.learning.HermitePlanner`)
  instead of Eq. (9), which from Y_fb = -3.70 mm cannot land in 4 ms below
  0.057 m/s.
"""

import copy
import math

import numpy as np

from emv_common.schema import EVENT_RECORD
from emv_controller.base import Feedforward, hold_flux
from emv_controller.closed_loop import simulate_event
from emv_controller.registry import make_controller
from emv_ilc.energy import EnergyLoop, calibrate, outcome
from emv_ilc.learning import CycleData, HermitePlanner, ILCLearner, Lifting
from emv_ilc.lifted import (averaged_time_constant, flux_impulse, paper_time_constant,
                            simulated_flux_response)
from emv_plant.models import make_model

__all__ = ['DirectionLearner', 'EnergyLearner', 'SETTINGS', 'make_learners', 'release_boost',
           'series_from_switch']

SETTINGS = ('best', 'paper', 'svd')
# events simulated to calibrate the energy loop: length (a miss's, 20 ms) and
# noisy events for the scatter near the boundary
CALIBRATION_SAMPLES, CALIBRATION_SEEDS = 200, 6
H, S = EVENT_RECORD.header, EVENT_RECORD.samples
# lifted window: N samples from the switch, M - N preset samples before it
N_OUT, N_IN = 20, 50


class DirectionLearner:
    """The supervisor's learner for one direction (``event`` -1 open, +1 close)."""

    def __init__(self, learner, event, sample_time):
        self.learner = learner
        self.mirror = -event            # wire -> opening coordinates
        self.sample_time = sample_time

    def feedforward(self):
        """``(u_pre, y_r)`` in wire coordinates for the next event."""
        u_pre, y_r = self.learner.feedforward()
        return list(u_pre), [self.mirror * y for y in y_r]

    def state(self):
        """What the direction learned, JSON-ready."""
        return self.learner.state()

    def restore(self, state):
        """Continue from :meth:`state` (raises ValueError if it does not fit)."""
        self.learner.restore(state)

    def update(self, header, rows, metrics):
        """Learn from one event record and its metrics; return the learner's info."""
        m, k_fb = self.mirror, int(header[H.i_switch_index])
        y, y_r = series_from_switch(rows, k_fb) if k_fb >= 0 else ([], [])
        v_c, t_c = metrics['contact_velocity'], metrics.get('contact_time')
        k_c = None if t_c is None else math.ceil(t_c / self.sample_time - 1e-9)
        cycle = CycleData([m * v for v in y], k_fb if k_fb >= 0 else None,
                          m * header[H.i_y_fb], m * header[H.i_v_fb],
                          None if v_c is None else m * v_c, bool(metrics['landed']),
                          [m * v for v in y_r], k_c)
        _, info = self.learner.update(cycle)
        return {k: v for k, v in info.items() if isinstance(v, (int, float, str, bool))}


def series_from_switch(rows, k_fb):
    """Position and reference at every sample from ``k_fb`` on.  A real-time
    loop's skipped slots leave samples out of a record: they are interpolated
    over k, so sample j of the series is always j samples after the switch."""
    after = [r for r in rows if r[S.i_k] >= k_fb]
    ks = [r[S.i_k] for r in after]
    if not after or ks[-1] - ks[0] == len(ks) - 1:      # no gaps: the rows as they are
        return [r[S.i_y] for r in after], [r[S.i_y_r] for r in after]
    dense = np.arange(ks[0], ks[-1] + 1)
    return tuple(np.interp(dense, ks, [r[i] for r in after]).tolist()
                 for i in (S.i_y, S.i_y_r))


class EnergyLearner:
    """The supervisor's ``best`` learner for one direction: a constant preset
    at :class:`~emv_ilc.energy.EnergyLoop`'s level after the fixed ``boost``
    samples (V each; see :func:`release_boost`), the controller's own
    reference (the preset is the same in both directions' coordinates)."""

    def __init__(self, loop, late, boost=()):
        self.loop = loop
        self.late = float(late)
        self.boost = tuple(float(u) for u in boost)
        self._level = loop.level
        self.cycle = 0           # events learned from

    def feedforward(self):
        """``(u_pre, y_r)`` for the next event."""
        return [*self.boost, self._level], []

    def state(self):
        """What the direction learned, JSON-ready (``u_pre``, ``y_r``: the next
        feedforward, as the SVD learner's state has it)."""
        return dict(self.loop.state(), level=self._level, cycle=self.cycle,
                    u_pre=self.feedforward()[0], y_r=[])

    def restore(self, state):
        """Continue from :meth:`state`."""
        self.loop.restore(state)
        self._level, self.cycle = float(state['level']), int(state['cycle'])

    def update(self, header, rows, metrics):
        """Learn from one event's record and metrics; return the loop's info."""
        self.cycle += 1
        info = self.loop.update(self._level, outcome(metrics, self.late))
        self._level = self.loop.level
        return info


def release_boost(run, supply, late, longest):
    """Samples at the full ``supply`` that open the preset after a release
    from the held seat: the longest boost, of at most ``longest``, after
    which a preset level of 0 V still lands late (bisected over whole
    samples; ``run(u_pre)`` returns ``(v, travel)`` as in
    :func:`~emv_ilc.energy.calibrate`).

    Why: emptying the holding coil drags the armature back while it leaves
    the seat, and the catching coil must put that energy back.  At a constant
    level it can do so only with flux it still carries on the approach; on
    ``posflux`` / ``peterson2006`` the on-time boundary then lands at
    0.38 m/s.  A boost while the holding coil empties puts the energy in at
    mid-stroke, where its flux decays again (time constant k_a / (r (k_b +
    gap)), 0.6 ms at the wide gap) before the approach, and the level above
    the boundary sets the approach as it does from zero flux.  There the
    boost is 11 samples (1.1 ms at 10 kHz); its boundary, 6.15 V, lands at
    0.011 m/s in 4.39 ms.  The longest such boost leaves the level the least
    flux on the approach, which the feedback's switch then brings up.
    """
    def on_time(n):
        v, travel = run((supply,) * n + (0.0,))
        return v is not None and travel is not None and travel <= late
    lo, hi = 0, longest
    if on_time(lo):
        return 0
    if not on_time(hi):
        return hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if on_time(mid) else (mid, hi)
    return lo


def _energy_learner(core, model, sample_time, supply, params):
    def event(u_pre, seed=None):
        r = simulate_event(core, model, sample_time=sample_time, held=True, settle=3,
                           feedforward=Feedforward(tuple(u_pre), ()), samples=CALIBRATION_SAMPLES,
                           noise=seed is not None, seed=seed or 0)
        return (None if r.contact is None else abs(r.contact.v)), r.travel_time

    def calibrated(boost):
        return calibrate(lambda level, seed: event(boost + (level,), seed), supply,
                         params['travel_limit'], seeds=CALIBRATION_SEEDS)
    boost = ()
    cal = calibrated(boost)
    if cal.v_star > 2.0 * params['v_target']:     # no soft on-time landing at a constant level
        n = release_boost(event, supply, params['travel_limit'],
                          math.ceil(hold_flux(model) / (supply * sample_time)))
        if n:
            boosted = calibrated((supply,) * n)
            if boosted.v_star < cal.v_star:
                boost, cal = (supply,) * n, boosted
    # late: a stall, not a gas force's slower flight (+20 N: +0.2 ms on hoffmann2003)
    return EnergyLearner(EnergyLoop(cal, params['v_target'], supply),
                         cal.travel + params['late_slack'], boost)


def _check_design(core):
    # seed 000's law learns a preset voltage sequence around the inner loop's
    # equilibrium voltage and the reference of its linear closed loop; the
    # energy loop a constant preset of such a loop (the others' presets are
    # placed pulses or the release sequence)
    if not (hasattr(core, 'u_eq') and hasattr(core, 'closed_loop')):
        raise ValueError(f"controller '{core.name}' has no ILC design: seed 000's learning "
                         "needs an inner loop with a linear closed loop and an equilibrium "
                         "preset voltage (lqr, posflux); run it with ilc:=false "
                         "(run_testbench.sh --no-ilc)")


def _learner(core, model, sample_time, supply, settings):
    # learning starts from the inner loop's own preset (seed 000: U^0)
    u_pre = float(getattr(core, 'preset_voltage', core.u_eq))
    closed = core.closed_loop()
    # seed 000's printed T_r where it applies, the averaged reluctance elsewhere
    if model.name.startswith('hoffmann'):
        tau, gain = paper_time_constant(model), 1.0
    else:
        tau, gain = averaged_time_constant(model)
    if settings == 'paper':
        return ILCLearner(closed, sample_time, N_OUT, N_IN, tau, y_seat=model.y_seat,
                          u_eq=core.u_eq, supply=supply, lifting=Lifting(flux_gain=gain),
                          u_pre=u_pre)

    def run(u_pre, y_r):
        r = simulate_event(core, model, sample_time=sample_time,
                           feedforward=Feedforward(u_pre, y_r), samples=90)
        k = core.switch_index
        k_c = None if r.contact is None else math.ceil(r.contact.t / sample_time - 1e-9)
        return [row['y'] for row in r.trace[k:]], k, k_c
    p_phi = simulated_flux_response(run, flux_impulse(tau, sample_time, N_IN - N_OUT, gain),
                                    N_OUT, model.y_seat, [u_pre])
    return ILCLearner(closed, sample_time, N_OUT, N_IN, tau, y_seat=model.y_seat,
                      u_eq=core.u_eq, supply=supply, u_pre=u_pre,
                      lifting=Lifting(flux_gain=gain, p_phi=p_phi),
                      planner=HermitePlanner(model.y_seat))


def make_learners(params, supply):
    """``{-1: DirectionLearner or None, +1: ...}`` from the supervisor's parameters."""
    model = make_model(params['model'])
    core = make_controller(params['controller'], model, params['sample_time'], supply,
                           params['estimator'])
    _check_design(core)
    if params['ilc_settings'] == 'best':
        learner = _energy_learner(core, model, params['sample_time'], supply, params)
    else:
        learner = DirectionLearner(
            _learner(core, model, params['sample_time'], supply, params['ilc_settings']),
            -1, params['sample_time'])
    out = {}
    for event, name in ((-1, 'open'), (1, 'close')):
        if params['learn'] in ('both', name):   # directions mirror: one design, two copies
            out[event] = copy.deepcopy(learner)
            if isinstance(learner, DirectionLearner):
                out[event].mirror = -event
    return out
