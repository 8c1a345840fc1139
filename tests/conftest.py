"""Shared fixtures: a private rclpy Context on its own ROS_DOMAIN_ID per test.

Isolation of test runs.  No test may see another run's DDS participants, nor
a participant an earlier test of this run left behind.  Two things give that:

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (set here for this process and
  every child it starts): discovery never leaves the host, so a run on
  another machine of the network is invisible.
* Domain ids from :mod:`emv_common.domains`: each test claims an id that no
  concurrent run on this host holds and that nobody gave back in the last
  30 s.  A random id, as before, was reused by a run started shortly after
  another one, whose SIGKILLed nodes stay in discovery until their lease
  ends (FastDDS: 20 s): a supervisor test then counted a stale controller
  and resynchronised (the known flake of test_supervisor_node).  The
  claim is given back when the test ends and rests 30 s before reuse.
* A test leaves no process behind.  When it ends, every process still
  running on its domain gets 10 s to exit and is then stopped, and the test
  is reported with a warning naming what it left (such a node, alive past
  the cool-down, once met the next test on the reused id).
* A test leaves no node behind in this process either.  A node that is
  never destroyed keeps its context's DDS participant alive, and so keeps
  announcing on the domain after ``rclpy.try_shutdown`` (the participant
  goes with the context's last node, not with the shutdown).  No
  environment shows it, so the claim check above cannot see it: a
  ``run_testbench`` test on the reused id once found a plant_node whose
  pid was pytest's own.  When a test ends, every node of a context already
  shut down is destroyed, then that context (``ros_context`` shuts its
  context down first).

Ctrl-C reaches the children.  A suite started in the background of a
non-interactive shell (``cmd &``) inherits SIGINT ignored, and so would
every process a test starts: ``run_testbench.sh`` cannot trap an ignored
signal (bash), so the tests of its Ctrl-C handling saw a run end with 0
or 1 instead of 130.  A Python handler here makes the children start with
SIGINT at its default.
"""

import gc
import os
import signal
import sys
import time
import warnings

import pytest

from emv_common import domains

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _command(pid):
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as f:
            return f.read().replace(b'\0', b' ').decode(errors='replace').strip()
    except OSError:
        return '?'


def _stop_leftovers(domain, nodeid, grace=10.0):
    """Give the processes still on ``domain`` ``grace`` s, then stop them; warn."""
    deadline = time.monotonic() + grace
    left = domains.holders(domain)
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = domains.holders(domain)
    if not left:
        return
    names = [f'{pid} {_command(pid)[:120]}' for pid in left]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in left:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        time.sleep(2.0)
        left = domains.holders(domain)
        if not left:
            break
    warnings.warn(f'{nodeid} left {len(names)} process(es) running on ROS domain {domain} '
                  f'{grace:.0f} s after it ended (stopped now): ' + '; '.join(names))


def _destroy_nodes():
    """Destroy this process's nodes whose context was shut down, then those contexts."""
    if 'rclpy' not in sys.modules:
        return
    from rclpy._rclpy_pybind11 import InvalidHandle
    from rclpy.node import Node

    def dead(ctx):
        try:
            return not ctx.ok()
        except InvalidHandle:            # destroyed already
            return True
    gc.collect()
    contexts = []
    for obj in gc.get_objects():
        if isinstance(obj, Node) and dead(obj.context):
            try:
                obj.destroy_node()
            except InvalidHandle:        # destroyed already
                pass
            contexts.append(obj.context)
    for ctx in contexts:
        ctx.destroy()                    # a second destroy is a no-op


@pytest.fixture
def ros_domain(request):
    """A ROS_DOMAIN_ID no concurrent or recent run uses (for child processes)."""
    domain = domains.claim()
    yield domain
    _destroy_nodes()
    _stop_leftovers(domain, request.node.nodeid)
    domains.release(domain)


@pytest.fixture
def ros_context(ros_domain):
    """An initialised rclpy Context on the test's own domain id."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    rclpy.try_shutdown(context=ctx)     # its nodes go in ros_domain's teardown


def jacobian(f, x, steps):
    """Central-difference Jacobian of ``f`` at ``x`` (rows: outputs)."""
    cols = []
    for j, h in enumerate(steps):
        xp, xm = list(x), list(x)
        xp[j] += h
        xm[j] -= h
        cols.append([(a - b) / (2.0 * h) for a, b in zip(f(xp), f(xm))])
    return [list(r) for r in zip(*cols)]
