"""Cost of a rejected voltage command in plant_node, beside rclpy's throttled logger.

A client that floods a node with bad messages must not slow it: each one is
counted and its line throttled.  rclpy's logger reads the caller's frame and
source file (``inspect.getframeinfo``) before its throttle decides, so a
throttled line still costs a frame lookup per call; the nodes throttle their
rejection lines themselves (``emv_common.node_tools.leveled_log``, one line
per cause per second).  Prints the time per rejected command through
plant_node's callback and, measured in the same run, per call of rclpy's
``warning(..., throttle_duration_sec=1.0)`` from the same node.  Run
``scripts/with_env.sh python benchmarks/rejection_logging.py [--calls N]``;
a few seconds.
"""

import argparse
import math
import time

import rclpy
from rclpy.context import Context

from emv_common import wire
from emv_common.schema import VOLTAGE_COMMAND
from emv_plant.plant_node import PlantNode


def per_call(fn, calls):
    """Median over 5 rounds of the time (s) per call of ``fn()``."""
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        rounds.append((time.perf_counter() - t0) / calls)
    return sorted(rounds)[2]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--calls', type=int, default=400)
    a = ap.parse_args()
    ctx = Context()
    rclpy.init(context=ctx)
    node = PlantNode(context=ctx)
    try:
        msg = wire.pack(VOLTAGE_COMMAND, (0.0, math.nan, 0.0))
        logger = node.get_logger()
        rejected = per_call(lambda: node._on_command(msg), a.calls)
        stock = per_call(lambda: logger.warning('rejected', throttle_duration_sec=1.0), a.calls)
        print(f'rejected command through plant_node: {rejected * 1e6:8.1f} us '
              f'({node.plant.rejected["non_finite"]} counted)')
        print(f"rclpy's throttled warning alone:     {stock * 1e6:8.1f} us "
              f'(reference, same run; {stock / rejected:.0f}x)')
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)


if __name__ == '__main__':
    main()
