"""Shared fixtures: a private rclpy Context on its own ROS_DOMAIN_ID per test."""

import os
import random

import pytest

# a run-specific range, so parallel runs on one machine do not cross-talk
_rng = random.Random(os.getpid())
_BASE = 1 + _rng.randrange(0, 100)
_next = iter(range(_BASE, 230))


@pytest.fixture
def ros_domain():
    """A ROS_DOMAIN_ID no other test of this run uses (for child processes)."""
    return next(_next)


@pytest.fixture
def ros_context():
    """An initialised rclpy Context with a domain id no other test uses."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx, domain_id=next(_next))
    yield ctx
    rclpy.try_shutdown(context=ctx)


def jacobian(f, x, steps):
    """Central-difference Jacobian of ``f`` at ``x`` (rows: outputs)."""
    cols = []
    for j, h in enumerate(steps):
        xp, xm = list(x), list(x)
        xp[j] += h
        xm[j] -= h
        cols.append([(a - b) / (2.0 * h) for a, b in zip(f(xp), f(xm))])
    return [list(r) for r in zip(*cols)]
