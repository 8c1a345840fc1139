"""A command that acts a sample late (the driver's PWM takes a new duty at its
next period): lqr's estimator is driven by the voltage the coils get and the
feedback acts on its prediction for the sample the command starts in."""

from collections import deque

import pytest

from emv_controller.closed_loop import run_events
from emv_controller.estimators import make_estimator
from emv_controller.inner_loop import PARAMETERS, InnerLoop
from emv_controller.registry import make_controller
from emv_controller.valve_event import ValveEventRunner
from emv_common.parameters import check_specs
from emv_plant.driver_parameters import PARAMETERS as DRIVER
from emv_plant.parameters import check
from emv_plant.plant import Plant
from test_controller_kernels import VOLTS, _cycles

T = 1.0e-4
# a constant preset just above lqr's landing boundary on hoffmann2003 (77.96 V)
PRESET = 78.2


def _defaults(specs):
    return {s.name: s.default for s in specs}


def _events(plant_delay, core_delay, events=6, seen_late=0, core_seen_late=0):
    """(landed, |v_c|) per event of lqr + EKF on a plant whose coils get each
    command ``plant_delay`` samples late and whose readings reach the loop
    ``seen_late`` samples late (the core told ``core_delay`` and
    ``core_seen_late``)."""
    plant = Plant(check({'model': 'hoffmann2003', 'sample_time': T}))
    core = make_controller('lqr', plant.model, T, plant.model.default_supply, 'ekf',
                           command_delay=core_delay, measurement_delay=core_seen_late)
    runner = ValveEventRunner(core, 1, 200, 20)
    for event in (-1, 1):
        runner.set_feedforward(event, [PRESET], [])
    held = deque([(0.0, 0.0)] * plant_delay)      # the plant starts at rest, unpowered
    seen = deque(maxlen=seen_late + 1)

    def control(n, m):
        seen.append(m)
        u, record = runner.step(n, *seen[0][1:])     # the oldest reading still held
        held.append(u)
        return held.popleft(), record
    return run_events(plant, runner, events, control)


def test_predicting_over_the_delay_lands_every_event_softly():
    predicted = _events(1, 1)
    # soft landing (< 0.1 m/s, the issue's bound) in every event, as without the
    # delay from the second event on (the first starts from the plant's rest)
    assert all(landed and v < 0.1 for landed, v in predicted), predicted
    assert all(landed and v < 0.1 for landed, v in _events(0, 0)[1:])


def test_a_reading_a_sample_old_is_corrected_where_it_was_taken():
    """The fake device's ADC shows the state of the sample before the read: on
    top of the command's delay the loop not told of it lands no event softly;
    told it, every event lands softly."""
    told = _events(1, 1, seen_late=1, core_seen_late=1)
    assert all(landed and v < 0.1 for landed, v in told), told
    assert not any(landed and v < 0.1 for landed, v in _events(1, 1, seen_late=1))


@pytest.mark.parametrize('name', ('command_delay', 'measurement_delay'))
def test_the_delay_needs_an_estimator_and_one_sample(name):
    m = Plant(check({'model': 'hoffmann2003', 'sample_time': T})).model
    with pytest.raises(ValueError, match='needs an estimator'):
        make_controller('lqr', m, T, m.default_supply, 'luenberger', **{name: 1})
    with pytest.raises(ValueError, match='0 or 1'):
        make_controller('lqr', m, T, m.default_supply, 'ekf', **{name: 2})
    spec = next(s for s in DRIVER if s.name == name)
    # a PWM takes a duty at its next period; an on-demand ADC conversion is fresh
    assert spec.default == (name == 'command_delay')
    assert spec.test(0) and spec.test(1) and not spec.test(2) and not spec.test(0.5)


@pytest.mark.parametrize('controller, estimator, delay', (
    ('lqr', 'auto', 1), ('lqr', 'luenberger', 0), ('posflux', 'auto', 0)))
def test_the_inner_loop_gives_the_delay_to_cores_that_predict_over_it(controller, estimator,
                                                                      delay):
    p = check_specs(PARAMETERS, dict(_defaults(PARAMETERS), controller=controller,
                                     estimator=estimator, model='hoffmann2003'
                                     if controller == 'lqr' else 'peterson2006'))
    loop = InnerLoop(p, lambda level, text: None, command_delay=1, measurement_delay=1)
    assert loop.command_delay == loop.measurement_delay == delay
    assert getattr(loop.runner.core, 'command_delay', 0) == delay
    assert getattr(loop.runner.core, 'measurement_delay', 0) == delay


@pytest.mark.parametrize('seen_late', (0, 1))
def test_compiled_core_with_the_delay_equals_the_reference(seen_late):
    m = Plant(check({'model': 'hoffmann2003', 'sample_time': T})).model
    ref, cmp = (make_controller('lqr', m, T, m.default_supply, 'ekf', command_delay=1,
                                measurement_delay=seen_late, **options)
                for options in ({}, {'compiled': True}))
    records = 0
    for u_ref, u_cmp, ph_ref, ph_cmp, rec, _ in _cycles(m, ref, cmp, seed=1, cycles=1):
        assert u_cmp == pytest.approx(u_ref, rel=0.0, abs=VOLTS) and ph_cmp == ph_ref
        records += rec is not None
    assert records == 2


@pytest.mark.parametrize('estimator', ('ekf', 'kalman'))
def test_the_predicted_state_is_the_estimators_own(estimator):
    m = Plant(check({'model': 'hoffmann2003', 'sample_time': T})).model
    e = make_estimator(estimator, m, T)
    seated = m.seated_state(1, 10.0)
    e.reset(seated)
    assert e.predicted_state()[:4] == pytest.approx(seated[:4], rel=1e-12, abs=1e-15)
    e.predict(50.0, 0.0)       # the lower coil driven: the electrical state moves
    after = e.predicted_state()
    assert after[2:4] != pytest.approx(seated[2:4], rel=1e-6, abs=1e-9)


@pytest.mark.parametrize('estimator, options', (
    ('ekf', {}), ('ekf', {'compiled': True}), ('kalman', {})))
def test_a_look_ahead_leaves_the_filter_where_it_is(estimator, options):
    """``ahead`` is ``predict`` on a copy: the filter's state, covariance and
    seat stay, and the looked-ahead state is what predicting would give."""
    m = Plant(check({'model': 'hoffmann2003', 'sample_time': T})).model
    inputs = ((50.0, 0.0), (60.0, -5.0))
    e = make_estimator(estimator, m, T, **options)
    e.reset(m.seated_state(1, 10.0))
    e.predict(0.0, -200.0)       # released: the upper coil emptied
    before = (e.predicted_state(), e.estimate.covariance, e.seat)
    looked = e.ahead(inputs)
    assert (e.predicted_state(), e.estimate.covariance, e.seat) == before
    for u in inputs:
        e.predict(*u)
    assert looked == pytest.approx(e.predicted_state(), rel=1e-12, abs=1e-15)
