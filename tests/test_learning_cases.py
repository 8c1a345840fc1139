"""Issue 4's three learning cases through the node graph (plant, controller,
supervisor in one process, lock-step, default plant), 100 cycles each, with
the project's best ILC settings (``emv_bringup.learning_cases``, which also
writes the tables and plots of both settings into docs/cases/).

The targets are the issue's; where the project does not reach one the test is
a strict xfail naming the reason found, so it fails loudly once it passes.
"""

import pytest

from emv_bringup.learning_cases import judge, learn

pytestmark = pytest.mark.slow


@pytest.mark.xfail(strict=True, reason='settles at 0.051-0.056 m/s, 4.16 ms: the LQR landing '
                   'map is fractured (land / turn back / creep within 0.2 V of preset), so the '
                   'learner backs off to the softest input seen before reaching 0.05 m/s')
def test_case1_no_gas_no_noise(ros_context):
    met, text = judge('case1', learn(ros_context, 'case1'))
    assert met, text


@pytest.mark.parametrize('case', ['case2+', 'case2-'])
@pytest.mark.xfail(strict=True, reason='+: opening events stay in late landings (7.5-8 ms) '
                   'that the learner does not learn from, 38/80 soft; -: misses and hard landings')
def test_case2_gas_force_ramp(ros_context, case):
    met, text = judge(case, learn(ros_context, case))
    assert met, text


@pytest.mark.xfail(strict=True, reason='seed 000 position noise (sigma ~0.1 mm) through the '
                   'LQR observer (poles 4x the closed loop) puts ~20 V of noise on the coil: '
                   'the armature is not held after contact and drifts off the seat')
def test_case3_sensor_noise(ros_context):
    met, text = judge('case3', learn(ros_context, 'case3'))
    assert met, text
