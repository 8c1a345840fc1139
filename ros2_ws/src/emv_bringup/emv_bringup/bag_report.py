"""``analyze BAG [--out DIR]``: per-cycle table, summary.json, cycles.csv and plots."""

import argparse
import json
import math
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
    ap.add_argument('--device', help="a fake device's JSON summary: its true impacts beside "
                    "the sensors' figures")
    a = ap.parse_args(argv)
    bag = Path(a.bag)
    if not (bag / 'metadata.yaml').exists():
        print(f'analyze: {bag} is not a rosbag2 folder (no metadata.yaml)', file=sys.stderr)
        return 2
    out = Path(a.out) if a.out else bag.parent
    run = load(bag)
    device = None
    if a.device:
        try:
            device = json.loads(Path(a.device).read_text())
        except (OSError, ValueError) as err:
            print(f'analyze: no device summary {a.device}: {err}', file=sys.stderr)
    summary = summarise(run, a.model, a.controller, device)
    write_outputs(summary, out)
    plots = plot_all(summary, run.records, out, tuple(int(c) for c in a.cycles.split(',')))
    if not a.quiet:
        print('\n'.join(table(summary)))
    diff = agrees_with_live(summary, run.live_metrics) if run.live_metrics else []
    if summary['loop']:
        loop = summary['loop']
        print(f"real-time loop: {loop.get('samples')} samples, missed deadlines "
              f"{loop.get('missed_deadlines')} ({100 * loop.get('missed_share', math.nan):.2f} %), "
              f"period p99 {1e6 * loop.get('period_p99_s', math.nan):.0f} us")
    if device is not None:
        print(f"fake device: median |v_c| (truth) {summary['true_median_abs_contact_velocity']}, "
              f"{summary['true_soft']} soft; its real-time factor "
              f"{summary['device'].get('realtime_factor')}, lost samples "
              f"{summary['device'].get('lost_samples')}")
    print(f"{len(summary['cycles'])} cycles, {summary['landed']} landed, {summary['missed']} "
          f"missed ({summary['unknown_contact_velocity']} with unknown |v_c|); median |v_c| "
          f"{summary['median_abs_contact_velocity']}; wrote "
          f"{out / 'summary.json'}, {', '.join(p.name for p in plots)}")
    if diff:
        print(f'analyze: offline figures differ from the live ones: {diff[:5]}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
