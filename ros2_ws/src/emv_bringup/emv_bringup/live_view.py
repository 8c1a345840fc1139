"""The bench's live view in Foxglove: a WebSocket server (``foxglove-sdk``)
whose channels carry named fields, built from the contract's field tables.

Channels (JSON, one JSON schema each, NaN sent as null: JSON has no NaN):

* ``/live/event``: each finished valve event in one message: the fields of
  the /emv/event_record header and, per sample field (``t``, ``y``,
  ``y_hat``, ``v_hat``, ``y_r``, ``i_l`` ...), the event's samples as an
  array; Foxglove plots the last event against ``t[:]``.
* ``/live/samples``: the same samples, every ``stride``-th, one message
  each with its ``cycle`` and ``event``, for plots over the run.
* ``/live/feedforward``: the preset voltage and reference the learning
  hands to the next event of a direction.
* ``/live/cycle_metrics``: each cycle's figures (/emv/cycle_metrics).

The view is fed from event records, not from /emv/measurement: a record
holds every sample of its event, and the inner loop then pays for no extra
per-sample reader.  An event appears once it has ended.

:func:`layout` builds the Foxglove layout shipped as
``docs/foxglove_layout.json``; ``python -m emv_bringup.live_view FILE``
writes it.
"""

import json
import math
import struct
import sys
import threading

from emv_common.schema import CYCLE_METRICS, EVENT_RECORD, FEEDFORWARD

__all__ = ['CHANNELS', 'LiveClient', 'LiveView', 'layout']

EVENT, SAMPLES, FEED, METRICS = '/live/event', '/live/samples', '/live/feedforward', \
    '/live/cycle_metrics'
_SAMPLE_FIELDS = EVENT_RECORD.samples.fields
_FEED_FIELDS = FEEDFORWARD.header.fields
#: channel -> (scalar fields, array fields)
CHANNELS = {
    EVENT: (EVENT_RECORD.header.fields, _SAMPLE_FIELDS),
    SAMPLES: (('cycle', 'event') + _SAMPLE_FIELDS, ()),
    FEED: (_FEED_FIELDS, tuple(name for name, _ in FEEDFORWARD.segments[1:])),
    METRICS: (CYCLE_METRICS.fields, ()),
}
_NUMBER = {'type': ['number', 'null']}


def _schema(scalars, arrays):
    properties = {name: _NUMBER for name in scalars}
    properties.update({name: {'type': 'array', 'items': _NUMBER} for name in arrays})
    return json.dumps({'type': 'object', 'properties': properties}).encode()


def _number(x):
    return None if math.isnan(x) else x


class LiveView:
    """A Foxglove WebSocket server on ``host``:``port`` (0 = any free port,
    see :attr:`port`) with :data:`CHANNELS`; ``stride``: every stride-th
    sample of an event goes on ``/live/samples``.  :attr:`sent` counts the
    messages logged per channel."""

    def __init__(self, host='127.0.0.1', port=8765, stride=4, name='emv testbench'):
        import foxglove     # only where the view runs
        self._context = foxglove.Context()     # its own: views in one process stay apart
        self.server = foxglove.start_server(name=name, host=host, port=port,
                                            context=self._context)
        self.port = self.server.port
        self.stride = stride
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding='json', context=self._context,
                                    schema=foxglove.Schema(
                                        name=topic.strip('/').replace('/', '.'),
                                        encoding='jsonschema', data=_schema(*fields)))
            for topic, fields in CHANNELS.items()}
        self.sent = dict.fromkeys(CHANNELS, 0)

    def _log(self, topic, message):
        self._channels[topic].log(json.dumps(message, allow_nan=False).encode())
        self.sent[topic] += 1

    def event(self, header, rows):
        """One finished event: its EVENT_RECORD header values and sample rows."""
        columns = list(zip(*rows)) if rows else [()] * len(_SAMPLE_FIELDS)
        message = dict(zip(EVENT_RECORD.header.fields, map(_number, header)))
        message.update((name, [_number(x) for x in column])
                       for name, column in zip(_SAMPLE_FIELDS, columns))
        self._log(EVENT, message)
        cycle_event = {'cycle': header[EVENT_RECORD.header.i_cycle],
                       'event': header[EVENT_RECORD.header.i_event]}
        for row in rows[::self.stride]:
            self._log(SAMPLES, dict(cycle_event, **dict(zip(_SAMPLE_FIELDS, map(_number, row)))))

    def feedforward(self, header, *tables):
        """The FEEDFORWARD header values and its one-column tables (u_pre, y_r)."""
        message = dict(zip(_FEED_FIELDS, header))
        message.update((name, [_number(x) for (x,) in table])
                       for name, table in zip(CHANNELS[FEED][1], tables))
        self._log(FEED, message)

    def metrics(self, values):
        """One cycle's CYCLE_METRICS values."""
        self._log(METRICS, dict(zip(CYCLE_METRICS.fields, map(_number, values))))

    def close(self):
        """Stop the server (its clients are disconnected)."""
        self.server.stop()


