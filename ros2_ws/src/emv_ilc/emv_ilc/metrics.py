"""Per-cycle figures of a valve event.

From the event record of the controller (wire coordinates), the plant's
contacts (/emv/plant_contact) and the instant the armature left its seat
(from /emv/plant_truth).  On hardware, where no truth topics exist, the
impact comes from the position sensor (:func:`measured_impact`) and the
leaving instant from the measured seat.
"""

import bisect
import math

import numpy

from emv_common.schema import CYCLE_METRICS, EVENT_RECORD
from emv_controller.base import LANDED_GAP

__all__ = ['METRIC_FIELDS', 'estimate_ahead', 'event_metrics', 'leave_time',
           'measured_impact']

S = EVENT_RECORD.samples
H = EVENT_RECORD.header

#: the fields of /emv/cycle_metrics and of each summary.json cycle, in order
METRIC_FIELDS = CYCLE_METRICS.fields


def leave_time(truth, origin, t_from):
    """Last plant time at or after ``t_from`` at which the armature still sat on
    ``origin`` (+1 / -1) before it was first seen in flight.

    ``truth`` is a list of ``(t, seat)`` pairs in time order (searched from
    ``t_from`` by bisection: a run's whole truth is passed every cycle); None if
    the armature was never seen leaving.  Resolution: one sample (the armature
    left within the sample that follows).
    """
    last_seated = None
    for t, seat in truth[bisect.bisect_left(truth, t_from - 1e-12, key=lambda r: r[0]):]:
        if seat == origin:
            last_seated = t
        elif seat == 0 and last_seated is not None:
            return last_seated
    return None


#: the truth-free impact velocity is given where the velocity changes by at most
#: this much (m/s, or this share of it) within the last sample before the seat
IMPACT_TOLERANCE, IMPACT_SHARE = 0.02, 0.1
# a sample step this far (share of the period) off the period is irregular
_IRREGULAR = 0.25
# an armature that came this near the target seat (m) and then this far back (more
# than the ripple of a creeping approach)
# may have touched it unseen between samples
_NEAR, _TURNED = 0.5e-3, 0.1e-3
# a sample within this distance (m) of the seat it left is not yet in flight
_OFF_SEAT = 0.2e-3
# the core's phase index from which v_hat is no estimate of the flight (landed)
_LANDED = 3


def estimate_ahead(summary):
    """A controller's ready summary (key -> text) says that it predicts over a
    measurement delay: its estimate runs a sample ahead of the readings."""
    return summary.get('measurement_delay') == '1'


def measured_impact(header, rows, y_seat, gap=LANDED_GAP, sample_time=None,
                    estimate_ahead=False):
    """``[(t, v, seat, bound)]`` of the event's impact as the sensors saw it, or ``[]``.

    Without a simulator's /emv/plant_contact (real hardware).  The contact
    sample is the first within ``gap`` of the target seat.  The velocity is
    the inner loop's estimate (``v_hat``; the position's difference quotient
    where the core has none) at the last sample in flight, carried to the
    seat at the acceleration of its last step (constant acceleration over
    the remaining distance).  ``bound`` is how far that can be off: the
    change of the velocity step over the last samples (what a constant
    acceleration does not follow), or how far the figure lies from the speed
    the last three positions give (:func:`_position_speed`), whichever is
    larger.  Where it exceeds :data:`IMPACT_TOLERANCE` and
    :data:`IMPACT_SHARE` of the velocity, the samples cannot tell the impact
    honestly: ``v`` is None (unknown), never a guess.  (Without the position
    check, the estimates of a 10 kHz loop on the fake device were 15-70 % off
    its true impacts: measurements a varying part of a sample old.)

    ``estimate_ahead``: the estimate runs a sample ahead of the readings (a
    core that predicts over a measurement delay); the contact sample is then
    the first at which the reading or the estimate is at the seat, else the
    last sample "in flight" by the reading is one the estimate has already
    landed in (on the fake device: the figure unknown in 37-40 of 40 events).
    """
    event = int(header[H.i_event])
    dt = sample_time or (rows[1][S.i_t] - rows[0][S.i_t] if len(rows) > 1 else 0.0)

    def velocity(j):
        v = rows[j][S.i_v_hat]
        if (math.isfinite(v) and rows[j][S.i_phase] < _LANDED) or j < 1:
            return v
        return (rows[j][S.i_y] - rows[j - 1][S.i_y]) / dt

    closest = math.inf            # nearest approach to the target seat so far (m)
    for k in range(1, len(rows)):
        left = y_seat - event * rows[k][S.i_y]
        if estimate_ahead and math.isfinite(rows[k][S.i_y_hat]):
            left = min(left, y_seat - event * rows[k][S.i_y_hat])
        if left > gap:
            if closest < _NEAR and left > closest + _TURNED:
                # it came near the seat and turned back between samples: a touch the
                # sensor may not have seen (hit and pulled off within a sample)
                return [(rows[k][S.i_t], None, event, math.inf)]
            closest = min(closest, left)
            continue
        if not dt > 0.0:
            return []
        steps = [rows[j][S.i_t] - rows[j - 1][S.i_t] for j in range(max(k - 3, 1), k + 1)]
        if k < 4 or any(abs(step - dt) > _IRREGULAR * dt for step in steps) or any(
                -event * rows[j][S.i_y] > y_seat - _OFF_SEAT for j in range(k - 3, k)):
            # fewer than three velocity samples in flight, or not on the period
            return [(rows[k][S.i_t], None, event, math.inf)]
        v2, v1, v0 = velocity(k - 3), velocity(k - 2), velocity(k - 1)
        bound = abs(v0 - 2.0 * v1 + v2)
        if not math.isfinite(bound):
            return [(rows[k][S.i_t], None, event, math.inf)]
        y = rows[k - 1][S.i_y_hat]
        if not math.isfinite(y):
            y = rows[k - 1][S.i_y]
        left = max(y_seat - event * y, 0.0)          # distance to the seat (m)
        a = event * (v0 - v1) / dt                   # towards the seat (m/s^2)
        speed = event * v0
        reach = speed * speed + 2.0 * a * left       # (speed at the seat)^2
        if not (speed > 0.0 and reach > 0.0):
            # braked to a stop short of the seat at that deceleration: the impact
            # lies between 0 and the last speed, nearer than the samples can tell
            return [(rows[k][S.i_t], None, event, max(abs(speed), bound))]
        v = event * math.sqrt(reach)
        seen = _position_speed(rows, k, event, y_seat)
        bound = max(bound, abs(v) if seen is None else abs(abs(v) - seen))
        honest = bound <= max(IMPACT_TOLERANCE, IMPACT_SHARE * abs(v))
        return [(rows[k][S.i_t], v if honest else None, event, bound)]
    return []


