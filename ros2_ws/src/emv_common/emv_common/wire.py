"""The contract on the wire: QoS profiles and building messages of a layout.

Decoding (``Layout.unpack``) needs no ROS and lives with the layouts in
:mod:`emv_common.schema`; this module imports rclpy and is used by nodes and
node tools only.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from emv_common.schema import FieldError, Layout

__all__ = ['EMV_QOS', 'READY_QOS', 'message', 'pack']

#: every /emv/* topic: RELIABLE, KEEP_LAST, VOLATILE (depth >= 10, CONTRACT.md)
EMV_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     depth=1000, durability=DurabilityPolicy.VOLATILE)
#: /emv/ready, latched: a node that starts later still gets every live node's last
#: status (a publisher sends one; the depth is the reader's, which holds one per node)
READY_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                       depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def message(layout):
    """A new message of a :class:`Layout` with zeroed data (reuse it to publish)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=layout.label, size=layout.size,
                                          stride=layout.size)]
    msg.data = [0.0] * layout.size
    return msg


def pack(layout, *values, msg=None):
    """Message of ``layout`` holding ``values``.

    A :class:`Layout` takes one sequence in field order (filled into ``msg``
    when given, to reuse it); a :class:`SegmentedLayout` takes the header's
    values and one list of rows per further segment.
    """
    if isinstance(layout, Layout):
        if len(values) != 1:
            raise TypeError(f'pack({layout.topic}) takes one row (a message to reuse goes '
                            f'as msg=), got {len(values)} arguments')
        (row,) = values
        if len(row) != layout.size:
            raise FieldError('field_count', f'{layout.topic} needs {layout.size} values '
                             f'({layout.label}), got {len(row)}')
        msg = msg or message(layout)
        msg.data = row
        return msg
    return _pack_segments(layout, *values)


def _pack_segments(layout, header, *tables):
    msg = Float64MultiArray()
    data = list(header)
    if len(data) != layout.header.size:
        raise FieldError('field_count', f'{layout.topic} header needs {layout.header.size} '
                         f'values ({layout.labels[0]}), got {len(data)}')
    dims = [MultiArrayDimension(label=layout.labels[0], size=1, stride=layout.header.size)]
    for (name, fields), label, rows in zip(layout.segments[1:], layout.labels[1:], tables):
        for row in rows:
            if len(row) != len(fields):
                raise FieldError('field_count', f'{layout.topic} {name}: row of {len(row)} '
                                 f'values, expected {len(fields)} ({label})')
            data.extend(row)
        dims.append(MultiArrayDimension(label=label, size=len(rows), stride=len(fields)))
    msg.layout.dim = dims
    msg.data = data
    return msg
