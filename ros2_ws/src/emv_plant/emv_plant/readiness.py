"""The readiness handshake: a node counts as ready when it says so.

Discovery proves that an endpoint exists, not that the node behind it can
serve it (a recorder's subscription to /emv/valve_command once satisfied the
supervisor's gate while the controller's was not yet matched, and the first
event was lost).  So each node, once its design is done and every endpoint
is created, publishes one latched status on :data:`~emv_plant.contract.READY`
(:func:`announce_ready`); a node that depends on another waits for that
status (:class:`ReadyWatch`).  The status carries an instance id that is new
at every start, so a waiter can tell a restarted node from the one it served.
The statuses also carry the design parameters the nodes of one graph must
agree on (:data:`AGREED`); :func:`disagreement` names a node that differs.
"""

import uuid

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from emv_plant.contract import READY, READY_QOS

__all__ = ['AGREED', 'ReadyWatch', 'announce_ready', 'disagreement']

#: the shared parameters (emv_plant.parameters.SHARED) whose values every ready
#: status of one graph must agree on
AGREED = ('model', 'sample_time')


def announce_ready(node, **summary):
    """Publish ``node``'s ready status with its design ``summary``; return its
    instance id.  Call it last in the constructor (after every endpoint)."""
    instance = uuid.uuid4().hex
    # the node keeps its publishers: the latched sample lives as long as the node
    node.create_publisher(DiagnosticStatus, READY, READY_QOS).publish(DiagnosticStatus(
        level=DiagnosticStatus.OK, name=node.get_name(), message='ready', hardware_id=instance,
        values=[KeyValue(key=k, value=str(v)) for k, v in summary.items()]))
    return instance


def disagreement(own_name, own, name, summary):
    """The text naming both values where node ``name``'s ready ``summary``
    (values as strings) differs from ``own`` (this node's parameters) on a
    :data:`AGREED` parameter both carry; None where they agree."""
    for key in AGREED:
        if key in own and key in summary and not _same(own[key], summary[key]):
            return (f'{name} has {key} {summary[key]}, {own_name} has {own[key]}: '
                    'every node of the graph must have the same')
    return None


def _same(value, text):
    try:
        return float(value) == float(text)
    except (TypeError, ValueError):
        return str(value) == text


class ReadyWatch:
    """The ready statuses ``node`` has seen: node name -> (instance, summary)."""

    def __init__(self, node, on_ready=None):
        self.ready = {}
        self._on_ready = on_ready
        node.create_subscription(DiagnosticStatus, READY, self._on_status, READY_QOS)

    def _on_status(self, msg):
        if msg.message != 'ready' or not msg.hardware_id:
            return
        entry = (msg.hardware_id, {kv.key: kv.value for kv in msg.values})
        if self.ready.get(msg.name, (None,))[0] != entry[0]:
            self.ready[msg.name] = entry
            if self._on_ready is not None:
                self._on_ready(msg.name, *entry)

    def instance(self, name):
        """Instance id of node ``name``'s last ready status, or None."""
        return self.ready.get(name, (None,))[0]
