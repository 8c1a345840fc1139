"""``compare RUN_DIR RUN_DIR ...``: runs side by side (table + overlaid learning curves)."""

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ['compare_runs', 'main']


def _abs_v(c):
    return None if c['contact_velocity'] is None else abs(c['contact_velocity'])


def compare_runs(dirs):
    """One row of figures per run directory (from its summary.json)."""
    rows = []
    for d in dirs:
        s = json.loads((Path(d) / 'summary.json').read_text())
        cs = s['cycles']
        v = [_abs_v(c) for c in cs if _abs_v(c) is not None]
        tail = [c for c in cs[-10:] if c['travel_time'] is not None]
        rows.append({'run': str(d), 'model': s['model'], 'controller': s['controller'],
                     'cycles': len(cs), 'missed': sum(not c['landed'] for c in cs),
                     'median_abs_v': sorted(v)[len(v) // 2] if v else None,
                     'last10_abs_v': max((_abs_v(c) for c in cs[-10:] if _abs_v(c) is not None),
                                         default=None),
                     'last10_travel_ms': max(c['travel_time'] for c in tail) * 1e3 if tail
                     else None, 'summary': s})
    return rows


def main(argv=None):
    """Entry point of the ``compare`` executable."""
    ap = argparse.ArgumentParser(prog='compare', description=__doc__)
    ap.add_argument('runs', nargs='+', help='run folders holding summary.json')
    ap.add_argument('--out', default='compare.png', help='overlaid learning curves (PNG)')
    a = ap.parse_args(argv)
    missing = [d for d in a.runs if not (Path(d) / 'summary.json').exists()]
    if missing:
        print(f'compare: no summary.json in {", ".join(missing)}', file=sys.stderr)
        return 2
    rows = compare_runs(a.runs)
    print('| run | controller | model | cycles | missed | median abs v_c | worst abs v_c, '
          'last 10 | worst travel, last 10 (ms) |\n|' + ' --- |' * 8)
    for r in rows:
        def f(x, fmt):
            return '-' if x is None else format(x, fmt)
        print(f"| {r['run']} | {r['controller']} | {r['model']} | {r['cycles']} | "
              f"{r['missed']} | {f(r['median_abs_v'], '.4f')} | {f(r['last10_abs_v'], '.4f')} "
              f"| {f(r['last10_travel_ms'], '.3f')} |")
    fig, (ax_v, ax_t) = plt.subplots(2, 1, sharex=True, figsize=(7, 5.5))
    for r in rows:
        cs = r['summary']['cycles']
        label = f"{Path(r['run']).name} ({r['controller']})"
        ax_v.semilogy([c['cycle'] for c in cs if _abs_v(c)],
                      [_abs_v(c) for c in cs if _abs_v(c)], '.-', label=label)
        ax_t.plot([c['cycle'] for c in cs if c['travel_time'] is not None],
                  [c['travel_time'] * 1e3 for c in cs if c['travel_time'] is not None], '.-')
    ax_v.axhline(0.1, color='k', ls='--', lw=0.8)
    ax_v.set_ylabel('|impact velocity| (m/s)')
    ax_t.set_ylabel('travel time (ms)')
    ax_t.set_xlabel('cycle')
    ax_v.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    plt.close(fig)
    print(f'compare: wrote {a.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
