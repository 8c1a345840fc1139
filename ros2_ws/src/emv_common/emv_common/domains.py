"""ROS_DOMAIN_IDs that no concurrent or recent run on this host uses (no ROS).

A test, a fault drill or a bench run claims a domain id for as long as its
owner process lives; other runs on the host never get it meanwhile, nor for
:data:`COOLDOWN` seconds after it was given back.  The cool-down is what a
random id cannot give: a SIGKILLed node stays in DDS discovery until its
lease ends (FastDDS's default participant lease is 20 s), so a run that
reuses its domain at once sees the dead run's endpoints (a supervisor
counted a stale controller and resynchronised).

Claims are files ``<id>`` in :func:`claim_dir` holding the owner's pid;
one lock file serialises claiming.  A claim whose owner died without
giving it back counts as given back when it is first found dead (the
cool-down runs from then).  A given-back id is not free either while
any living process on this host still runs on it (``ROS_DOMAIN_ID`` in its
environment, read from ``/proc``): a node a run left behind outlives its
owner's claim, and a run on the reused id would see its endpoints (a
supervisor found a plant_node of another model).  The cool-down then runs
from the last time such a process was seen.  The pool is the ids whose DDS ports stay clear
of Linux's ephemeral port range (ROS 2's "domain ID" guidance: 0-101 and
215-232); 0 is left to whatever runs on the default domain.

Command line (for shell scripts): ``python -m emv_common.domains claim
--pid PID`` prints an id claimed for process PID.
"""

import argparse
import fcntl
import os
import random
import sys
import tempfile
import time
from pathlib import Path

__all__ = ['COOLDOWN', 'POOL', 'claim', 'claim_dir', 'holders', 'release']

#: domain ids handed out
POOL = tuple(range(1, 102)) + tuple(range(215, 233))
#: seconds a given-back id rests before it is handed out again
COOLDOWN = 30.0
_RELEASED = 'released'


def claim_dir():
    """Folder of the claim files (``EMV_DOMAIN_DIR``, default in the temp folder)."""
    path = Path(os.environ.get('EMV_DOMAIN_DIR') or Path(tempfile.gettempdir()) / 'emv_domains')
    path.mkdir(parents=True, exist_ok=True)
    return path


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _domains_in_use():
    """{domain id: [pid, ...]} of the living processes whose environment sets one.

    Read from ``/proc/<pid>/environ`` (the environment a process was started
    with, which is what rclpy reads); processes of other users are unreadable
    and skipped.
    """
    found = {}
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            env = (entry / 'environ').read_bytes()
        except OSError:
            continue
        for var in env.split(b'\0'):
            if var.startswith(b'ROS_DOMAIN_ID='):
                try:
                    found.setdefault(int(var[14:]), []).append(int(entry.name))
                except ValueError:
                    pass
                break
    return found


def holders(domain):
    """Pids of the living processes on this host started on ``domain``."""
    return sorted(_domains_in_use().get(int(domain), []))


def _free(path, now, in_use=()):
    """True when the claim file ``path`` may be taken over now.

    ``in_use``: the domain ids some living process runs on.
    """
    try:
        text = path.read_text().strip()
        mtime = path.stat().st_mtime
    except FileNotFoundError:
        text, mtime = _RELEASED, now - COOLDOWN
    if text != _RELEASED:
        try:
            owner = int(text)
        except ValueError:
            owner = None
        if owner is not None and _alive(owner):
            return False
        path.write_text(_RELEASED)       # died holding it: given back now
        return False
    if int(path.name) in in_use:
        path.write_text(_RELEASED)       # a process still runs on it: cool down from now
        return False
    return now - mtime >= COOLDOWN


def claim(pid=None):
    """Claim a domain id for process ``pid`` (default: this one) and return it.

    Raises RuntimeError when every id of the pool is in use or cooling down.
    """
    pid = os.getpid() if pid is None else int(pid)
    folder = claim_dir()
    start = random.Random(pid ^ time.monotonic_ns()).randrange(len(POOL))
    with open(folder / 'lock', 'a') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        now = time.time()
        in_use = _domains_in_use()
        for j in range(len(POOL)):
            domain = POOL[(start + j) % len(POOL)]
            path = folder / str(domain)
            if _free(path, now, in_use):
                path.write_text(str(pid))
                return domain
    raise RuntimeError(f'no free ROS_DOMAIN_ID: all {len(POOL)} of the pool are claimed, in '
                       f'use or cooling down ({COOLDOWN:.0f} s) in {folder}')


def release(domain):
    """Give ``domain`` back (it rests :data:`COOLDOWN` seconds before reuse)."""
    folder = claim_dir()
    with open(folder / 'lock', 'a') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        (folder / str(int(domain))).write_text(_RELEASED)


def main(argv=None):
    """``python -m emv_common.domains claim [--pid PID]`` prints a claimed id."""
    ap = argparse.ArgumentParser(prog='python -m emv_common.domains', description=__doc__.split(
        '\n')[0])
    ap.add_argument('action', choices=['claim', 'release'])
    ap.add_argument('--pid', type=int, help='owner process of the claim (default: the parent)')
    ap.add_argument('--domain', type=int, help='the id to release')
    a = ap.parse_args(argv)
    if a.action == 'release':
        if a.domain is None:
            ap.error('release needs --domain')
        release(a.domain)
        return 0
    try:
        print(claim(a.pid if a.pid is not None else os.getppid()))
    except RuntimeError as err:
        print(f'emv_common.domains: {err}', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
