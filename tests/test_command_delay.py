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


def _events(plant_delay, core_delay, events=6):
    """(landed, |v_c|) per event of lqr + EKF on a plant whose coils get each
    command ``plant_delay`` samples late."""
    plant = Plant(check({'model': 'hoffmann2003', 'sample_time': T}))
    core = make_controller('lqr', plant.model, T, plant.model.default_supply, 'ekf',
                           command_delay=core_delay)
    runner = ValveEventRunner(core, 1, 200, 20)
    for event in (-1, 1):
        runner.set_feedforward(event, [PRESET], [])
    held = deque([(0.0, core.u_hold)] * plant_delay)

    def control(n, m):
        u, record = runner.step(n, *m[1:])
        held.append(u)
        return held.popleft(), record
    return run_events(plant, runner, events, control)


def test_predicting_over_the_delay_lands_every_event_softly():
    predicted = _events(1, 1)
    # soft landing (< 0.1 m/s, the bound) in every event, as without the
    # delay from the second event on (the first starts from the plant's rest)
    assert all(landed and v < 0.1 for landed, v in predicted), predicted
    assert all(landed and v < 0.1 for landed, v in _events(0, 0)[1:])


def test_the_delay_needs_an_estimator_and_one_sample():
    m = Plant(check({'model': 'hoffmann2003', 'sample_time': T})).model
    with pytest.raises(ValueError, match='needs an estimator'):
        make_controller('lqr', m, T, m.default_supply, 'luenberger', command_delay=1)
    with pytest.raises(ValueError, match='0 or 1'):
        make_controller('lqr', m, T, m.default_supply, 'ekf', command_delay=2)
    spec = next(s for s in DRIVER if s.name == 'command_delay')
    assert spec.default == 1 and spec.test(0) and not spec.test(2) and not spec.test(0.5)


@pytest.mark.parametrize('controller, estimator, delay', (
    ('lqr', 'auto', 1), ('lqr', 'luenberger', 0), ('posflux', 'auto', 0)))
def test_the_inner_loop_gives_the_delay_to_cores_that_predict_over_it(controller, estimator,
                                                                      delay):
    p = check_specs(PARAMETERS, dict(_defaults(PARAMETERS), controller=controller,
                                     estimator=estimator, model='hoffmann2003'
                                     if controller == 'lqr' else 'peterson2006'))
    loop = InnerLoop(p, lambda level, text: None, command_delay=1)
    assert loop.command_delay == delay
    assert getattr(loop.runner.core, 'command_delay', 0) == delay


def test_compiled_core_with_the_delay_equals_the_reference():
    m = Plant(check({'model': 'hoffmann2003', 'sample_time': T})).model
    ref, cmp = (make_controller('lqr', m, T, m.default_supply, 'ekf', command_delay=1,
                                **options) for options in ({}, {'compiled': True}))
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
