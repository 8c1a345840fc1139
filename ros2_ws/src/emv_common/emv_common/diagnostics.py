"""Every node's health on ``/diagnostics`` (``diagnostic_msgs/msg/DiagnosticArray``).

A node hands :func:`attach_diagnostics` a ``status()`` function returning a
dict of its counters (nested dicts such as ``rejected`` per cause are
flattened to ``rejected.cause``).  Two keys set the level: ``fault`` (a
non-empty text: ERROR) and ``warning`` (WARN); otherwise any growth of a
``rejected`` count since the previous report is a WARN, and the node is OK.
The status is published every ``period`` seconds and once more on request
(:meth:`Diagnostics.publish`, e.g. at shutdown).
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from emv_common.node_tools import wall_timer
from emv_common.schema import DIAGNOSTICS

__all__ = ['Diagnostics', 'attach_diagnostics', 'flatten', 'health', 'node_of', 'status_name']

OK, WARN, ERROR = 'OK', 'WARN', 'ERROR'
_LEVEL = {OK: DiagnosticStatus.OK, WARN: DiagnosticStatus.WARN, ERROR: DiagnosticStatus.ERROR}


_SUFFIX = ': health'


def status_name(node_name):
    """The name of a node's health status: ``'<node>: health'``."""
    return node_name + _SUFFIX


def node_of(name):
    """The node a status of :func:`status_name` belongs to (None for another name)."""
    return name[:-len(_SUFFIX)] if name.endswith(_SUFFIX) else None


def flatten(status, prefix=''):
    """``{'a': {'b': 1}}`` -> ``{'a.b': 1}`` (one level of dots per nesting)."""
    out = {}
    for key, value in status.items():
        if isinstance(value, dict):
            out.update(flatten(value, f'{prefix}{key}.'))
        else:
            out[prefix + key] = value
    return out


def _rejected(values):
    return sum(v for k, v in values.items() if k.startswith('rejected.') and
               isinstance(v, (int, float)))


def health(values, previous=None):
    """``(level, message)`` of flattened ``values``; ``previous`` = the last report's values."""
    if values.get('fault'):
        return ERROR, str(values['fault'])
    if values.get('warning'):
        return WARN, str(values['warning'])
    new = _rejected(values) - (_rejected(previous) if previous else 0)
    if new > 0:
        causes = ', '.join(f"{k.split('.', 1)[1]}: {v}" for k, v in values.items()
                           if k.startswith('rejected.') and v)
        return WARN, f'{new} input(s) rejected since the last report ({causes})'
    return OK, 'ok'


class Diagnostics:
    """The ``/diagnostics`` publisher of one node (see :func:`attach_diagnostics`)."""

    def __init__(self, node, status, period=1.0, hardware_id=''):
        self.node = node
        self.status = status
        self.hardware_id = hardware_id or node.get_name()
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
        self._previous = None
        self.level = OK
        self._timer = wall_timer(node, period, self.publish)

    def publish(self):
        """Publish the node's status now; returns ``(level, message)``."""
        values = flatten(self.status())
        self.level, message = health(values, self._previous)
        self._previous = values
        msg = DiagnosticArray()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.status = [DiagnosticStatus(
            level=_LEVEL[self.level], name=status_name(self.node.get_name()), message=message,
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
        self._pub.publish(msg)
        return self.level, message


def attach_diagnostics(node, status, period=1.0, hardware_id=''):
    """Publish ``status()`` of ``node`` on /diagnostics every ``period`` s."""
    return Diagnostics(node, status, period, hardware_id)
