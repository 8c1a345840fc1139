"""What every node of the graph does the same way: declare its parameter specs
and run as an executable."""

import math
import signal
import sys
import time
from collections import Counter

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException

from emv_common import lockstep

__all__ = ['declare_specs', 'emit', 'leveled_log', 'run_hardware_node', 'run_node', 'run_nodes',
           'wall_timer']


def wall_timer(node, period, callback):
    """A timer of ``node`` on the steady clock.

    Timeouts, watchdogs and polling must not follow ROS time: with
    ``use_sim_time`` it is the plant's /clock, which stops between lock-step
    events and jumps when a plant restarts.
    """
    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def emit(logger, level, text):
    """``text`` on ``logger`` at ``level`` ('error', 'warning' or 'info').  One line
    per level: rclpy fixes a call site's severity at its first call and raises
    ``ValueError`` if the same line logs another one later."""
    if level == 'error':
        logger.error(text)
    elif level == 'warning':
        logger.warning(text)
    else:
        logger.info(text)


def leveled_log(node, throttle, sink=None, clock=time.monotonic):
    """``log(level, text, key=None)`` for a ROS-free core or a node's rejection
    path: 'warning' or 'error' on ``node``'s logger, one line per level and
    ``key`` (a kind of line, such as a rejection's cause) per ``throttle`` s;
    the next line shown of that kind names how many were held back.

    Throttled here, not by rclpy: its logger reads the caller's frame
    (``inspect.getframeinfo``, the source file included) before its throttle
    decides, about 2 ms a call on this machine, 20 samples of a 10 kHz loop.
    ``sink(level, text)`` takes the lines that pass (default: :func:`emit`
    them now); a real-time thread hands them to another thread.  ``clock``:
    seconds, monotonic.
    """
    logger = node.get_logger()
    sink = sink or (lambda level, text: emit(logger, level, text))
    shown, held = {}, Counter()

    def log(level, text, key=None):
        now, kind = clock(), (level, key)
        if now - shown.get(kind, -math.inf) < throttle:
            held[kind] += 1
            return
        shown[kind] = now
        if held[kind]:
            text += f' ({held.pop(kind)} more {level} lines held back since the last)'
        sink(level, text)
    return log


def declare_specs(node, specs, runtime=()):
    """Declare ``specs`` on ``node`` (read-only unless named in ``runtime``) and
    return ``{name: value}`` as given by defaults and overrides (unchecked)."""
    for spec in specs:
        node.declare_parameter(spec.name, spec.default, ParameterDescriptor(
            description=f'{spec.description}; allowed: {spec.allowed}',
            read_only=spec.name not in runtime, dynamic_typing=True))
    return {s.name: node.get_parameter(s.name).value for s in specs}


def run_node(make_node, args=None, until=None, on_exit=None):
    """``main()`` of a node executable: :func:`run_nodes` with one node."""
    return run_nodes([(make_node, until, on_exit)], args)


def _terminate(signum, frame):
    raise KeyboardInterrupt   # unwinds the spin loop: the hardware safe in shutdown()


def run_hardware_node(cls, args=None):
    """``main()`` of a node that holds hardware (``driver_node``, ``realtime_loop``):
    SIGINT and SIGTERM unwind the spin loop, ``node.shutdown()`` runs at every
    end, and the run stops (exit code 1) once ``node.failure`` is set."""
    def make():
        # after rclpy.init, replacing its handlers: they shut the context down under
        # the spinning executor, which may then raise instead of returning
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _terminate)
        return cls()

    return run_node(make, args, until=lambda node: node.failure is not None,
                    on_exit=lambda node: node.shutdown())


def run_nodes(components, args=None):
    """``main()`` of an executable running one or more nodes in one process.

    ``components`` holds ``(make_node, until, on_exit)`` per node.  The nodes
    are created in that order; a ``ValueError`` (a bad parameter) is printed
    as one line and gives exit code 2, with nothing started.  All nodes are
    spun by one loop (:func:`emv_common.lockstep.spin`: the fast lock-step
    loop, or the stock executor) until shutdown (Ctrl-C, SIGTERM) or until
    one ``until(node)`` is true; each ``on_exit(node)`` runs, in order, before
    the nodes are destroyed.  ``until`` and ``on_exit`` may be None.  The exit
    code is 1 when a node's ``failure`` attribute is set (not None) at the end.
    """
    rclpy.init(args=args)
    nodes = []
    try:
        for make_node, _, _ in components:
            nodes.append(make_node())
    except ValueError as err:
        print(f'{sys.argv[0].rsplit("/", 1)[-1]}: {err}', file=sys.stderr)
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        return 2
    stops = [(until, node) for (_, until, _), node in zip(components, nodes) if until]
    if len(stops) == 1:      # (checked after every callback: the common case kept cheap)
        stop, stop_node = stops[0]
        done = lambda: stop(stop_node)    # noqa: E731
    else:
        done = (lambda: any(until(node) for until, node in stops)) if stops else None
    try:
        lockstep.spin(nodes, nodes[0].context, done)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            for (_, _, on_exit), node in zip(components, nodes):
                if on_exit is not None:
                    on_exit(node)
        finally:
            failed = any(getattr(node, 'failure', None) is not None for node in nodes)
            for node in nodes:
                node.destroy_node()
            rclpy.try_shutdown()
    return 1 if failed else 0
