"""One lock-step run of the bench without DDS: plant, controller and supervisor
cores in one loop, in the order the nodes run them (no ROS needed to run it,
only to import the parameter specs).

:func:`run` takes a :class:`RunConfig` and returns the per-event table: one
dict per cycle with the fields of /emv/cycle_metrics (as summary.json has
them), exactly what ``run_testbench.sh`` gives for the same configuration
(``tests/test_run.py`` compares them event by event).  The node graph's
order, reproduced here:

* the plant publishes sample ``n``; the controller answers it (holding, or
  running an event) and the plant integrates one sample;
* when an event's record is out, the plant waits at the next sample while
  the supervisor ingests the record (metrics from the plant's contacts and
  seats, learning), applies the gas force of the next cycle, hands the
  learned feedforward over and commands the next release ``dwell`` samples
  after the record's last sample.

Parameters are the nodes' own: the model's configuration file of
emv_bringup (``config/<model>.yaml``) overridden by the configuration's
options, checked by each node's specs.
"""

import logging
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from emv_common.parameters import check_specs
from emv_controller.inner_loop import InnerLoop
from emv_ilc.supervisor import Supervisor
from emv_plant.parameters import check
from emv_plant.plant import Plant

__all__ = ['RunConfig', 'node_parameters', 'run']

_CONFIG = Path(__file__).resolve().parent / 'config'
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunConfig:
    """One run: what ``run_testbench.sh`` takes as options.

    ``plant``, ``controller_options`` and ``supervisor`` are further node
    parameters (name -> value) on top of the model's configuration file.
    """

    controller: str = 'lqr'
    model: str = 'hoffmann2003'
    cycles: int = 40
    ilc: bool = True
    ilc_settings: str = 'best'
    gas_force_step: float = 0.0
    gas_force_sign: float = 1.0
    noise: bool = False
    seed: int = 0
    plant: dict = field(default_factory=dict)
    controller_options: dict = field(default_factory=dict)
    supervisor: dict = field(default_factory=dict)


def _config_file(model):
    """The model's configuration: installed share folder, else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        path = Path(get_package_share_directory('emv_bringup')) / 'config' / f'{model}.yaml'
    except (ImportError, LookupError):
        path = _CONFIG.parent.parent / 'config' / f'{model}.yaml'
    if not path.exists():
        raise ValueError(f"no configuration for model '{model}' ({path})")
    return yaml.safe_load(path.read_text())


def node_parameters(config):
    """``{node: checked parameters}`` of plant_node, controller_node and
    ilc_supervisor for ``config``, as the node graph would have them."""
    from emv_controller.controller_node import PARAMETERS as CONTROLLER
    from emv_ilc.ilc_supervisor_node import PARAMETERS as SUPERVISOR
    files = _config_file(config.model)

    def params(node, overrides):
        return dict(files.get(node, {}).get('ros__parameters', {}), **overrides)
    plant = check(params('plant_node', dict(
        {'sensor_noise': config.noise, 'seed': config.seed}, **config.plant)))
    controller = check_specs(CONTROLLER, params('controller_node', dict(
        {'controller': config.controller}, **config.controller_options)))
    supervisor = check_specs(SUPERVISOR, params('ilc_supervisor', dict(
        {'controller': config.controller, 'cycles': config.cycles, 'ilc': config.ilc,
         'ilc_settings': config.ilc_settings, 'gas_force_step': config.gas_force_step,
         'gas_force_sign': config.gas_force_sign}, **config.supervisor)))
    return {'plant_node': plant, 'controller_node': controller, 'ilc_supervisor': supervisor}


def _seat(initial_state):
    return 1 if initial_state == 'closed' else -1


def run(config, on_cycle=None):
    """Run ``config``; the list of per-cycle metrics dicts (summary.json's ``cycles``).

    ``on_cycle(metrics)`` is called after every cycle (progress).
    """
    p = node_parameters(config)
    pp, pc, ps = p['plant_node'], p['controller_node'], p['ilc_supervisor']
    plant = Plant(pp)
    # the controller node's own design (on the nominal model, never the plant's
    # instance; compiled kernels where the core has them and `compiled` is on)
    runner = InnerLoop(pc, lambda level, text: _log.log(getattr(logging, level.upper()),
                                                        text)).runner
    learners = {}
    if ps['ilc']:
        from emv_ilc.learners import make_learners
        learners = make_learners(ps, ps['supply_voltage'] or plant.model.default_supply)
    sup = Supervisor(ps['cycles'], -_seat(ps['initial_state']),
                     round(ps['dwell'] / ps['sample_time']), ps['sample_time'],
                     ps['supply_voltage'] or plant.model.default_supply, learners,
                     ps['gas_force_step'], ps['gas_force_every'], ps['gas_force_sign'],
                     ps['gas_force_max'])
    sim = plant.sim
    truth = deque([(sim.t, float(sim.seat))], maxlen=200000)
    contacts = deque(maxlen=1000)
    m = plant.measurement()
    runner.resync(m[2])
    pending, record = None, None
    while True:
        if pending is None and not runner.busy:
            if record is not None:
                metrics = sup.record(record.header(), record.rows, list(contacts), list(truth))
                record = None
                if on_cycle is not None and metrics is not None:
                    on_cycle(metrics)
            if sup.done:
                return sup.results
            event = sup.next_event
            if truth[-1][1] == event:
                event = sup.next_event = -event    # already there: the other way
            if ps['gas_force_step']:
                sim.gas_force_peak = sup.gas_force_peak()
            try:
                ff = sup.feedforward(event)
            except ValueError:       # never released: the controller keeps its own
                ff = None
            if ff is not None:
                runner.set_feedforward(event, *ff)
            pending = sup.next_command()
        n = int(m[0])
        if pending is not None and n >= pending[2] and not runner.busy:
            runner.command(pending[0], pending[1], n)
            pending = None
        (u_l, u_u), done = runner.step(n, *m[1:])
        if done is not None:
            record = done
        for c in plant.command(float(n), u_l, u_u):
            contacts.append((c.t, c.v, float(c.seat)))
        truth.append((sim.t, float(sim.seat)))
        m = plant.measurement()

