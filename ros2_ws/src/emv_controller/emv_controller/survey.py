"""Every controller x model x direction, one event each (the scorecard's
``release`` and ``held`` tables, :mod:`emv_bringup.scorecard`).

Runs :func:`emv_controller.closed_loop.simulate_event` (no ROS, no noise, no
gas force, no learning: the inner loop as designed): impact velocity,
travel time, peak voltage and coil energy, from a release at zero flux as
in the papers, or from a seat held at the holding flux, as every event on
the bench starts.
"""

from emv_controller.closed_loop import simulate_event
from emv_controller.registry import builtins, make_controller
from emv_plant.models import MODELS, make_model

__all__ = ['compare', 'markdown']


def compare(controllers=None, models=None, sample_time=1e-4, samples=150, held=False):
    """Rows ``(controller, model, direction, v_c, travel, peak_v, energy, note)``."""
    rows = []
    for cname in controllers or builtins():
        for mname in models or sorted(MODELS):
            model = make_model(mname)
            try:
                core = make_controller(cname, model, sample_time, model.default_supply)
            except (ValueError, ArithmeticError, NotImplementedError) as err:
                rows.append((cname, mname, '-', None, None, None, None, f'no design: {err}'))
                continue
            for direction in ('open', 'close'):
                try:
                    r = simulate_event(core, model, sample_time=sample_time,
                                       direction=direction, samples=samples, held=held)
                except (ValueError, ArithmeticError) as err:
                    rows.append((cname, mname, direction, None, None, None, None, str(err)))
                    continue
                peak = max(max(abs(t['u_l']), abs(t['u_u'])) for t in r.trace)
                energy = sum(t['u_l'] * t['i_l'] + t['u_u'] * t['i_u'] for t in r.trace) \
                    * sample_time
                v = None if r.contact is None else r.contact.v
                rows.append((cname, mname, direction, v, r.travel_time, peak, energy,
                             '' if v is not None else 'miss'))
    return rows


def markdown(rows):
    """The rows as a Markdown table."""
    out = ['| controller | model | event | impact velocity (m/s) | travel (ms) | peak (V) '
           '| coil energy (J) | note |', '|' + ' --- |' * 8]
    for c, m, d, v, tt, pk, e, note in rows:
        out.append(f"| {c} | {m} | {d} | {'-' if v is None else f'{v:+.4f}'} | "
                   f"{'-' if tt is None else f'{tt * 1e3:.3f}'} | "
                   f"{'-' if pk is None else f'{pk:.1f}'} | "
                   f"{'-' if e is None else f'{e:.3f}'} | {note} |")
    return '\n'.join(out)

