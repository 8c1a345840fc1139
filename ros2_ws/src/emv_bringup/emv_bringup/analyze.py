"""``analyze BAG [--out DIR]``: per-cycle table, summary.json, cycles.csv and plots."""

import argparse
import sys
from pathlib import Path

from emv_bringup.analysis import agrees_with_live, load, summarise, table, write_outputs
from emv_bringup.plots import plot_all

__all__ = ['main']


def main(argv=None):
    """Entry point of the ``analyze`` executable."""
    ap = argparse.ArgumentParser(prog='analyze', description=__doc__)
    ap.add_argument('bag', help='rosbag2 folder (metadata.yaml + .mcap)')
    ap.add_argument('--out', help='output folder (default: the bag\'s parent)')
    ap.add_argument('--model', default='', help='model name for summary.json')
    ap.add_argument('--controller', default='', help='controller name for summary.json')
    ap.add_argument('--cycles', default='0,2,4,19', help='cycles to plot in detail')
    ap.add_argument('--quiet', action='store_true', help='no per-cycle table')
    a = ap.parse_args(argv)
    bag = Path(a.bag)
    if not (bag / 'metadata.yaml').exists():
        print(f'analyze: {bag} is not a rosbag2 folder (no metadata.yaml)', file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else bag.parent
    run = load(bag)
    summary = summarise(run, a.model, a.controller)
    write_outputs(summary, out)
    plots = plot_all(summary, run.records, out, tuple(int(c) for c in a.cycles.split(',')))
    if not a.quiet:
        print('\n'.join(table(summary)))
    diff = agrees_with_live(summary, run.live_metrics) if run.live_metrics else []
    print(f"{len(summary['cycles'])} cycles, {summary['landed']} landed, {summary['missed']} "
          f"missed; median |v_c| {summary['median_abs_contact_velocity']}; wrote "
          f"{out / 'summary.json'}, {', '.join(p.name for p in plots)}")
    if diff:
        print(f'analyze: offline figures differ from the live ones: {diff[:5]}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
