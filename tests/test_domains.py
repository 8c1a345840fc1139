"""Domain ids: no two live claims share one, a given-back id rests, a dead owner's is freed."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from emv_common import domains


def _parent(pid):
    """The parent pid of ``pid`` (None once it is gone)."""
    try:   # /proc/<pid>/stat: pid (comm) state ppid ...; comm may hold spaces
        return int(Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


@pytest.fixture
def pool(tmp_path, monkeypatch):
    """A claim folder of the test's own, and of the processes running on a domain
    only the test's children: the tests claim the whole pool, and a bench
    running beside them on the machine would hold some of its ids."""
    monkeypatch.setenv('EMV_DOMAIN_DIR', str(tmp_path))
    scan, me = domains._domains_in_use, os.getpid()

    def children_only():
        found = {d: [p for p in pids if _parent(p) == me] for d, pids in scan().items()}
        return {d: pids for d, pids in found.items() if pids}
    monkeypatch.setattr(domains, '_domains_in_use', children_only)
    return tmp_path


def test_live_claims_never_share_an_id(pool):
    got = [domains.claim() for _ in domains.POOL]
    assert sorted(got) == sorted(domains.POOL)
    with pytest.raises(RuntimeError, match='no free ROS_DOMAIN_ID'):
        domains.claim()


def test_a_given_back_id_rests_for_the_cooldown(pool, monkeypatch):
    first = domains.claim()
    domains.release(first)
    others = [domains.claim() for _ in range(len(domains.POOL) - 1)]
    assert first not in others
    with pytest.raises(RuntimeError):
        domains.claim()          # the only one left is cooling down
    monkeypatch.setattr(domains, 'COOLDOWN', 0.0)
    assert domains.claim() == first


def test_a_dead_owners_claim_is_given_back_when_found(pool, monkeypatch):
    dead = subprocess.run([sys.executable, '-c', 'import os; print(os.getpid())'],
                          capture_output=True, text=True, check=True)
    for domain in domains.POOL:      # a crashed run held them all
        (pool / str(domain)).write_text(dead.stdout.strip())
    monkeypatch.setattr(domains, 'COOLDOWN', 0.0)
    # found dead on this pass (given back now, the cool-down runs from here) ...
    with pytest.raises(RuntimeError):
        domains.claim()
    # ... and free on the next
    assert domains.claim() in domains.POOL


def test_command_line_claims_for_the_named_process(pool):
    r = subprocess.run([sys.executable, '-m', 'emv_common.domains', 'claim', '--pid', '1'],
                       capture_output=True, text=True, check=True)
    domain = int(r.stdout)
    assert domain in domains.POOL and (pool / str(domain)).read_text() == '1'


def test_an_id_a_living_process_runs_on_is_not_handed_out(pool, monkeypatch):
    import time
    monkeypatch.setattr(domains, 'COOLDOWN', 0.0)
    first = domains.claim()
    domains.release(first)
    env = dict(os.environ, ROS_DOMAIN_ID=str(first))
    node = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'], env=env)
    try:
        deadline = time.monotonic() + 10.0
        while node.pid not in domains.holders(first) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.pid in domains.holders(first)
        others = [domains.claim() for _ in range(len(domains.POOL) - 1)]
        assert first not in others            # a left-behind node still runs on it
        with pytest.raises(RuntimeError, match='in use'):
            domains.claim()
    finally:
        node.kill()
        node.wait()
    assert domains.holders(first) == []
    assert domains.claim() == first
