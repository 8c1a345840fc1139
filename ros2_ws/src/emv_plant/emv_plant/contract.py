"""The wire contract of ../shared/CONTRACT.md: topic names, field layouts, QoS.

Every node imports its topics from here; no topic name or field index is
written anywhere else.  Every ``/emv/*`` array is a
``std_msgs/msg/Float64MultiArray`` whose ``layout.dim[0].label`` is the
comma-separated field list, so a bag is self-describing.
"""

import math

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

__all__ = ['CLOCK', 'EMV_QOS', 'FieldError', 'Layout', 'MEASUREMENT', 'PLANT_CONTACT',
           'PLANT_TRUTH', 'VOLTAGE_COMMAND']

#: QoS of every /emv/* topic: RELIABLE, KEEP_LAST, VOLATILE (depth >= 10)
EMV_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     depth=100, durability=DurabilityPolicy.VOLATILE)

CLOCK = '/clock'


class FieldError(ValueError):
    """A message does not match its topic's layout; ``cause`` names why."""

    def __init__(self, cause, text):
        super().__init__(text)
        self.cause = cause


class Layout:
    """One Float64MultiArray topic: its name and ordered fields."""

    def __init__(self, topic, fields):
        self.topic = topic
        self.fields = tuple(fields)
        self.label = ','.join(self.fields)
        self.size = len(self.fields)
        for i, name in enumerate(self.fields):
            setattr(self, 'i_' + name, i)

    def message(self):
        """A new message with this layout and zeroed data (reuse it to publish)."""
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=self.label, size=self.size,
                                              stride=self.size)]
        msg.data = [0.0] * self.size
        return msg

    def pack(self, values, msg=None):
        """Fill ``msg`` (or a new message) with ``values`` in field order."""
        if len(values) != self.size:
            raise FieldError('field_count', f'{self.topic} needs {self.size} values '
                             f'({self.label}), got {len(values)}')
        msg = msg or self.message()
        msg.data = values
        return msg

    def unpack(self, msg, finite=True):
        """Validated data of ``msg`` as a tuple of floats.

        Raises :class:`FieldError` with ``cause`` ``field_count``, ``label`` or
        ``non_finite``.  A missing label is accepted (a client may omit it);
        a wrong one is not.
        """
        data = msg.data
        if len(data) != self.size:
            raise FieldError('field_count', f'{self.topic}: {len(data)} values, '
                             f'expected {self.size} ({self.label})')
        dims = msg.layout.dim
        if dims and dims[0].label and dims[0].label != self.label:
            raise FieldError('label', f"{self.topic}: label '{dims[0].label}', "
                             f"expected '{self.label}'")
        values = tuple(data)
        if finite and not all(map(math.isfinite, values)):
            raise FieldError('non_finite', f'{self.topic}: non-finite value in {values}')
        return values


#: what the sensors read at sample n; NaN for a quantity the bench cannot measure
MEASUREMENT = Layout('/emv/measurement', ('n', 't', 'y', 'i_l', 'i_u', 'phi_l', 'phi_u'))
#: true state, simulator only; seat = +1 upper, -1 lower, 0 in flight
PLANT_TRUTH = Layout('/emv/plant_truth', ('n', 't', 'y', 'v', 'phi_l', 'phi_u', 'f_gas', 'seat'))
#: every impact on a seat, simulator only, interpolated inside the step
PLANT_CONTACT = Layout('/emv/plant_contact', ('t', 'v', 'seat'))
#: coil voltages to hold from sample n to n + 1
VOLTAGE_COMMAND = Layout('/emv/voltage_command', ('n', 'u_l', 'u_u'))
