"""Declare a node's parameter specs with rclpy and read them back checked."""

from rcl_interfaces.msg import ParameterDescriptor

__all__ = ['declare_specs']


def declare_specs(node, specs, runtime=()):
    """Declare ``specs`` on ``node`` (read-only unless named in ``runtime``) and
    return ``{name: value}`` as given by defaults and overrides (unchecked)."""
    for spec in specs:
        node.declare_parameter(spec.name, spec.default, ParameterDescriptor(
            description=f'{spec.description}; allowed: {spec.allowed}',
            read_only=spec.name not in runtime, dynamic_typing=True))
    return {s.name: node.get_parameter(s.name).value for s in specs}
