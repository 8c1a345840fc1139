"""The readiness handshake: a node counts as ready when it says so.

Discovery proves that an endpoint exists, not that the node behind it can
serve it (a recorder's subscription to /emv/valve_command once satisfied the
supervisor's gate while the controller's was not yet matched, and the first
event was lost).  So each node, once its design is done and every endpoint
is created, publishes one latched status on :data:`~emv_common.schema.READY`
(:func:`announce_ready`); a node that depends on another waits for that
status (:class:`ReadyWatch`).  The status carries an instance id that is new
at every start, so a waiter can tell a restarted node from the one it served.
The statuses also carry the design parameters the nodes of one graph must
agree on (:data:`AGREED`); :func:`disagreement` names a node that differs.

Being discovered is not being matched either.  Every topic is VOLATILE: a
sample a writer sends before it has matched a reader never reaches that
reader, and a participant learns of a new reader on its own schedule, so
another node's view of the graph says nothing about it (a recorder seen by
the supervisor missed the controller's first event record under load).  So
a node also reports, in the same status, how many readers each of its
writers has matched (``outputs``), again whenever a count changes; a waiter
compares them with the readers it sees (:meth:`ReadyWatch.matched`).
"""

import os
import uuid

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from emv_common.node_tools import wall_timer
from emv_common.schema import READY
from emv_common.wire import READY_QOS

__all__ = ['AGREED', 'MATCHED', 'ReadyWatch', 'announce_ready', 'disagreement']

#: the shared parameters (emv_plant.parameters.SHARED) whose values every ready
#: status of one graph must agree on
AGREED = ('model', 'sample_time')
#: key prefix in a ready status of an output's matched-reader count ('matched /emv/x')
MATCHED = 'matched '
#: s between checks of the outputs' matched counts
_MATCH_PERIOD = 0.05


def announce_ready(node, outputs=None, **summary):
    """Publish ``node``'s ready status with its design ``summary``; return its
    instance id.  ``outputs`` (rclpy publishers): their matched-reader counts
    go in the status under their topics as remapped, republished when one
    changes.  Call it last in the constructor (after every endpoint)."""
    status = _Status(node, tuple(outputs or ()), summary)
    if status.outputs:
        wall_timer(node, _MATCH_PERIOD, status.publish)
    return status.instance


class _Status:
    """A node's ready status and the matched counts it last reported."""

    def __init__(self, node, outputs, summary):
        self.instance = uuid.uuid4().hex
        self.outputs = outputs
        self._name = node.get_name()
        # the pid names the process when a node of another graph answers
        self._summary = [KeyValue(key=k, value=str(v))
                         for k, v in dict(summary, pid=os.getpid()).items()]
        # the node keeps its publishers: the latched sample lives as long as the node
        self._pub = node.create_publisher(DiagnosticStatus, READY, READY_QOS)
        self._reported = None
        self.publish()

    def publish(self):
        """Publish the status if it is new or a matched count changed."""
        counts = [(p.topic_name, p.get_subscription_count()) for p in self.outputs]
        if counts == self._reported:
            return
        self._reported = counts
        self._pub.publish(DiagnosticStatus(
            level=DiagnosticStatus.OK, name=self._name, message='ready',
            hardware_id=self.instance, values=self._summary + [
                KeyValue(key=MATCHED + topic, value=str(n)) for topic, n in counts]))


def disagreement(own_name, own, name, summary):
    """The text naming both values where node ``name``'s ready ``summary``
    (values as strings) differs from ``own`` (this node's parameters) on a
    :data:`AGREED` parameter both carry; None where they agree."""
    for key in AGREED:
        if key in own and key in summary and not _same(own[key], summary[key]):
            pid = f" (pid {summary['pid']})" if 'pid' in summary else ''
            return (f'{name}{pid} has {key} {summary[key]}, {own_name} has {own[key]}: '
                    'every node of the graph must have the same')
    return None


def _same(value, text):
    try:
        return float(value) == float(text)
    except (TypeError, ValueError):
        return str(value) == text


class ReadyWatch:
    """The last ready status ``node`` has seen of each node: name -> (instance,
    summary); ``on_ready(name, instance, summary)`` once per new instance."""

    def __init__(self, node, on_ready=None):
        self.ready = {}
        self._on_ready = on_ready
        node.create_subscription(DiagnosticStatus, READY, self._on_status, READY_QOS)

    def _on_status(self, msg):
        if msg.message != 'ready' or not msg.hardware_id:
            return
        entry = (msg.hardware_id, {kv.key: kv.value for kv in msg.values})
        new = self.ready.get(msg.name, (None,))[0] != entry[0]
        self.ready[msg.name] = entry
        if new and self._on_ready is not None:
            self._on_ready(msg.name, *entry)

    def instance(self, name):
        """Instance id of node ``name``'s last ready status, or None."""
        return self.ready.get(name, (None,))[0]

    def summary(self, name):
        """Node ``name``'s last ready summary (key -> text), empty if none."""
        return self.ready.get(name, (None, {}))[1]

    def matched(self, name):
        """topic -> readers matched by that output of node ``name``, as its last
        status reports them (empty for a node that reports none)."""
        return {key[len(MATCHED):]: int(value) for key, value in self.summary(name).items()
                if key.startswith(MATCHED)}
