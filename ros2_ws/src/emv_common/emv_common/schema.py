"""The wire contract of ../shared/CONTRACT.md as data: topic names, field layouts.

Every node takes its topics from here; no topic name or field order is
written anywhere else.  Every ``/emv/*`` array is a
``std_msgs/msg/Float64MultiArray`` whose ``layout.dim[0].label`` is the
comma-separated field list, so a bag is self-describing.

No ROS here: the layouts, their field indices, their row builders
(``row(**fields)``: every row the code builds comes from one) and ``unpack``
(of any object with a Float64MultiArray's ``data`` and ``layout.dim``, a bag
reader's too) serve the ROS-free cores.  Building messages and the QoS
profiles are in :mod:`emv_common.wire`.
"""

import math

__all__ = ['CLOCK', 'CYCLE_METRICS', 'DIAGNOSTICS', 'EMERGENCY_STOP', 'EVENT_RECORD',
           'FEEDFORWARD', 'FieldError', 'Layout', 'MEASUREMENT', 'PLANT_CONTACT', 'PLANT_TRUTH',
           'READY', 'SegmentedLayout', 'VALVE_COMMAND', 'VOLTAGE_COMMAND']

CLOCK = '/clock'
#: every node's health, diagnostic_msgs/msg/DiagnosticArray (the ROS convention)
DIAGNOSTICS = '/diagnostics'
#: std_msgs/msg/Bool to driver_node: true latches the emergency stop (coils off
#: until the driver restarts); the graph's own topic, not in CONTRACT.md
EMERGENCY_STOP = '/emv/emergency_stop'
#: diagnostic_msgs/msg/DiagnosticStatus, one per node once its design is done and
#: its endpoints exist: name = node name, message 'ready', hardware_id = the
#: node's instance (new at every start), values = its design summary
READY = '/emv/ready'


class FieldError(ValueError):
    """A message does not match its topic's layout; ``cause`` names why."""

    def __init__(self, cause, text):
        super().__init__(text)
        self.cause = cause


def _row_builder(fields):
    """A function of keyword-only ``fields`` returning their values as a tuple
    in that order.

    Generated from the field names, as ``collections.namedtuple`` generates
    its constructor: rows are built every sample, and a plain function's
    keyword call costs 0.2 us here where a namedtuple's costs 0.8 us.
    """
    if not all(f.isidentifier() for f in fields):
        raise ValueError(f'field names must be identifiers: {fields}')
    names = ', '.join(fields)
    scope = {}
    exec(f'def row(*, {names}):\n    return ({names},)', scope)  # noqa: S102 (names checked)
    return scope['row']


class Layout:
    """One Float64MultiArray topic (or segment): its name and ordered fields.

    ``i_<field>`` is a field's index; ``row`` builds one row from keywords,
    so ``MEASUREMENT.row(n=..., t=..., ...)`` is a tuple in the wire's order.
    """

    def __init__(self, topic, fields):
        self.topic = topic
        self.fields = tuple(fields)
        self.label = ','.join(self.fields)
        self.size = len(self.fields)
        for i, name in enumerate(self.fields):
            setattr(self, 'i_' + name, i)
        self.row = _row_builder(self.fields)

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


