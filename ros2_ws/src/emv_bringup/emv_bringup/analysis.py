"""Offline analysis of a testbench bag (rosbags AnyReader; no rclpy needed).

Rebuilds every valve event from the recorded topics alone: the controller's
/emv/event_record, the plant's /emv/plant_contact and /emv/plant_truth, and
computes the same per-cycle figures the supervisor publishes live
(:func:`emv_ilc.metrics.event_metrics`), so the two can be compared.  A bag
of real hardware (no truth topics) is analysed as the supervisor does it
on the driver path (``plant_truth:=false``, ``measurement_seats:=false``):
seats, departures and impacts from the event records' samples, which hold
every sample the loop took (the per-sample topics may have lost some), at
the sample period the inner loop announced in its ready status.
"""

import csv
import json
import math
from collections import namedtuple
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from emv_common.schema import (CYCLE_METRICS, DIAGNOSTICS, EVENT_RECORD, FEEDFORWARD,
                               PLANT_CONTACT, PLANT_TRUTH, READY)
from emv_controller.base import seat_of
from emv_ilc.metrics import (METRIC_FIELDS, estimate_ahead, event_metrics, leave_time,
                             measured_impact)
from emv_plant.models import make_model

__all__ = ['Run', 'SOFT', 'add_device_truth', 'arrivals', 'load', 'summarise', 'write_outputs']

#: a soft landing: |impact velocity| below this (m/s)
SOFT = 0.1

#: what a bag holds for analysis; ``plant``: the plant node's ready summary (its
#: deviation from the design model among it) and its last reported resistance factor;
#: ``loop``: the real-time loop's last statistics (empty in lock-step); ``coils``: the
#: controller's last report of the coils' resistances measured in their holds;
#: ``estimate_ahead``: the inner loop predicted over a measurement delay
Run = namedtuple('Run', 'records contacts truth live_metrics feedforwards sample_time counts '
                       'plant loop coils estimate_ahead')
# the node whose /diagnostics carry the real-time loop's statistics (loop_*)
_LOOP_NODE = 'realtime_loop'
# the inner loop's nodes (lock-step, real time), and their coils' key prefix
_CONTROLLERS = ('controller_node', _LOOP_NODE)
_COILS = 'coil_resistance.'


def _median_step(records):
    """The sample period of a bag without the inner loop's ready status: the
    median step of an event record's stamps (on hardware t is when each sample
    was taken, so this is near the period, not it)."""
    # from an event record: the plant re-publishes sample 0 during discovery
    rows = next((rows for _, rows in records if len(rows) > 1), None)
    t = EVENT_RECORD.samples.i_t
    steps = sorted(float(b[t] - a[t]) for a, b in zip(rows, rows[1:])) if rows else [1e-4]
    # (to 12 digits: a lock-step t = n T gives T itself, as the live nodes have it)
    return float(f'{steps[len(steps) // 2]:.12g}')


def load(bag):
    """Read the topics the analysis needs from the rosbag2 folder ``bag``."""
    records, contacts, truth, live, ffs = [], [], [], [], []
    counts, plant, loop, coils = {}, {}, {}, {}
    nominal = None     # the inner loop's sample period, as it announced it
    ahead = False
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([Path(bag)], default_typestore=store) as reader:
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        topics = [EVENT_RECORD.topic, PLANT_CONTACT.topic, PLANT_TRUTH.topic,
                  CYCLE_METRICS.topic, FEEDFORWARD.topic, READY, DIAGNOSTICS]
        wanted = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            if conn.topic == EVENT_RECORD.topic:
                records.append(EVENT_RECORD.unpack(msg))
            elif conn.topic == PLANT_CONTACT.topic:
                contacts.append(tuple(float(x) for x in msg.data))
            elif conn.topic == PLANT_TRUTH.topic:
                d = msg.data
                truth.append((float(d[PLANT_TRUTH.i_t]), float(d[PLANT_TRUTH.i_seat]),
                              float(d[PLANT_TRUTH.i_y]), float(d[PLANT_TRUTH.i_v]),
                              float(d[PLANT_TRUTH.i_f_gas])))
            elif conn.topic == READY:
                if msg.name == 'plant_node':
                    plant.update({kv.key: kv.value for kv in msg.values})
                elif msg.name in _CONTROLLERS:
                    values = {kv.key: kv.value for kv in msg.values}
                    if 'sample_time' in values:
                        nominal = _number(values['sample_time'])
                    ahead = estimate_ahead(values)
            elif conn.topic == DIAGNOSTICS:
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.hardware_id == 'plant_node' and 'resistance_factor' in values:
                        plant['resistance_factor_end'] = values['resistance_factor']
                    if status.hardware_id in _CONTROLLERS and _COILS + 'design' in values:
                        coils = {k[len(_COILS):]: v == 'True' if k.endswith('compensation')
                                 else _number(v) for k, v in values.items() if k.startswith(_COILS)}
                    if status.hardware_id == _LOOP_NODE:
                        loop = {k[len('loop_'):]: _number(v) for k, v in values.items()
                                if k.startswith('loop_')}
                        loop['dropped_samples'] = _number(values.get('dropped_samples', 'nan'))
            elif conn.topic == FEEDFORWARD.topic:
                header, u_pre, y_r = FEEDFORWARD.unpack(msg)
                ffs.append((header, [float(u) for (u,) in u_pre], [float(y) for (y,) in y_r]))
            else:
                live.append(dict(zip(METRIC_FIELDS, (float(x) for x in msg.data))))
    truth.sort()
    contacts.sort()
    sample_time = nominal if nominal is not None else _median_step(records)
    return Run(records, contacts, truth, live, ffs, sample_time, counts, plant, loop, coils,
               ahead)


