"""The truth-free impact figure (emv_ilc.metrics.measured_impact) against the
plant's true impacts: within 10 % or 0.02 m/s, whichever is larger, or
unknown; never a soft figure for a hard impact."""

import pytest

from emv_controller import inner_loop
from emv_controller.inner_loop import InnerLoop
from emv_ilc.metrics import IMPACT_SHARE, IMPACT_TOLERANCE, measured_impact
from emv_plant import parameters
from emv_plant.contract import EVENT_RECORD
from emv_plant.parameters import check_specs
from emv_plant.plant import Plant

S = EVENT_RECORD.samples


def events(controller, model, sample_time, cycles=6, **plant):
    """``[(record, true impact velocity or None)]`` of a lock-step run."""
    p = parameters.check(dict({'model': model, 'sample_time': sample_time}, **plant))
    sim = Plant(p)
    inner = InnerLoop(check_specs(inner_loop.PARAMETERS, {
        'controller': controller, 'model': model, 'sample_time': sample_time,
        'auto_cycles': cycles, 'auto_interval': 0.005,
        'max_event_samples': round(0.02 / sample_time)}), lambda level, text: None)
    contacts, out = [], []
    while inner.events < cycles:
        m = sim.measurement()
        if not inner.synced:
            inner.resync(m[2])
        (u_l, u_u), rec = inner.step(m)
        contacts += sim.command(m[0], u_l, u_u)
        if rec is not None:
            inner.finished(rec)
            t0, t1 = rec.rows[0][S.i_t], rec.rows[-1][S.i_t]
            hit = next((c.v for c in contacts if c.seat == rec.event and t0 <= c.t <= t1), None)
            out.append((rec, hit))
    return out


def agrees(measured, true):
    return abs(measured - true) <= max(IMPACT_TOLERANCE, IMPACT_SHARE * abs(true))


@pytest.mark.parametrize('controller, model, sample_time, plant', [
    ('lqr', 'hoffmann2003', 1e-4, {}),
    ('lqr', 'hoffmann2003', 5e-5, {'position_lsb': 1e-6}),
    ('posflux', 'peterson2006', 1e-4, {}),
    ('posflux', 'peterson2006', 5e-5, {'position_lsb': 1e-6}),
])
def test_the_sensors_figure_matches_the_true_impact(controller, model, sample_time, plant):
    y_seat = None
    told = 0
    for rec, true in events(controller, model, sample_time, **plant):
        y_seat = y_seat or abs(rec.rows[0][S.i_y])
        impact = measured_impact(rec.header(), rec.rows, y_seat)
        assert bool(impact) == (true is not None)
        if impact and impact[0][1] is not None:
            told += 1
            assert agrees(impact[0][1], true), (impact, true)
    assert told >= 3       # at these rates the sensors tell most impacts


def test_too_coarse_a_sample_says_unknown_never_soft():
    # 1 ms on posflux: hard landings of about 1-4 m/s, two or three samples in flight
    seen = 0
    for rec, true in events('posflux', 'peterson2006', 1e-3):
        impact = measured_impact(rec.header(), rec.rows, abs(rec.rows[0][S.i_y]))
        if not impact:
            continue
        seen += 1
        t, v, seat, bound = impact[0]
        assert v is None or agrees(v, true), (impact, true)
        if v is None:
            assert bound > max(IMPACT_TOLERANCE, IMPACT_SHARE * abs(true)) / 2
    assert seen >= 3