class LiveClient:
    """A client of the view without a browser (``websockets``): subscribes to
    every channel of :data:`CHANNELS` on ``ws://host:port`` and keeps the
    decoded messages per channel in :attr:`messages` (a thread receives).
    Raises OSError while no server listens there."""

    def __init__(self, port, host='127.0.0.1', timeout=10.0):
        from websockets.sync.client import connect
        # legacy: connected at once, not as a context manager (websockets 17)
        self.ws = connect(f'ws://{host}:{port}', subprotocols=['foxglove.sdk.v1'],
                          open_timeout=timeout, legacy=True)
        channels = {}
        while len(channels) < len(CHANNELS):
            op = json.loads(self.ws.recv(timeout=timeout))
            if op['op'] == 'advertise':
                channels.update({c['topic']: c['id'] for c in op['channels']})
        self._topics = list(channels)         # subscription id: index here
        self.messages = {topic: [] for topic in self._topics}
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': i, 'channelId': channels[topic]} for i, topic in enumerate(self._topics)]}))
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self):
        from websockets.exceptions import ConnectionClosed
        try:
            for frame in self.ws:
                # message data: opcode 1, u32 subscription id, u64 log time, payload
                if isinstance(frame, bytes) and frame[0] == 1:
                    (sub,) = struct.unpack_from('<I', frame, 1)
                    self.messages[self._topics[sub]].append(json.loads(frame[13:]))
        except ConnectionClosed:
            pass

    def close(self):
        """Disconnect and stop receiving."""
        self.ws.close()
        self._thread.join(timeout=5.0)


def layout():
    """The Foxglove layout of the live view (and of a bag's labelled arrays
    seen through it): the last event's position, estimate and reference,
    its coil currents, fluxes and voltages, and the landing per cycle."""
    import foxglove.layouts as fl

    def plot(title, channel, fields, x=None):
        arrays = channel == EVENT
        series = [fl.PlotSeries(value=f"{channel}.{name}{'[:]' if arrays else ''}", label=name)
                  for name in fields]
        axis = {'x_axis_val': 'currentCustom', 'x_axis_path': fl.PlotXAxisPath(
            value=f'{EVENT}.t[:]')} if arrays else {
            'x_axis_val': 'custom', 'x_axis_path': fl.PlotXAxisPath(value=f'{channel}.{x}')}
        return fl.SplitItem(content=fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=series, show_legend=True, x_axis_label='t (s)' if arrays else x, **axis)))

    def column(*items):
        return fl.SplitItem(content=fl.SplitContainer(direction='column', items=list(items)))

    return fl.Layout(content=fl.SplitContainer(direction='row', items=[
        column(plot('last event: position, estimate, reference (m)', EVENT,
                    ('y', 'y_hat', 'y_r', 'y_d')),
               plot('last event: velocity estimate (m/s)', EVENT, ('v_hat',)),
               plot('last event: coil voltages (V)', EVENT, ('u_l', 'u_u'))),
        column(plot('last event: coil currents (A)', EVENT, ('i_l', 'i_u')),
               plot('last event: fluxes (Wb)', EVENT, ('phi_l', 'phi_u')),
               plot('contact velocity per cycle (m/s)', METRICS, ('contact_velocity',),
                    x='cycle'),
               plot('travel time per cycle (s)', METRICS, ('travel_time',), x='cycle')),
    ]))


def main(argv=None):
    """Write :func:`layout` as JSON to the file named in ``argv`` (stdout without)."""
    argv = sys.argv[1:] if argv is None else argv
    text = layout().to_json() + '\n'
    if argv:
        with open(argv[0], 'w') as f:
            f.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
