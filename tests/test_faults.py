"""Faults survived (issue 8): every scenario of the fault drill, each a test.

Each runs plant, controller and supervisor (and the recorder where it
matters) as processes on this test's own ROS_DOMAIN_ID, injects its fault
and checks what the graph must do (emv_bringup.fault_drill): finish every
cycle, land after the fault, resume learning from the last good / saved
feedforward, reject every corrupt command, keep the bag complete or
recoverable.
"""

import pytest

from emv_bringup.fault_drill import SCENARIOS, run_scenario

pytestmark = pytest.mark.slow


@pytest.mark.parametrize('name', list(SCENARIOS))
def test_fault_is_survived(name, tmp_path, ros_domain):
    result = run_scenario(name, tmp_path / name, ros_domain, cycles=8)
    assert not result.problems, f'{result.scenario}: {result.problems} ({result.detail})'