def _position_speed(rows, k, event, y_seat):
    """Speed (m/s) at the seat of the constant-acceleration path through the
    last three positions before sample ``k`` (at their stamps), or None when
    that path does not reach the seat heading for it."""
    t = [rows[j][S.i_t] - rows[k - 1][S.i_t] for j in range(k - 3, k)]
    c2, c1, c0 = numpy.polyfit(t, [event * rows[j][S.i_y] for j in range(k - 3, k)], 2)
    reach = c1 * c1 + 4.0 * c2 * max(y_seat - c0, 0.0)       # v(0)^2 + 2 a left
    return math.sqrt(reach) if c1 > 0.0 and reach > 0.0 else None


def event_metrics(header, rows, sample_time, contacts=(), t_leave=None, gas_force_peak=0.0):
    """Figures of one event as a dict keyed by :data:`METRIC_FIELDS`, plus
    ``contact_time`` (impact time since the release).

    ``contacts``: ``(t, v, seat)`` impacts of the plant; the first one on the
    target seat after the release, and before a missed armature was being
    caught (``recover_index``), is the event's impact.  ``recovered``: a miss
    caught on a seat.
    """
    cycle, event = int(header[H.i_cycle]), int(header[H.i_event])
    t_release = rows[0][S.i_t] if rows else math.nan
    k_rec = int(header[H.i_recover_index])
    t_end = rows[k_rec][S.i_t] if 0 <= k_rec < len(rows) else math.inf
    impact = next(((t, v, *bound) for t, v, seat, *bound in contacts
                   if seat == event and t_release - 1e-12 <= t < t_end), None)
    err = [r[S.i_y] - r[S.i_y_d] for r in rows if math.isfinite(r[S.i_y_d])]
    energy = sum(r[S.i_u_l] * r[S.i_i_l] + r[S.i_u_u] * r[S.i_i_u] for r in rows) * sample_time
    k_fb = header[H.i_switch_index]
    return {
        'cycle': cycle,
        'event': 'open' if event < 0 else 'close',
        'landed': bool(header[H.i_landed]) and (impact is not None or not contacts),
        'contact_velocity': None if impact is None else impact[1],
        # (a departure seen only after the impact is not this event's)
        'travel_time': None if impact is None or t_leave is None or t_leave > impact[0]
        else impact[0] - t_leave,
        'switch_time': None if k_fb < 0 else k_fb * sample_time,
        'rms_error': math.sqrt(sum(e * e for e in err) / len(err)) if err else None,
        'peak_voltage': max((max(abs(r[S.i_u_l]), abs(r[S.i_u_u])) for r in rows), default=0.0),
        'coil_energy': energy,
        'gas_force_peak': gas_force_peak,
        'recovered': k_rec >= 0 and int(header[H.i_seat]) != 0,
        'contact_time': None if impact is None else impact[0] - t_release,
        # truth-free figures: how far the impact velocity may be off (None: from truth)
        'contact_velocity_bound': impact[2] if impact is not None and len(impact) > 2 else None,
    }
