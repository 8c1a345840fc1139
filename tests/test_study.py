"""Studies on Dask (emv_bringup.study): the grid, the figures of a run, a
local study that resumes, and the cluster path: a separate scheduler's
address, results equal to the in-process run bit for bit, and a worker
killed mid-study."""

import json
import os
import signal
import threading
import time

import pytest

from emv_bringup.study import execute, figures, grid, key, load, run_study, write_outputs


def short(**kw):
    """Runs of 4 cycles, inner loop alone: seconds each."""
    return grid(['lqr'], ['hoffmann2003'], ['none'], cycles=4, **kw)


def test_the_grid_is_every_combination_with_a_key_per_configuration():
    configs = grid(['lqr', 'posflux'], ['hoffmann2003'], ['best', 'none'], cycles=10,
                   signs=(1.0, -1.0), seeds=3, scales={'mass': [0.8, 1.2]})
    assert len(configs) == 2 * 2 * 2 * 3 * 2
    assert len({key(c) for c in configs}) == len(configs)
    assert key(dict(configs[0])) == key(configs[0])
    assert {c['mass_scale'] for c in configs} == {0.8, 1.2}
    assert {c['damping_scale'] for c in configs} == {1.0}
    with pytest.raises(ValueError, match="unknown scale.*friction"):
        grid(['lqr'], ['hoffmann2003'], scales={'friction': [2.0]})
    # NAME@SETTING pairs a controller with one setting (clf has no ILC design)
    paired = grid(['lqr', 'clf@none'], ['hoffmann2003'], ['best', 'paper'])
    assert [(c['controller'], c['ilc_settings']) for c in paired] == [
        ('lqr', 'best'), ('lqr', 'paper'), ('clf', 'none')]
    with pytest.raises(ValueError, match="unknown ILC setting.*bset"):
        grid(['lqr@bset'], ['hoffmann2003'])


def cycle(c, v, landed=True):
    return {'cycle': c, 'landed': landed, 'contact_velocity': v, 'travel_time': 4e-3,
            'recovered': not landed}


def test_the_soft_share_counts_iterations_21_on_of_each_direction():
    # 200 cycles = 100 iterations per direction; cycles 0-39 are iterations 1-20
    cycles = [cycle(c, 0.5 if c < 40 else (0.05 if c % 4 else 0.2)) for c in range(200)]
    f = figures(cycles)
    assert f['soft_share'] == pytest.approx(120 / 160)   # one in four judged cycles hard
    assert f['misses'] == 0 and f['median_speed'] == 0.05
    cycles[50] = cycle(50, None, landed=False)
    assert figures(cycles)['misses'] == 1 and figures(cycles)['recoveries'] == 1


@pytest.mark.slow
def test_a_local_study_stores_every_run_resumes_and_writes_its_tables(tmp_path):
    configs = short(scales={'mass': [0.9, 1.1]})
    assert run_study(configs, tmp_path, workers=2) == (2, 0)
    assert run_study(configs, tmp_path, workers=2) == (0, 0)   # resumed: nothing to do
    rows = write_outputs(configs, tmp_path)
    assert all(result for _, result, _ in rows)
    runs = (tmp_path / 'runs.csv').read_text().splitlines()
    events = (tmp_path / 'events.csv').read_text().splitlines()
    assert len(runs) == 1 + 2 and len(events) == 1 + 2 * 4
    assert (tmp_path / 'histograms.png').exists() and (tmp_path / 'learning_curves.png').exists()


@pytest.mark.slow
def test_the_cluster_path_equals_the_in_process_run_and_survives_a_killed_worker(tmp_path):
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        configs = short(scales={'mass': [0.9, 1.0, 1.1, 1.2]})
        assert run_study(configs, tmp_path / 'a', scheduler=address) == (4, 0)
        for c, result, _ in load(configs, tmp_path / 'a'):
            assert json.dumps(result['cycles']) == json.dumps(execute(c)['cycles'])

        configs = short(scales={'damping': [1.0, 1.5, 2.0, 2.5]}, seeds=2)
        out = tmp_path / 'b'
        outcome = []
        study = threading.Thread(target=lambda: outcome.append(
            run_study(configs, out, scheduler=address)))
        study.start()
        with Client(address) as client:
            pids = list(client.run(os.getpid).values())
            end = time.monotonic() + 120
            while not list((out / 'runs').glob('*.json')) and time.monotonic() < end:
                time.sleep(0.05)
            os.kill(pids[0], signal.SIGKILL)   # its nanny starts a new one
            study.join(timeout=300)
        assert outcome == [(8, 0)]
        assert all(result for _, result, _ in load(configs, out))
