"""Compiled plant samples (emv_plant.kernels) against the pure-Python Simulator.

Whole valve events, stepped by ``Simulator(..., compiled=True)`` and the
pure-Python simulator side by side with the same voltages: after every sample
``n``, ``t`` and ``seat`` are identical and every state component, and every
contact's ``t`` and ``v``, agree to a relative 1e-12 with no absolute floor
(a zero must be an exact zero).  In fact they agree to the bit: the kernels
repeat the Python arithmetic operation for operation.  No timing asserts.
"""

import math
import sys

import pytest

from emv_plant import kernels, simulator
from emv_plant.models import make_model
from emv_plant.simulator import Simulator

REL = 1e-12
#: hold voltage on the upper seat, catch voltage of either coil (V)
VOLTAGES = {'hoffmann2003': (150.0, 165.0), 'hoffmann2003_printed': (250.0, 450.0),
            'peterson2006': (2.0, 90.0), 'chung2007': (2.0, 40.0)}
#: model, its options, sample time: chung2007 at 0.05 ms (at 0.1 ms its landing
#: chatters on the seat through the stiff Radau samples, which stay Python)
EVENTS = [('hoffmann2003', {}, 1e-4), ('hoffmann2003', {}, 5e-5),
          ('hoffmann2003_printed', {}, 1e-4), ('peterson2006', {}, 1e-4),
          ('peterson2006', {}, 5e-5), ('chung2007', {}, 5e-5),
          ('chung2007', {'eddy_currents': True}, 5e-5)]
#: seated time (s) before the next phase starts
DWELL = 2e-3


def _close(a, b):
    return math.isclose(a, b, rel_tol=REL, abs_tol=0.0)


def _same_state(a, b):
    return len(a.state) == len(b.state) and all(map(_close, a.state, b.state))


class _Counted:
    """Wraps a simulator's kernel: how many samples it did (the rest were Python's)."""

    def __init__(self, kernel):
        self.kernel, self.samples = kernel, 0

    def step(self, sim, u_l, u_u):
        out = self.kernel.step(sim, u_l, u_u)
        self.samples += bool(out[0])
        return out


def _voltages(sim, phase, hold, catch, supply):
    """Phase 0: held on the upper seat; 1: the upper coil's flux driven out by
    the reverse supply, the lower coil catches; 2: the mirror image."""
    if phase == 0:
        return 0.0, hold
    if phase == 1:
        return catch, (-supply if sim.state[3] > 0.0 else 0.0)
    return (-supply if sim.state[2] > 0.0 else 0.0), catch


def run_side_by_side(model, sample_time, phases=3, max_time=0.06, **options):
    """Step a compiled and a Python simulator through the valve event, comparing
    every sample; returns (python simulator, contacts, seat history, compiled samples)."""
    hold, catch = VOLTAGES[model.name]
    sims = [Simulator(model, sample_time, initial_hold_voltage=hold, compiled=c, **options)
            for c in (True, False)]
    counted = sims[0]._kernel = _Counted(sims[0]._kernel)
    fast, ref = sims
    contacts, seats = [], [ref.seat]
    phase = dwell = 0
    while phase < phases and ref.n * sample_time < max_time:
        u = _voltages(ref, phase, hold, catch, model.default_supply)
        got, want = fast.step(*u), ref.step(*u)
        assert (fast.n, fast.t, fast.seat, fast.opening) == (ref.n, ref.t, ref.seat, ref.opening)
        assert _same_state(fast, ref), (ref.n, fast.state, ref.state)
        assert len(got) == len(want), ref.n
        for a, b in zip(got, want):
            assert a.seat == b.seat and _close(a.t, b.t) and _close(a.v, b.v), (a, b)
        assert (fast.substeps_taken, fast.stiff_samples) == (ref.substeps_taken,
                                                             ref.stiff_samples)
        contacts += want
        if ref.seat != seats[-1]:
            seats.append(ref.seat)
        dwell = dwell + 1 if ref.seat == (1, -1, 1)[phase] else 0
        if dwell * sample_time >= DWELL:
            phase, dwell = phase + 1, 0
    return ref, contacts, seats, counted.samples


