"""open_loop_node: answers every measurement with constant coil voltages.

The smallest client of CONTRACT.md: for each new sample n on
/emv/measurement it publishes /emv/voltage_command (n, u_l, u_u) once
(a re-published sample is not answered twice).  Useful to drive the plant
without a controller, e.g. a free flight or a pull onto a seat, and as the
echo controller of the plant benchmark.  Stops after ``samples`` commands
(0 = never).
"""

import math
import sys

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from emv_common import wire
from emv_common.node_tools import run_node
from emv_common.schema import MEASUREMENT, VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS

__all__ = ['OpenLoopNode', 'main']


class OpenLoopNode(Node):
    """Constant-voltage lock-step client of the plant."""

    def __init__(self, **node_kwargs):
        super().__init__('open_loop_node', **node_kwargs)
        desc = ParameterDescriptor(dynamic_typing=True)
        self.u = (float(self.declare_parameter('u_l', 0.0, desc).value),
                  float(self.declare_parameter('u_u', 0.0, desc).value))
        self.samples = int(self.declare_parameter('samples', 0, desc).value)
        if not all(map(math.isfinite, self.u)) or self.samples < 0:
            raise ValueError(f"parameters 'u_l', 'u_u' must be finite V and 'samples' >= 0, "
                             f'got {self.u}, {self.samples}')
        self.sent = 0
        self.done = False
        self._last_n = -1
        self._cmd = wire.message(VOLTAGE_COMMAND)
        self._pub = self.create_publisher(type(self._cmd), VOLTAGE_COMMAND.topic, EMV_QOS)
        self.create_subscription(type(wire.message(MEASUREMENT)), MEASUREMENT.topic,
                                 self._on_measurement, EMV_QOS)

    def _on_measurement(self, msg):
        n = msg.data[MEASUREMENT.i_n]
        if n <= self._last_n or self.done:
            return
        self._last_n = n
        self._pub.publish(wire.pack(VOLTAGE_COMMAND, (n,) + self.u, msg=self._cmd))
        self.sent += 1
        self.done = self.samples and self.sent >= self.samples


def main(args=None):
    """Entry point of the ``open_loop_node`` executable."""
    return run_node(OpenLoopNode, args, until=lambda node: node.done)


if __name__ == '__main__':
    sys.exit(main())
