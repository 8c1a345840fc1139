"""The fixtures' isolation (conftest.py): a node a test leaves in this
process is gone from its ROS domain once the test ends.  (An undestroyed
node kept announcing after rclpy.try_shutdown, and a later test on the
reused domain found it.)  The two tests run in file order: the second looks
at the domain the first one held."""

import subprocess
import sys

_LEFT = {}


def test_a_test_leaves_a_node_referenced(ros_context):
    from rclpy.node import Node
    _LEFT['node'] = Node('left_behind', context=ros_context)
    _LEFT['domain'] = ros_context.get_domain_id()


def test_the_node_it_left_is_gone_from_its_domain():
    assert 'domain' in _LEFT, 'runs after test_a_test_leaves_a_node_referenced'
    code = ('import time, rclpy\nfrom rclpy.context import Context\nfrom rclpy.node import Node\n'
            f"c = Context(); rclpy.init(context=c, domain_id={_LEFT['domain']})\n"
            "n = Node('looker', context=c); time.sleep(3.0); print(n.get_node_names())")
    seen = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60).stdout
    assert 'looker' in seen and 'left_behind' not in seen, seen
