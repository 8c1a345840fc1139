"""The real-time loop's current limit: full supply on a coil whose steady
current is beyond the driver's trip (peterson2006: 180 V / 6 ohm = 30 A
against the fake device's 24 A) stays below the trip, so the safety layer
does not latch the coils off for the rest of the run."""

import math

import pytest

from emv_controller.base import CurrentLimit, hold_voltage, limit_current
from emv_plant.models import make_model
from emv_plant.parameters import check
from emv_plant.plant import Plant


def test_the_flux_one_sample_on_stays_within_the_fluxes_of_the_limit():
    model, T, gap, R = make_model('peterson2006'), 1e-4, 1.0e-3, 6.0
    phi = lambda i: math.copysign(model.flux_from_current(abs(i), gap), i)   # noqa: E731
    assert model.coil_resistance() == R
    assert limit_current(model, 50.0, 1.0, gap, T, 20.0) == 50.0         # well inside: as asked
    assert limit_current(model, 1e5, 19.9, gap, T, 20.0) == pytest.approx(
        R * 19.9 + (phi(20.0) - phi(19.9)) / T)                          # up to the limit's flux
    assert limit_current(model, -1e5, 19.9, gap, T, 20.0) == pytest.approx(
        R * 19.9 + (phi(-20.0) - phi(19.9)) / T)                         # down to minus it
    # beyond the limit (a gap that opened under its flux): back to its flux
    assert limit_current(model, 1e5, 25.0, gap, T, 20.0) == pytest.approx(
        R * 25.0 + (phi(20.0) - phi(25.0)) / T)
    assert limit_current(model, -1e5, -25.0, gap, T, 20.0) == pytest.approx(
        R * -25.0 + (phi(-20.0) - phi(-25.0)) / T)


def _pull(state, coil, limited, samples=5000, sign=1.0, hold=0.0):
    """0.5 s of full supply (``sign`` -1: reversed) on ``coil`` (0 lower, 1
    upper), the other off, from a seat held at ``hold`` V: the peak current
    (in the supply's direction), the samples whose voltage the limit changed,
    the seat."""
    plant = Plant(check({'model': 'peterson2006', 'sample_time': 1e-4, 'initial_state': state,
                         'initial_hold_voltage': hold}))
    model, supply = plant.model, plant.model.default_supply
    limit = CurrentLimit(model, 1e-4, supply, _I_MAX)
    peak, lowered = 0.0, 0
    for n in range(samples):
        _, _, y, i_l, i_u, _, _ = plant.measurement()
        asked = [0.0, 0.0]
        asked[coil] = sign * supply
        u = limit.voltages(*asked, y, i_l, i_u) if limited else tuple(asked)
        lowered += u[coil] != asked[coil]
        plant.command(float(n), *u)
        peak = max(peak, sign * model.currents(plant.sim.state)[coil])
    return peak, lowered, plant.sim.seat


_TRIP = 24.0                   # the fake device's current trip (run_testbench.sh)
_I_MAX = 0.85 * _TRIP          # realtime_loop's limit


@pytest.mark.parametrize('state, coil', [('closed', 0), ('open', 1)])
def test_full_supply_across_the_stroke_stays_below_the_trip(state, coil):
    """The recovery's pull from the other seat: unlimited it passes the trip
    (180 V / 6 ohm = 30 A); limited it stays below and still lands."""
    assert _pull(state, coil, limited=False)[0] > _TRIP
    peak, lowered, seat = _pull(state, coil, limited=True)
    assert lowered and peak < _TRIP
    assert seat == (-1, 1)[coil]          # pulled onto that coil's seat


def test_a_reversed_supply_stops_at_minus_the_limit():
    """A demagnetising drive held on: the current through zero and on to the
    negative trip unlimited, held within the limit."""
    assert _pull('closed', 1, limited=False, sign=-1.0)[0] > _TRIP
    peak, lowered, _ = _pull('closed', 1, limited=True, sign=-1.0)
    assert lowered and peak < _TRIP


def test_a_reversed_drive_on_a_held_seat_stays_below_the_trip_as_the_gap_opens():
    """The release of a held seat with the demagnetising drive held on (as
    on the fake device after a caught miss): the flux passes zero as the
    armature leaves, and at the limit's flux the opening gap raised the
    current sample after sample, to 24.3 A, past the trip, while the limit
    held that flux.  Brought back to the limit's flux, it stays below."""
    hold = hold_voltage(make_model('peterson2006'))
    assert _pull('closed', 1, limited=False, sign=-1.0, hold=hold)[0] > _TRIP
    peak, lowered, _ = _pull('closed', 1, limited=True, sign=-1.0, hold=hold)
    assert lowered and peak < _TRIP


def test_the_loops_limit_skips_the_map_only_where_no_sample_can_reach_it():
    """Below its reach the voltages pass as asked; from there on they are the
    exact bound; and from the reach one sample of full supply stays below."""
    model, T = make_model('peterson2006'), 1e-4
    limit = CurrentLimit(model, T, model.default_supply, _I_MAX)
    reach = limit.reach
    assert 0.0 < reach < _I_MAX
    assert limit.voltages(1e5, -1e5, 0.0, 0.99 * reach, -0.99 * reach) == (1e5, -1e5)
    y, i = 0.0, 1.01 * reach
    gap = model.gaps(y)[0]
    assert limit.voltages(1e5, 0.0, y, i, 0.0)[0] == limit_current(model, 1e5, i, gap, T, _I_MAX)
    for gap in (0.0, 1e-3, 2.0 * model.y_seat):      # full supply from just below the reach
        phi = model.flux_from_current(reach, gap) + T * (model.default_supply
                                                         - model.coil_resistance() * reach)
        assert phi < model.flux_from_current(_I_MAX, gap)