def _number(text):
    try:
        return float(text)
    except ValueError:
        return text


def arrivals(contacts, seat):
    """The first of each run of ``contacts`` (``{t, v, seat}``, time order) on
    one seat, the armature starting on ``seat``: its arrivals on the other
    seat (the rest are bounces, or a miss caught back on the seat it left)."""
    out = []
    for c in contacts:
        if c['seat'] != seat:
            out.append(c)
            seat = c['seat']
    return out


def add_device_truth(summary, records, device):
    """Judge a fake-device run by the device's truth: each event that ended on
    its target seat gets the next arrival there as ``true_contact_velocity``
    (the sensors' figure stays in ``contact_velocity``); ``device`` (the
    fake's JSON summary) goes in without its contact list."""
    if records:
        first = int(records[0][0][EVENT_RECORD.header.i_event])
        todo = iter(arrivals(device['contacts'], -first))
    for c, (header, _) in zip(summary['cycles'], records):
        event = int(header[EVENT_RECORD.header.i_event])
        hit = next(todo, None) if int(header[EVENT_RECORD.header.i_seat]) == event else None
        c['true_contact_velocity'] = None if hit is None else hit['v']
    true = sorted(abs(c['true_contact_velocity']) for c in summary['cycles']
                  if c['true_contact_velocity'] is not None)
    summary['true_median_abs_contact_velocity'] = true[len(true) // 2] if true else None
    summary['true_soft'] = sum(v < SOFT for v in true)
    summary['device'] = dict({k: v for k, v in device.items() if k != 'contacts'},
                             impacts=len(device['contacts']))


def summarise(run, model='', controller='', device=None):
    """summary.json content: ``{model, controller, cycles: [...], ...}`` (CONTRACT.md);
    ``device``: a fake device's JSON summary (:func:`add_device_truth`)."""
    if run.truth:
        seats = [(t, seat) for t, seat, *_ in run.truth]
    else:   # the sensors' view: every sample of each event is in its record
        y_seat = make_model(model or 'hoffmann2003').y_seat
        i_t, i_y = EVENT_RECORD.samples.i_t, EVENT_RECORD.samples.i_y
        seats = sorted((r[i_t], seat_of(r[i_y], y_seat)) for _, rows in run.records
                       for r in rows)
    gas = {int(m['cycle']): m['gas_force_peak'] for m in run.live_metrics}
    cycles = []
    for header, rows in run.records:
        event = int(header[EVENT_RECORD.header.i_event])
        t_leave = leave_time(seats, -event, rows[0][EVENT_RECORD.samples.i_t]) if rows else None
        contacts = run.contacts if run.truth else measured_impact(
            header, rows, y_seat, sample_time=run.sample_time, estimate_ahead=run.estimate_ahead)
        m = event_metrics(header, rows, run.sample_time, contacts, t_leave,
                          gas.get(int(header[0]), 0.0))
        cycles.append(m)
    soft = [abs(c['contact_velocity']) for c in cycles if c['contact_velocity'] is not None]
    summary = {
        'model': model, 'controller': controller, 'plant': run.plant, 'cycles': cycles,
        'landed': sum(c['landed'] for c in cycles), 'missed': sum(not c['landed'] for c in cycles),
        # landed, but the sensors cannot tell the impact velocity honestly (never called soft)
        'unknown_contact_velocity': sum(c['landed'] and c['contact_velocity'] is None
                                        for c in cycles),
        'last_contact_velocity': cycles[-1]['contact_velocity'] if cycles else None,
        'median_abs_contact_velocity': sorted(soft)[len(soft) // 2] if soft else None,
        'topic_counts': run.counts,
        'loop': run.loop,
        'coil_resistance': run.coils,
    }
    if device is not None:
        add_device_truth(summary, run.records, device)
    return summary


def agrees_with_live(summary, live, tol=1e-9):
    """Cycles whose offline figures differ from the supervisor's live ones."""
    live_by = {int(m['cycle']): m for m in live}
    bad = []
    for c in summary['cycles']:
        m = live_by.get(c['cycle'])
        if m is None:
            bad.append((c['cycle'], 'missing live'))
            continue
        for f in ('contact_velocity', 'travel_time', 'switch_time', 'peak_voltage'):
            a, b = c[f], m[f]
            if (a is None) != math.isnan(b) or (a is not None and abs(a - b) > tol * max(1, abs(b))):
                bad.append((c['cycle'], f))
    return bad


def write_outputs(summary, out):
    """Write ``summary.json`` and ``cycles.csv`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'summary.json').write_text(json.dumps(summary, indent=1))
    with open(out / 'cycles.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(METRIC_FIELDS)
        for c in summary['cycles']:
            w.writerow(['' if c[k] is None else c[k] for k in METRIC_FIELDS])


def table(summary):
    """The per-cycle table as text lines."""
    lines = [f"{'cycle':>5} {'event':>5} {'landed':>6} {'v_c m/s':>9} {'travel ms':>9} "
             f"{'switch ms':>9} {'rms um':>7} {'peak V':>7} {'F_gas N':>7}"]
    for c in summary['cycles']:
        def f(x, scale=1.0, fmt='9.4f'):
            return format(x * scale, fmt) if x is not None else ' ' * (int(fmt.split('.')[0]) - 1) + '-'
        lines.append(f"{c['cycle']:>5} {c['event']:>5} {str(c['landed']):>6} "
                     f"{f(c['contact_velocity'], 1, '+9.4f')} {f(c['travel_time'], 1e3, '9.3f')} "
                     f"{f(c['switch_time'], 1e3, '9.3f')} {f(c['rms_error'], 1e6, '7.1f')} "
                     f"{c['peak_voltage']:7.1f} {c['gas_force_peak']:+7.1f}")
    return lines
