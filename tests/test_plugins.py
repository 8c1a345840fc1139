"""Controller cores from outside this repository (emv_controller.interface,
emv_controller.registry): the built-ins are registered cores, a name or an
import path finds one, the template package goes from a copy to a scorecard
and a run through the nodes, a broken core is named and leaves the graph
safe, and the scorecard writes docs/controllers.md's comparison tables."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from emv_bringup import scorecard
from emv_bringup.startup_check import CASES as BUILTINS   # each on a model of its paper
from emv_common.parameters import check_specs
from emv_controller.inner_loop import InnerLoop, PARAMETERS
from emv_controller.interface import ControllerCore, LearnableCore
from emv_controller.registry import builtins, find_core, make_controller
from emv_plant.models import make_model

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_testbench.sh'
TEMPLATE = ROOT / 'docs' / 'examples' / 'emv_pd_controller'
BROKEN = textwrap.dedent("""
    from emv_controller.base import EventController

    class Raises(EventController):
        name, reference = 'raises', 'a test'

        def __init__(self, model, sample_time, supply_voltage):
            raise ZeroDivisionError('the design divides by zero')

    class ReturnsNaN(EventController):
        name, reference = 'nan', 'a test'

        def start(self, feedforward=None):
            self.phase = 'release'

        def update(self, sample):
            return float('nan'), 0.0

    class NoUpdate:
        name, reference = 'no_update', 'a test'

        def start(self, feedforward=None):
            pass
