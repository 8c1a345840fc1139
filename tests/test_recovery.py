"""A miss never loses the run: the armature is caught on a seat (emv_controller.recovery)."""

import pytest

from emv_common import wire
from emv_common.schema import FEEDFORWARD, VALVE_COMMAND
from emv_controller.base import EventController, demagnetising_voltage, hold_voltage
from emv_controller.recovery import Recovery
from emv_controller.valve_event import ValveEventRunner
from emv_plant.models import make_model
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator
from test_controller_node import graph
from test_plant_node import spin_until

T = 1.0e-4
# preset (V) so weak the armature turns back far short of the lower seat
_WEAK = {'hoffmann2003': 20.0, 'peterson2006': 2.0, 'chung2007': 1.0}


def _turned_back(model, weak):
    """A simulator whose armature was released from the upper seat onto a weak
    lower coil: after 6 ms it swings back in mid-stroke (the miss)."""
    sim = Simulator(model, T, 'closed', initial_hold_voltage=hold_voltage(model))
    for _ in range(60):
        i_u = model.currents(sim.state)[1]
        sim.step(weak, demagnetising_voltage(model, i_u, model.y_seat - sim.state[0], T,
                                             model.default_supply))
    assert not sim.seat
    return sim


@pytest.mark.parametrize('name', sorted(_WEAK))
@pytest.mark.parametrize('noise', [False, True])
def test_a_missed_armature_is_caught_on_a_seat(name, noise):
    model = make_model(name)
    sim = _turned_back(model, _WEAK[name])
    sensors = Sensors(model, noise, seed=3)
    rc = Recovery(model, T, model.default_supply, hold_voltage(model))
    y = sensors.read(sim.state)[0]
    rc.follow(y, -1)
    rc.observe(y)
    for _ in range(600):
        y, i_l, i_u, _, _ = sensors.read(sim.state)
        sim.step(*rc.step(y, i_l, i_u))
        if rc.seat:
            break
    # on the seat the simulator says, and held there
    assert rc.seat and sim.seat == rc.seat
    # with the hold flux, not the flux of the full-supply pull: the hold
    # voltage keeps it, and the next release starts where a landing's does
    lam = model.fluxes(sim.state)[0 if rc.seat < 0 else 1]
    assert lam == pytest.approx(rc.lam_hold, rel=0.1)
    for _ in range(100):
        y, i_l, i_u, _, _ = sensors.read(sim.state)
        sim.step(*rc.step(y, i_l, i_u))
    assert sim.seat == rc.seat


def test_lost_only_once_the_armature_turns_away():
    model = make_model('hoffmann2003')
    rc = Recovery(model, T, 200.0, 129.0)
    rc.follow(4.0e-3, -1)
    for k in range(40):                  # an approach to the lower seat
        rc.observe(4.0e-3 - k * 0.19e-3)
        assert not rc.lost()
    for k in range(40):                  # back up by 0.4 mm and more: lost
        rc.observe(-3.6e-3 + k * 0.05e-3)
    assert rc.lost()


def test_a_forced_miss_through_the_nodes_is_caught_and_the_run_goes_on(ros_context):
    """A preset of 0 V: the opening falls short.  The event is recorded as a
    miss caught on a seat, and the next event starts from it."""
    (plant, ctrl, lis), ex = graph(ros_context, controller='lqr', estimator='ekf')
    spin_until(ex, lambda: lis.pub_valve.get_subscription_count() >= 1 and
               lis.pub_ff.get_subscription_count() >= 1)
    lis.pub_ff.publish(wire.pack(FEEDFORWARD, (0.0, -1.0), [(0.0,)], []))
    lis.pub_valve.publish(wire.pack(VALVE_COMMAND, (0.0, -1.0, 0.0)))
    spin_until(ex, lambda: len(lis.records) == 1, timeout=60)
    header = lis.records[0][0]
    _, _, _, _, _, _, landed, recover_index, seat, _, _ = header
    assert landed == 0.0 and recover_index > 0 and seat != 0.0
    assert plant.plant.sim.seat == seat and ctrl.runner.recoveries == 1
    event = -seat                         # leave the seat it was caught on, as designed
    lis.pub_ff.publish(wire.pack(FEEDFORWARD, (1.0, event), [], []))
    lis.pub_valve.publish(wire.pack(VALVE_COMMAND, (1.0, event, float(plant.plant.sim.n + 50))))
    spin_until(ex, lambda: len(lis.records) == 2, timeout=60)
    header = lis.records[1][0]
    assert header[1] == event and header[6] == 1.0 and plant.plant.sim.seat == event


class _Landed(EventController):
    """A core that reports a landing from its first sample on."""
    name, reference = 'landed', 'test'

    def __init__(self):
        super().__init__(make_model('hoffmann2003'), T, 200.0)

    def update(self, s):
        self.phase = 'landed'
        return 0.0, 0.0


@pytest.mark.parametrize('y, landed', [(-4.0e-3, True), (-3.5e-3, False)])
def test_a_landing_the_armature_bounced_off_is_a_miss_and_caught(y, landed):
    """A core may hold a landing the armature has bounced off (0.5 mm off the
    seat when its post-landing samples end): the event is then a miss, and the
    recovery catches it; on the seat it is a landing."""
    runner = ValveEventRunner(_Landed(), 1, max_samples=200, post_samples=20)
    runner.command(0, -1, 0)
    record = None
    for n in range(40):
        _, record = runner.step(n, n * T, y, 0.0, 0.0, 0.0, 0.0)
        if record is not None:
            break
    if landed:
        assert record is not None and record.landed and record.recover_index < 0
    else:
        assert runner.busy and runner.record.recover_index == 21
