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


def test_case4_noise_and_gas_force_ramp():
    _judge('case4')


def test_case5_posflux_peterson2006():
    _judge('case5')


_POSFLUX_MISSED = ('the release boost and the level are calibrated on the design model and only '
                   'the level is learned: on a plant unlike it, landings at the learned '
                   'boundary are not soft (rig: median 0.097 / 0.092 m/s at 4.7 ms); a hold '
                   'measures the coil resistance to 0.5 % only, and the correction\'s wander '
                   'makes the bracket oscillate (hot, cold, warm-up: 25-89 % soft); the '
                   'inductance and stiffness spread pulls touches off (misses)')
_MISSED = {
    'rig-lqr': 'the heavier, doubly damped armature lands below 0.1 m/s only after more '
               'than 4.5 ms at a constant preset (105 V: 0.061 m/s in 5.2 ms; 108 V: 0.14 '
               'm/s in 4.7 ms; 115 V: 0.33 m/s in 4.4 ms): no misses, every landing at '
               '0.18 m/s in 4.63 ms',
    'magnetic-lqr': 'the stiffer spring (x1.05) needs more force on the seat than the '
                    "design's equilibrium flux gives: touches are pulled off (stiffness "
                    'alone: 153 misses, all caught; inductance x1.02 alone: 68/80 soft)',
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