""")


@pytest.fixture
def broken(tmp_path, monkeypatch):
    """A module ``broken_cores`` with broken cores, importable here and in the nodes."""
    (tmp_path / 'broken_cores.py').write_text(BROKEN)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv('PYTHONPATH', f"{tmp_path}:{os.environ.get('PYTHONPATH', '')}")
    return tmp_path


def run_testbench(tmp_path, domain, *args):
    out = tmp_path / f'run{len(list(tmp_path.glob("run*")))}'
    r = subprocess.run(['bash', str(SCRIPT), '--no-ilc', '--out', str(out), *args],
                       env=dict(os.environ, ROS_DOMAIN_ID=str(domain)), capture_output=True,
                       text=True, timeout=600)
    return r, out


@pytest.mark.parametrize('name', sorted(BUILTINS))
def test_the_builtins_are_registered_cores_of_the_interface(name):
    model = make_model(BUILTINS[name][0])
    core = make_controller(name, model, 1.0e-4, model.default_supply)
    assert isinstance(core, ControllerCore) and core.name == name
    assert isinstance(core, LearnableCore) == BUILTINS[name][1]
    assert builtins() == sorted(BUILTINS)


def test_an_unknown_name_gets_one_line_listing_what_is_available():
    with pytest.raises(ValueError) as err:
        check_specs(PARAMETERS, {'controller': 'lqrr'})
    assert str(err.value) == ("unknown controller 'lqrr'; available: clf, flatness, lqr, pi, "
                              "posflux (or package.module:Class)")


def test_an_import_path_names_a_class_and_a_broken_one_is_named(broken):
    assert find_core('emv_controller.clf:SontagController').name == 'clf'
    model = make_model('hoffmann2003')
    with pytest.raises(ValueError, match="controller 'broken_cores:Raises' failed in its "
                                         "design: ZeroDivisionError: the design divides"):
        make_controller('broken_cores:Raises', model, 1.0e-4, 200.0)
    with pytest.raises(ValueError, match="controller 'broken_cores:NoUpdate' .* lacks update"):
        find_core('broken_cores:NoUpdate')
    with pytest.raises(ValueError, match="'no_such_module:Core' cannot be loaded: "
                                         "ModuleNotFoundError"):
        find_core('no_such_module:Core')


def test_a_core_returning_nan_gets_coils_off_and_the_recovery_takes_over(broken):
    p = check_specs(PARAMETERS, {'controller': 'broken_cores:ReturnsNaN',
                                 'model': 'hoffmann2003', 'auto_cycles': 1})
    logged = []
    loop = InnerLoop(p, lambda level, text: logged.append((level, text)))
    y_seat = loop.runner.core.model.y_seat
    m = (0.0, 0.0, y_seat, 0.0, 0.0, 0.0, 0.0)   # n, t, y, i_l, i_u, phi_l, phi_u: seated
    loop.check(m)
    loop.resync(y_seat)
    (u_l, u_u), _ = loop.step(m)
    assert (u_l, u_u) == (0.0, 0.0)
    assert loop.rejected['controller_error'] == 1
    assert logged[-1][0] == 'error' and "controller 'broken_cores:ReturnsNaN' failed at " \
        'sample 0: FloatingPointError: non-finite voltages (nan, 0.0)' in logged[-1][1]
    assert loop.runner.record.recover_index == 1   # the recovery catches from the next sample


@pytest.mark.slow
def test_the_template_goes_from_a_copy_to_a_scorecard_and_a_run(tmp_path, ros_domain):
    """The commands of docs/writing_a_controller.md, the package installed
    into a folder of its own (removed with tmp_path)."""
    copy, site = tmp_path / 'my_controller', tmp_path / 'site'
    subprocess.run(['cp', '-r', str(TEMPLATE), str(copy)], check=True)
    subprocess.run([sys.executable, '-m', 'pip', 'install', '-q', '--no-deps',
                    '--no-build-isolation', '--target', str(site), str(copy)], check=True,
                   capture_output=True)
    env = dict(os.environ, PYTHONPATH=f"{site}:{os.environ.get('PYTHONPATH', '')}")
    card = subprocess.run([sys.executable, '-m', 'emv_bringup.scorecard', '--controller', 'pd',
                           '--models', 'hoffmann2003', '--cycles', '4', '--out',
                           str(tmp_path / 'card')], env=env, capture_output=True, text=True)
    assert card.returncode == 0, card.stdout + card.stderr
    data = json.loads((tmp_path / 'card' / 'scorecard.json').read_text())
    assert [r[:3] for r in data['held']] == [['pd', 'hoffmann2003', 'open']]
    assert {r['scenario'] for r in data['runs']} == set(scorecard.RUNS)
    assert all(r['events'] == 4 for r in data['runs'])
    assert (tmp_path / 'card' / 'scorecard.png').stat().st_size > 0
    own = subprocess.run([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
                          str(copy / 'tests')], env=env, capture_output=True, text=True,
                         cwd=tmp_path)
    assert own.returncode == 0, own.stdout + own.stderr
    os.environ['PYTHONPATH'], saved = env['PYTHONPATH'], os.environ.get('PYTHONPATH', '')
    try:
        r, out = run_testbench(tmp_path, ros_domain, '--controller', 'pd', '--cycles', '6')
    finally:
        os.environ['PYTHONPATH'] = saved
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['controller'] == 'pd'
    events = [c['event'] for c in summary['cycles']]
    assert [c['cycle'] for c in summary['cycles']] == list(range(6))
    assert events.count('open') == 3 and events.count('close') == 3


def test_the_scorecard_writes_the_comparison_tables_of_docs_controllers(tmp_path, capsys):
    assert scorecard.main(['--controller', 'builtins', '--scenarios', 'release,held']) == 0
    out = capsys.readouterr().out
    doc = (ROOT / 'docs' / 'controllers.md').read_text()
    tables = [part.split('\n\n', 1)[1] for part in out.strip().split('## ')[1:]]
    assert len(tables) == 2
    for table in tables:
        assert table.strip() in doc


def test_the_scorecard_names_an_unknown_core_in_one_line(capsys):
    assert scorecard.main(['--controller', 'lqrr']) == 2
    assert capsys.readouterr().err.startswith("scorecard: unknown controller 'lqrr'; available:")


@pytest.mark.slow
def test_broken_cores_through_the_nodes_are_named_and_the_graph_stays_up(tmp_path, ros_domain,
                                                                         broken):
    r, _ = run_testbench(tmp_path, ros_domain, '--controller', 'broken_cores:Raises',
                         '--cycles', '2')
    assert r.returncode != 0
    assert "controller 'broken_cores:Raises' failed in its design: ZeroDivisionError" in r.stderr
    r, out = run_testbench(tmp_path, ros_domain, '--controller', 'broken_cores:ReturnsNaN',
                           '--cycles', '2')
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / 'summary.json').read_text())
    assert [c['cycle'] for c in summary['cycles']] == [0, 1]   # every event ran
    log = (out / 'logs' / 'controller.log').read_text()
    assert "controller 'broken_cores:ReturnsNaN' failed at sample" in log
