"""The truth-free impact figure (emv_ilc.metrics.measured_impact) against the
plant's true impacts: within 10 % or 0.02 m/s, whichever is larger, or
unknown; never a soft figure for a hard impact."""

from collections import deque

import pytest

from emv_common.parameters import check_specs
from emv_common.schema import EVENT_RECORD
from emv_controller import inner_loop
from emv_controller.inner_loop import InnerLoop
from emv_ilc.metrics import IMPACT_SHARE, IMPACT_TOLERANCE, measured_impact
from emv_plant import parameters
from emv_plant.plant import Plant

S = EVENT_RECORD.samples


def events(controller, model, sample_time, cycles=6, delays=0, **plant):
    """``[(record, true impact velocity or None)]`` of a lock-step run; with
    ``delays`` 1 each reading reaches the loop and each command the coils a
    sample late, as on the fake device, and the loop is told both."""
    p = parameters.check(dict({'model': model, 'sample_time': sample_time}, **plant))
    sim = Plant(p)
    inner = InnerLoop(check_specs(inner_loop.PARAMETERS, {
        'controller': controller, 'model': model, 'sample_time': sample_time,
        'auto_cycles': cycles, 'auto_interval': 0.005,
        'max_event_samples': round(0.02 / sample_time)}), lambda level, text: None,
        command_delay=delays, measurement_delay=delays)
    seen, held = deque(maxlen=delays + 1), deque([(0.0, 0.0)] * delays)
    contacts, out = [], []
    for _ in range(round(cycles * 0.05 / sample_time)):    # 50 ms of plant time per event
        if inner.events >= cycles:
            break
        seen.append(sim.measurement())
        m = tuple(seen[-1][:2]) + tuple(seen[0][2:])    # this sample's n and t, old readings
        if not inner.synced:
            inner.resync(m[2])
        u, rec = inner.step(m)
        held.append(u)
        contacts += sim.command(seen[-1][0], *held.popleft())
        if rec is not None:
            inner.finished(rec)
            t0, t1 = rec.rows[0][S.i_t], rec.rows[-1][S.i_t]
            hit = next((c.v for c in contacts if c.seat == rec.event and t0 <= c.t <= t1), None)
            out.append((rec, hit))
    assert inner.events == cycles, f'{inner.events} of {cycles} events'
    return out


def agrees(measured, true):
    return abs(measured - true) <= max(IMPACT_TOLERANCE, IMPACT_SHARE * abs(true))


# told: impacts of 6 the sensors must tell.  posflux brakes from 0.8 to 0.17 m/s in
# its last 0.4 ms and lands at 0.0002-0.03 m/s: at that deceleration it would stop
# short of the seat, so the figure lies between 0 and the last speed: unknown
@pytest.mark.parametrize('controller, model, sample_time, plant, told', [
    ('lqr', 'hoffmann2003', 1e-4, {}, 3),
    ('lqr', 'hoffmann2003', 5e-5, {'position_lsb': 1e-6}, 3),
    ('posflux', 'peterson2006', 1e-4, {}, 0),
    ('posflux', 'peterson2006', 5e-5, {'position_lsb': 1e-6}, 0),
])
def test_the_sensors_figure_matches_the_true_impact(controller, model, sample_time, plant,
                                                    told):
    y_seat = None
    given = 0
    for rec, true in events(controller, model, sample_time, **plant):
        y_seat = y_seat or abs(rec.rows[0][S.i_y])
        impact = measured_impact(rec.header(), rec.rows, y_seat, sample_time=sample_time)
        assert bool(impact) == (true is not None)
        if impact and impact[0][1] is not None:
            given += 1
            assert agrees(impact[0][1], true), (impact, true)
    assert given >= told