class SegmentedLayout:
    """A variable-length Float64MultiArray made of named segments.

    Segment ``i`` is a table of rows of ``width_i`` values; ``layout.dim[i]``
    carries its comma-separated field list as ``label``, its row count as
    ``size`` and its width as ``stride``, and ``data`` holds the segments one
    after the other.  Segment 0 is a one-row header, so ``dim[0].label`` is a
    field list as everywhere on the wire.  ``allow_nan`` admits NaN (a signal
    that does not exist yet, such as the reference before the switch), never inf.
    """

    def __init__(self, topic, *segments, allow_nan=False):
        self.topic = topic
        self.allow_nan = allow_nan
        self.segments = tuple((name, tuple(fields)) for name, fields in segments)
        self.labels = tuple(','.join(fields) for _, fields in self.segments)
        self.header = Layout(topic, self.segments[0][1])
        for name, fields in self.segments[1:]:
            setattr(self, name, Layout(topic, fields))

    def unpack(self, msg):
        """``(header, table, ...)`` of ``msg``; raises :class:`FieldError`."""
        dims = msg.layout.dim
        if [d.label for d in dims] != list(self.labels):
            raise FieldError('label', f'{self.topic}: labels {[d.label for d in dims]}, '
                             f'expected {list(self.labels)}')
        if dims[0].size != 1 or any(d.stride != len(f) for d, (_, f) in zip(dims, self.segments)):
            raise FieldError('field_count', f'{self.topic}: segment shapes do not match')
        data = msg.data
        if len(data) != sum(d.size * d.stride for d in dims):
            raise FieldError('field_count', f'{self.topic}: {len(data)} values, layout needs '
                             f'{sum(d.size * d.stride for d in dims)}')
        ok = (lambda x: not math.isinf(x)) if self.allow_nan else math.isfinite
        if not all(map(ok, data)):
            raise FieldError('non_finite', f'{self.topic}: non-finite value')
        out, i = [], 0
        for d in dims:
            out.append([tuple(data[i + r * d.stride:i + (r + 1) * d.stride])
                        for r in range(d.size)])
            i += d.size * d.stride
        return (out[0][0],) + tuple(out[1:])


#: what the sensors read at sample n; NaN for a quantity the bench cannot measure
MEASUREMENT = Layout('/emv/measurement', ('n', 't', 'y', 'i_l', 'i_u', 'phi_l', 'phi_u'))
#: true state, simulator only; seat = +1 upper, -1 lower, 0 in flight
PLANT_TRUTH = Layout('/emv/plant_truth', ('n', 't', 'y', 'v', 'phi_l', 'phi_u', 'f_gas', 'seat'))
#: every impact on a seat, simulator only, interpolated inside the step
PLANT_CONTACT = Layout('/emv/plant_contact', ('t', 'v', 'seat'))
#: coil voltages to hold from sample n to n + 1
VOLTAGE_COMMAND = Layout('/emv/voltage_command', ('n', 'u_l', 'u_u'))

# -- the graph's own topics (not in CONTRACT.md; documented in the README) ----

#: supervisor -> controller: start a valve event at sample n_start (at once if
#: that has passed); event = -1 open (to the lower seat), +1 close (upper seat)
VALVE_COMMAND = Layout('/emv/valve_command', ('cycle', 'event', 'n_start'))
#: supervisor -> controller: feedforward for the next event of that direction
#: (wire coordinates): preset voltage samples from the release, reference
#: position samples from the feedback switch
FEEDFORWARD = SegmentedLayout('/emv/feedforward', ('header', ('cycle', 'event')),
                              ('u_pre', ('u_pre',)), ('y_r', ('y_r',)))
#: controller -> supervisor: one finished valve event, per sample (wire coordinates);
#: ``dr_l``, ``dr_u``: each coil's resistance correction in the event (Ohm): the
#: recorded voltages are the core's plus ``dr i`` (emv_controller.coil_resistance)
EVENT_RECORD = SegmentedLayout(
    '/emv/event_record',
    ('header', ('cycle', 'event', 'n_release', 'switch_index', 'y_fb', 'v_fb', 'landed',
                'recover_index', 'seat', 'dr_l', 'dr_u')),
    ('samples', ('k', 'n', 't', 'y', 'i_l', 'i_u', 'phi_l', 'phi_u', 'u_l', 'u_u', 'phase',
                 'y_hat', 'v_hat', 'y_d', 'y_r')), allow_nan=True)
#: supervisor: figures of each finished cycle (event -1 open / +1 close; NaN = none)
CYCLE_METRICS = Layout('/emv/cycle_metrics', ('cycle', 'event', 'landed', 'contact_velocity',
                                              'travel_time', 'switch_time', 'rms_error',
                                              'peak_voltage', 'coil_energy', 'gas_force_peak',
                                              'recovered'))
