"""The soft-landing cases (``emv_bringup.learning_cases``), 200 cycles each, with the
project's best ILC settings.

They run through :func:`emv_bringup.run.run`, the node graph's loop without
DDS (``tests/test_run.py`` shows it equal to the nodes, event by event);
``scripts/learning_cases.sh`` runs the same configurations through the nodes
for docs/cases/.  The targets are the issue's, per direction over learning
iterations 21-100; where the project does not reach one the test is a strict
xfail naming the reason found, so it fails loudly once it passes.
"""

import pytest

from emv_bringup.learning_cases import config, judge
from emv_bringup.run import run

pytestmark = pytest.mark.slow


def _judge(case):
    met, text = judge(case, run(config(case)))
    assert met, text


@pytest.mark.parametrize('case', ['case1', 'case3'])
def test_soft_without_gas(case):
    _judge(case)


@pytest.mark.parametrize('case', ['case2+', 'case2-'])
def test_gas_force_ramp(case):
    _judge(case)


@pytest.mark.xfail(strict=True, reason='under noise the in-flight force estimate scatters by '
                   'about 4 N from event to event, more than a 2 N step moves it (1.6 N), so '
                   'the step feedforward stays off and the first opening after a step lands '
                   'late; between 4 and 6 N and above 16 N the landing map has creeps of '
                   '4.6-6.5 ms between the late and the on-time branch (63/80 openings soft)')
def test_case4_noise_and_gas_force_ramp():
    _judge('case4')


def test_case5_posflux_peterson2006():
    _judge('case5')


_POSFLUX_MISSED = ('the release boost and the level are calibrated on the design model and only '
                   'the level is learned: on a plant unlike it, landings at the learned '
                   'boundary are not soft (rig: median 0.097 / 0.098 m/s at 4.7 ms) or the '
                   'fractured map makes the bracket oscillate (hot, cold, warm-up: 20-68 % '
                   'soft); the inductance and stiffness spread pulls touches off (misses)')
_MISSED = {
    'rig-lqr': 'the heavier, doubly damped armature needs about 108 V and lands only late or '
               'hard; the first event (design level) falls short and its return swing ends '
               'about 0.8 mm short of the seat, beyond the 0.75 mm a 200 V coil can hold: '
               'the miss is not caught and every later event starts in mid-stroke',
    'cold-lqr': 'a cold coil (resistance x0.95): the landings are harder (median 0.073-'
                '0.075 m/s against 0.039), 79-86 % soft; the EKF has no resistance state in '
                'the loop',
    'magnetic-lqr': 'the stiffer spring (x1.05) needs more force on the seat than the '
                    "design's equilibrium flux gives: touches are pulled off (stiffness "
                    'alone: 153 misses, all caught; inductance x1.02 alone: 68/80 soft)',
    'warmup-lqr': 'the resistance drifts 10 % over the run: about 60 % soft',
}


@pytest.mark.parametrize('case', [f'{d}-{c}' for c in ('lqr', 'posflux')
                                  for d in ('rig', 'hot', 'cold', 'magnetic', 'warmup')])
def test_plant_deviations_under_noise(case, request):
    """The plant is not the design model (mass, damping, coil resistance,
    inductance, a warming coil); controllers and learners know only the design."""
    if case.endswith('posflux'):
        request.applymarker(pytest.mark.xfail(strict=True, reason=_POSFLUX_MISSED))
    elif case in _MISSED:
        request.applymarker(pytest.mark.xfail(strict=True, reason=_MISSED[case]))
    _judge(case)