def test_an_estimate_a_sample_ahead_of_the_readings_tells_the_impact():
    """lqr predicting over a reading a sample old (the fake device): its
    estimate reaches the seat a sample before the readings do.  The contact
    taken from either tells the impact in most events, within the tolerance;
    from the readings alone the last sample "in flight" is one the estimate
    has already landed in."""
    given = {True: [], False: []}
    for rec, true in events('lqr', 'hoffmann2003', 1e-4, cycles=8, delays=1)[1:]:
        y_seat = abs(rec.rows[0][S.i_y])
        for ahead in given:
            impact = measured_impact(rec.header(), rec.rows, y_seat, sample_time=1e-4,
                                     estimate_ahead=ahead)
            if impact and impact[0][1] is not None and true is not None:
                given[ahead].append((impact[0][1], true))
    assert all(agrees(v, true) for v, true in given[True]), given[True]
    assert len(given[True]) >= 4 > len(given[False])


@pytest.mark.parametrize('controller, model, sample_time', [
    ('posflux', 'peterson2006', 1e-3), ('posflux', 'peterson2006', 2.5e-4),
    ('lqr', 'hoffmann2003', 2.5e-4)])
def test_too_coarse_a_sample_says_unknown_never_a_wrong_figure(controller, model, sample_time):
    # at 0.25 ms lqr (no ILC) hits the seat at 0.75 m/s, is pulled off within a
    # sample and lands again at 0.05 m/s: the sensors see only the second touch
    seen = 0
    for rec, true in events(controller, model, sample_time):
        impact = measured_impact(rec.header(), rec.rows, abs(rec.rows[0][S.i_y]),
                                 sample_time=sample_time)
        if not impact or true is None:
            continue
        seen += 1
        t, v, seat, bound = impact[0]
        assert v is None or agrees(v, true), (impact, true)
    assert seen >= 1


def _driver_bag(path, recs, sample_time, keep):
    """A bag as a driver run writes it: event records whose stamps are when each
    sample was taken (a few us off n T), the loop's ready status, and the
    per-sample topic with only the samples ``keep(k)`` lets through."""
    import random

    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from rclpy.serialization import serialize_message

    from emv_bringup.bag import Bag
    from emv_common import wire
    from emv_common.schema import MEASUREMENT, READY
    rnd = random.Random(1)
    bag = Bag(path)
    ready = bag.add_topic(READY, 'diagnostic_msgs/msg/DiagnosticStatus')
    bag.write(ready, 1, serialize_message(DiagnosticStatus(name='realtime_loop', values=[
        KeyValue(key='sample_time', value=str(sample_time))])))
    records = bag.add_topic(EVENT_RECORD.topic, 'std_msgs/msg/Float64MultiArray')
    samples = bag.add_topic(MEASUREMENT.topic, 'std_msgs/msg/Float64MultiArray')
    for j, rec in enumerate(recs):
        rows = [list(r) for r in rec.rows]
        for r in rows:
            r[S.i_t] += rnd.uniform(-5e-6, 5e-6)
            if keep(int(r[S.i_n])):
                m = [r[S.i_n], r[S.i_t], r[S.i_y], r[S.i_i_l], r[S.i_i_u], r[S.i_phi_l],
                     r[S.i_phi_u]]
                bag.write(samples, 2 + j, serialize_message(wire.pack(MEASUREMENT, m)))
        bag.write(records, 2 + j, serialize_message(wire.pack(EVENT_RECORD, rec.header(), rows)))
    bag.close()


def test_analyze_judges_a_driver_bag_by_its_records_at_the_announced_period(tmp_path):
    """The per-sample topics of a 10 kHz driver run lose samples in the recorder;
    the event records hold every sample the loop took.  analyze's figures must
    not depend on what the recorder kept, and switch times are switch indices
    at the period the loop announced (the supervisor's, live)."""
    from emv_bringup.analysis import load, summarise
    T = 1e-4
    recs = [rec for rec, _ in events('lqr', 'hoffmann2003', T, cycles=2)]
    figures = []
    for name, keep in (('all', lambda k: True), ('half', lambda k: k % 2 == 0)):
        _driver_bag(tmp_path / name, recs, T, keep)
        run = load(tmp_path / name)
        assert run.sample_time == T
        figures.append(summarise(run, model='hoffmann2003')['cycles'])
    assert figures[0] == figures[1]
    for c, rec in zip(figures[0], recs):
        assert c['switch_time'] == rec.header()[EVENT_RECORD.header.i_switch_index] * T
        assert 2e-3 < c['travel_time'] < 5e-3      # seed 000's travel, from the records
