"""Domain ids: no two live claims share one, a given-back id rests, a dead owner's is freed."""

import subprocess
import sys

import pytest

from emv_common import domains


@pytest.fixture
def pool(tmp_path, monkeypatch):
    monkeypatch.setenv('EMV_DOMAIN_DIR', str(tmp_path))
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
    import os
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