@pytest.mark.parametrize('gas, restitution', [(0.0, 0.0), (5.0, 0.3)])
@pytest.mark.parametrize('name, options, sample_time', EVENTS)
def test_valve_event_equals_python(name, options, sample_time, gas, restitution):
    """Held, released (departure), flight (gas force while opening), landing
    (bounces with restitution), seated, departure, flight back, landing."""
    ref, contacts, seats, compiled = run_side_by_side(
        make_model(name, **options), sample_time, gas_force_peak=gas, restitution=restitution)
    assert seats == [1, 0, -1, 0, 1], 'the event did not go upper -> lower -> upper'
    assert {c.seat for c in contacts} == {-1, 1}
    if restitution:
        assert len(contacts) > 2
    # every sample is the kernel's, seat events included, but the stiff ones (Radau)
    assert compiled == ref.n - ref.stiff_samples


def test_saturated_chung_hold_goes_to_radau_equally():
    """A saturated coil on the seat is too stiff for the kernel: Python's Radau
    does those samples, the compiled simulator's too."""
    model = make_model('chung2007')
    sims = [Simulator(model, 1e-4, initial_hold_voltage=2.0, compiled=c) for c in (True, False)]
    for _ in range(30):
        for sim in sims:
            sim.step(0.0, 42.0)
        assert _same_state(*sims)
    assert sims[0].stiff_samples == sims[1].stiff_samples > 0


def test_run_time_changes_and_set_state_are_followed():
    """The kernel reads the simulator's fields each sample: a gas force changed
    at run time, a state set from outside (test_simulator's marginal hold)."""
    model = make_model('hoffmann2003')
    sims = [Simulator(model, 1e-4, compiled=c) for c in (True, False)]
    for k in range(200):
        for sim in sims:
            if k == 30:
                sim.gas_force_peak = 40.0
            if k == 100:
                sim.state = [-0.0039920533548515776, -0.14716543694743572,
                             0.09163046266621017, 0.0]
                sim.seat = 0
            sim.step(110.0 if k < 100 else 140.71182367952798, 0.0)
        assert _same_state(*sims) and sims[0].seat == sims[1].seat


@pytest.mark.parametrize('name, attr', [('hoffmann2003', 'resistance'), ('chung2007', 'r_c')])
def test_parameters_changed_between_samples_are_followed(name, attr):
    """Plant's resistance drift sets the model's resistance before every sample
    (for chung2007 it also moves the base stiffness rate)."""
    model = make_model(name)
    r0 = getattr(model, attr)
    sims = [Simulator(model, 1e-4, compiled=c) for c in (True, False)]
    for k in range(150):
        setattr(model, attr, r0 * (1.0 + 0.02 * k))
        for sim in sims:
            sim.step(VOLTAGES[name][1], 0.0)
        assert _same_state(*sims) and sims[0].seat == sims[1].seat


def test_unknown_model_class_is_refused():
    class Other(type(make_model('peterson2006'))):
        def derivatives(self, s, u_l, u_u, f_ext):
            return super().derivatives(s, u_l, u_u, f_ext)
    with pytest.raises(ValueError, match='no compiled kernel for Other'):
        Simulator(Other(), 1e-4, compiled=True)


def test_missing_numba_fails_only_when_compiled_is_asked_for(monkeypatch):
    monkeypatch.setitem(sys.modules, 'numba', None)
    monkeypatch.delitem(sys.modules, 'emv_plant.kernels', raising=False)
    model = make_model('hoffmann2003')
    Simulator(model, 1e-4, compiled=False).step(110.0, 0.0)
    with pytest.raises(ImportError, match='needs numba'):
        Simulator(model, 1e-4, compiled=True)


def test_the_kernels_mirrored_constants_are_the_simulators():
    """The kernel keeps its own copies of the simulator's limits and event
    tolerances (numba's cache does not notice a change in another module's
    globals): they must stay equal."""
    for name in ('_MAX_SUBSTEPS', '_RK4_STABLE', '_MAX_EVENTS', '_XTOL', '_RTOL',
                 '_MAX_HALVINGS'):
        assert getattr(kernels, name) == getattr(simulator, name), name
