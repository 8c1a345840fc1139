"""What every node of the graph does the same way: declare its parameter specs
and run as an executable."""

import sys

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException

__all__ = ['declare_specs', 'run_node', 'wall_timer']


def wall_timer(node, period, callback):
    """A timer of ``node`` on the steady clock.

    Timeouts, watchdogs and polling must not follow ROS time: with
    ``use_sim_time`` it is the plant's /clock, which stops between lock-step
    events and jumps when a plant restarts.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def declare_specs(node, specs, runtime=()):
    """Declare ``specs`` on ``node`` (read-only unless named in ``runtime``) and
    return ``{name: value}`` as given by defaults and overrides (unchecked)."""
    for spec in specs:
        node.declare_parameter(spec.name, spec.default, ParameterDescriptor(
            description=f'{spec.description}; allowed: {spec.allowed}',
            read_only=spec.name not in runtime, dynamic_typing=True))
    return {s.name: node.get_parameter(s.name).value for s in specs}


def run_node(make_node, args=None, until=None, on_exit=None):
    """``main()`` of a node executable.

    Creates the node with ``make_node()``; a ``ValueError`` from it (a bad
    parameter) is printed as one line and gives exit code 2, with nothing
    started.  Spins until shutdown (Ctrl-C, SIGTERM) or until ``until(node)``
    is true; ``on_exit(node)`` runs before the node is destroyed.
    """
    rclpy.init(args=args)
    try:
        node = make_node()
    except ValueError as err:
        print(f'{sys.argv[0].rsplit("/", 1)[-1]}: {err}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        if until is None:
            rclpy.spin(node)
        else:
            while rclpy.ok() and not until(node):
                rclpy.spin_once(node, timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if on_exit is not None:
            on_exit(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
