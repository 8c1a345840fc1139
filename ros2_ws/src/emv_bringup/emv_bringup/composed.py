"""composed: plant, controller and ILC supervisor nodes in one process.

Like a ROS 2 component container: the same node classes as the separate
executables, created in one process in the order plant_node,
controller_node, ilc_supervisor and spun by one loop (the hand-driven wait
set of :mod:`emv_common.lockstep`, or the stock executor as its fallback).
Measurements and voltage commands go from plant to controller and back inside
the loop (:func:`emv_common.lockstep.intra_process`), the other topics through
FastDDS's intra-process path; everything is still published, so a recorder
in another process sees the same graph.
A lock-step run gives the same results as the nodes in separate processes
(``tests/test_composed.py``).

Run: ``composed [--nodes plant_node,controller_node,ilc_supervisor] --ros-args
--params-file emv_bringup/config/hoffmann2003.yaml -p cycles:=100``.  The
parameter files are those of the multi-process run (one section per node
name); a ``-p name:=value`` goes to every node that declares ``name``.  Exits
when the supervisor's cycles are done or, without a supervisor, when the
controller has run its ``auto_cycles`` (exit code 2 for a bad parameter).
"""

import argparse
import sys

from emv_common import lockstep
from emv_common.node_tools import run_nodes
from emv_common.schema import MEASUREMENT, VOLTAGE_COMMAND
from emv_controller.controller_node import ControllerNode
from emv_ilc.ilc_supervisor_node import SupervisorNode, finished, report_on_exit
from emv_plant.plant_node import PlantNode

__all__ = ['COMPONENTS', 'main']


def _auto_done(node):
    return node.loop.auto_done


#: node name -> (class, until, on_exit), in creation order
COMPONENTS = {
    'plant_node': (PlantNode, None, PlantNode.report),
    'controller_node': (ControllerNode, None, None),
    'ilc_supervisor': (SupervisorNode, finished, report_on_exit),
}


def main(args=None):
    """Entry point of the ``composed`` executable."""
    argv = sys.argv[1:] if args is None else list(args)
    ours = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    ap = argparse.ArgumentParser(prog='composed', description=__doc__.split('\n\n')[0])
    ap.add_argument('--nodes', default=','.join(COMPONENTS),
                    help='comma-separated nodes to run (default: all three)')
    opts = ap.parse_args(ours)
    names = opts.nodes.split(',')
    unknown = set(names) - set(COMPONENTS)
    if unknown or not names:
        ap.error(f"--nodes: unknown {', '.join(sorted(unknown))}; choose from "
                 f"{', '.join(COMPONENTS)}")
    if 'plant_node' in names and 'controller_node' in names:
        # the lock-step pair hands its samples over in the loop (still on DDS for others)
        lockstep.intra_process(MEASUREMENT.topic, VOLTAGE_COMMAND.topic)
    components = []
    for name in COMPONENTS:       # always in creation order
        if name in names:
            cls, until, on_exit = COMPONENTS[name]
            if name == 'controller_node' and 'ilc_supervisor' not in names:
                until = _auto_done
            components.append((cls, until, on_exit))
    return run_nodes(components, ['composed'] + argv[len(ours):])


if __name__ == '__main__':
    sys.exit(main())
