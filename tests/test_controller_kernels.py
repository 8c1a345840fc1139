"""Compiled (numba) controller cores against their pure-Python reference.

Whole valve events through the runner in both directions, with seeded
sensor noise: the reference core drives the plant, the compiled core gets
the same wire samples, and every command must match to 1e-12 V absolute
(the voltages reach 200 V: about 20 units in the last place).  The
estimator kernels are also held to the reference on recorded events, state
and covariance to 1e-12 relative, over the options the controllers' defaults
leave unexercised (substeps, augmented resistance, no flux sensor,
peterson2006).  No timing asserts (benchmarks/controller_kernels.py times).
"""

import math

import numpy as np
import pytest

pytest.importorskip('numba')

from emv_controller.base import Sample, hold_voltage  # noqa: E402
from emv_controller.estimator_replay import record_event, replay  # noqa: E402
from emv_controller.estimators import make_estimator  # noqa: E402
from emv_controller.registry import make_controller  # noqa: E402
from emv_controller.valve_event import ValveEventRunner  # noqa: E402
from emv_plant.models import make_model  # noqa: E402
from emv_plant.sensors import Sensors  # noqa: E402
from emv_plant.simulator import Simulator  # noqa: E402

T = 1.0e-4
#: (controller, model, estimator) with compiled kernels
CASES = (('lqr', 'hoffmann2003', 'ekf'), ('posflux', 'peterson2006', 'luenberger'))
VOLTS = 1.0e-12


@pytest.fixture(scope='module')
def cores():
    """name -> (model, reference core, compiled core)."""
    out = {}
    for controller, model_name, estimator in CASES:
        m = make_model(model_name)
        out[controller] = (m, make_controller(controller, m, T, m.default_supply, estimator),
                           make_controller(controller, m, T, m.default_supply, estimator,
                                           compiled=True))
    return out


def _cycles(model, reference, compiled, seed, cycles=2):
    """Alternating open / close events from the closed seat; yields per sample
    the reference's and the compiled runner's voltages and core phases."""
    sim = Simulator(model, T, 'closed', initial_hold_voltage=hold_voltage(model))
    sensors = Sensors(model, noise=True, seed=seed)
    runners = [ValveEventRunner(core, 1) for core in (reference, compiled)]
    n = events = 0
    while events < 2 * cycles:
        if not runners[0].busy:
            for r in runners:
                r.command(events // 2, -r.last_event, n)
        reading = sensors.read(sim.state)
        (u_ref, rec), (u_cmp, rec_cmp) = (r.step(n, sim.t, *reading) for r in runners)
        yield u_ref, u_cmp, reference.phase, compiled.phase, rec, rec_cmp
        if rec is not None:
            events += 1
        sim.step(*u_ref)
        n += 1


@pytest.mark.parametrize('seed', (1, 2))
@pytest.mark.parametrize('controller', [c[0] for c in CASES])
def test_compiled_core_commands_equal_the_reference(cores, controller, seed):
    model, reference, compiled = cores[controller]
    samples = 0
    records = []
    for u_ref, u_cmp, ph_ref, ph_cmp, rec, rec_cmp in _cycles(model, reference, compiled, seed):
        assert u_cmp == pytest.approx(u_ref, rel=0.0, abs=VOLTS)
        assert ph_cmp == ph_ref
        assert (rec is None) == (rec_cmp is None)
        if rec is not None:
            records.append(rec)
            assert (rec_cmp.landed, rec_cmp.switch_index) == (rec.landed, rec.switch_index)
        samples += 1
    # whole events in both directions, landed (not a miss caught by recovery)
    assert [r.event for r in records] == [-1, 1, -1, 1]
    assert all(r.landed for r in records) and samples > 200


def _outcome(core, sample):
    try:
        return core.update(sample)
    except (ArithmeticError, ValueError) as e:
        return type(e)


@pytest.mark.parametrize('phase', ('preset', 'feedback'))
@pytest.mark.parametrize('bad', ('y', 'all'))
@pytest.mark.parametrize('controller', [c[0] for c in CASES])
def test_a_nan_sample_behaves_as_in_the_reference(cores, controller, bad, phase):
    """A NaN position (or every reading NaN) in the 3rd sample of a phase: the
    same voltages after it while the cores keep going (the EKF skips NaN
    readings; posflux's preset ignores its estimate), or the same exception
    (posflux in feedback: FloatingPointError, a non-finite voltage)."""
    model, reference, compiled = cores[controller]
    sim = Simulator(model, T)
    sensors = Sensors(model, noise=True, seed=3)
    for core in (reference, compiled):
        core.start(None)
    in_phase = 0
    for k in range(80):
        y, i_l, i_u, phi_l, phi_u = sensors.read(sim.state)
        in_phase += reference.phase == phase
        if in_phase == 3:
            y = math.nan
            if bad == 'all':
                i_l = i_u = phi_l = phi_u = math.nan
        s = Sample(k, sim.t, y, i_l, i_u, phi_l, phi_u)
        got, want = _outcome(compiled, s), _outcome(reference, s)
        if isinstance(want, type):
            assert got is want
            return
        assert got == pytest.approx(want, rel=0.0, abs=VOLTS)
        sim.step(*want)
    assert in_phase >= 3


def _close(got, want, rtol=1.0e-12):
    """Entries equal to ``rtol`` relative, or ``rtol`` of the array's largest entry."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    np.testing.assert_allclose(got, want, rtol=rtol, atol=rtol * np.nanmax(np.abs(want)))


@pytest.mark.parametrize('model_name, controller, options, direction', (
    ('hoffmann2003', 'lqr', {'rate_step': 0.02}, 'open'),   # 8 substeps a sample (default 1)
    ('hoffmann2003', 'lqr', {'augment': ('force', 'resistance'), 'flux': 'none'}, 'close'),
    ('peterson2006', 'posflux', {'flux': 'reconstructed'}, 'open'),
))
def test_ekf_kernels_equal_the_reference(model_name, controller, options, direction):
    """Replayed noisy events: every estimate (state, covariance, seat) equal."""
    m = make_model(model_name)
    options = dict(options)
    flux = options.pop('flux', 'measured')
    core = make_controller(controller, m, T, m.default_supply, 'auto')
    run = record_event(core, m, direction=direction, samples=150, settle=40, noise=True, seed=5,
                       flux=flux)
    sensors = Sensors(m, flux=flux)
    ref = make_estimator('ekf', m, T, sensors, **options)
    compiled = make_estimator('ekf', m, T, sensors, compiled=True, **options)
    (want, _), (got, _) = replay(ref, run), replay(compiled, run)
    assert len(got) == len(want) == len(run.samples)
    assert [e.seat for e in got] == [e.seat for e in want]
    assert {e.seat for e in want} == {1, 0, -1}      # released, in flight, landed
    _close([e.state for e in got], [e.state for e in want])
    _close([e.covariance for e in got], [e.covariance for e in want])
    assert all(type(v) is float for v in got[-1].state)


def test_compiled_needs_a_model_and_estimator_with_kernels():
    chung = make_model('chung2007')
    with pytest.raises(ValueError, match='no compiled kernels'):
        make_estimator('ekf', chung, T, compiled=True)
    with pytest.raises(ValueError, match='no compiled kernels'):
        make_controller('posflux', chung, T, chung.default_supply, compiled=True)
    m = make_model('hoffmann2003')
    for estimator in ('luenberger', 'kalman'):
        with pytest.raises(ValueError, match='ekf estimator only'):
            make_controller('lqr', m, T, m.default_supply, estimator, compiled=True)
