"""``replay BAG``: re-publish a recorded run, or re-run the ILC over it offline.

Online (default): every recorded topic (``/clock`` included) is published
again as the serialized bytes that were recorded, in recorded order, at the
recorded pace times ``--rate`` (``--rate 0``: as fast as possible), so nodes
such as a supervisor with other ILC settings can run against recorded data.

``--offline-ilc``: no ROS graph; the ILC core of ``emv_ilc`` is designed as
the supervisor would (``--controller``, ``--model``, ``--settings``) and fed
the recorded events one by one; prints what it would have commanded next to
what the run commanded live (``/emv/feedforward``).
"""

import argparse
import importlib
import sys
import time
from pathlib import Path

from rosbags.highlevel import AnyReader

from emv_bringup.analysis import load, summarise

__all__ = ['main', 'offline_ilc', 'publish_bag']


def _msg_class(msgtype):
    pkg, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def publish_bag(bag, rate=1.0, topics=None, wait=5.0):
    """Publish the bag's messages again; returns per-topic counts published."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.node import Node
    from emv_common.wire import EMV_QOS
    rclpy.init()
    node = Node('replay')
    counts = {}
    try:
        with AnyReader([Path(bag)]) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            pubs = {c.topic: node.create_publisher(_msg_class(c.msgtype), c.topic, EMV_QOS)
                    for c in conns}
            # let subscribers discover the publishers: until each has one, at most ``wait`` s
            end = time.monotonic() + wait
            while time.monotonic() < end and \
                    any(p.get_subscription_count() == 0 for p in pubs.values()):
                rclpy.spin_once(node, timeout_sec=0.05)
            t0_bag = t0_wall = None
            for conn, stamp, raw in reader.messages(connections=conns):
                if rate > 0.0:
                    if t0_bag is None:
                        t0_bag, t0_wall = stamp, time.monotonic()
                    delay = (stamp - t0_bag) * 1e-9 / rate - (time.monotonic() - t0_wall)
                    if delay > 0.0:
                        time.sleep(delay)
                pubs[conn.topic].publish(bytes(raw))
                counts[conn.topic] = counts.get(conn.topic, 0) + 1
            for pub in pubs.values():     # reliable delivery ends with the publisher
                pub.wait_for_all_acked(Duration(seconds=10))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return counts


def offline_ilc(bag, controller, model, settings='best', learn='both', supply=0.0):
    """Rows ``(cycle, event, recorded u_pre[0], offline u_pre[0], offline y_r[0])``."""
    from emv_bringup.run import RunConfig, node_parameters
    from emv_ilc.learners import make_learners
    from emv_plant.models import MODELS
    run = load(bag)
    supply = supply or MODELS[model].default_supply
    # the supervisor's parameters as the bench had them (its defaults, the model's file)
    params = node_parameters(RunConfig(controller=controller, model=model, ilc_settings=settings,
                                       supervisor={'learn': learn,
                                                   'sample_time': run.sample_time}))
    learners = make_learners(params['ilc_supervisor'], supply)
    summary = summarise(run)
    live = {(int(h[0]), int(h[1])): u_pre for h, u_pre, _ in run.feedforwards}
    rows = []
    for (header, recs), m in zip(run.records, summary['cycles']):
        event = int(header[1])
        learner = learners.get(event)
        if learner is None:
            continue
        learner.update(header, recs, m)
        u_pre, y_r = learner.feedforward()
        nxt = live.get((int(header[0]) + 2, event))     # the same direction's next event
        rows.append((int(header[0]), 'open' if event < 0 else 'close',
                     nxt[0] if nxt else None, u_pre[0], y_r[0] if y_r else None))
    return rows


def main(argv=None):
    """Entry point of the ``replay`` executable."""
    ap = argparse.ArgumentParser(prog='replay', description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bag')
    ap.add_argument('--rate', type=float, default=1.0, help='1 = recorded speed, 0 = max')
    ap.add_argument('--topics', nargs='*', help='only these topics')
    ap.add_argument('--offline-ilc', action='store_true')
    ap.add_argument('--controller', default='lqr')
    ap.add_argument('--model', default='hoffmann2003')
    ap.add_argument('--settings', default='best', choices=('best', 'paper'))
    a = ap.parse_args(argv)
    if not (Path(a.bag) / 'metadata.yaml').exists():
        print(f'replay: {a.bag} is not a rosbag2 folder', file=sys.stderr)
        return 2
    if a.rate < 0.0:
        print('replay: --rate must be >= 0', file=sys.stderr)
        return 2
    if a.offline_ilc:
        print(f"{'cycle':>5} {'event':>5} {'live u_pre V':>12} {'offline u_pre V':>15} "
              f"{'offline y_r[0] mm':>17}")
        for c, e, live, off, y_r in offline_ilc(a.bag, a.controller, a.model, a.settings):
            print(f"{c + 1:>5} {e:>5} {'-' if live is None else f'{live:12.3f}':>12} "
                  f"{off:15.3f} {'-' if y_r is None else f'{y_r * 1e3:17.4f}':>17}")
        return 0
    counts = publish_bag(a.bag, a.rate, a.topics)
    print('replay: published ' + ', '.join(f'{t}: {n}' for t, n in sorted(counts.items())))
    return 0


if __name__ == '__main__':
    sys.exit(main())
