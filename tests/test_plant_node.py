"""plant_node on the wire, in one process with a test client (no launch files)."""

import math
import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.impl.rcutils_logger import RcutilsLogger
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.schema import CLOCK, MEASUREMENT, PLANT_CONTACT, PLANT_TRUTH, VOLTAGE_COMMAND
from emv_common.wire import EMV_QOS
from emv_plant.parameters import check
from emv_plant.plant import Plant
from emv_plant.plant_node import PlantNode


class Client(Node):
    """Answers each new measurement with ``schedule(n)`` and records everything."""

    def __init__(self, context, schedule):
        super().__init__('test_client', context=context)
        self.schedule = schedule
        self.log = {t: [] for t in (CLOCK, MEASUREMENT.topic, PLANT_TRUTH.topic,
                                    PLANT_CONTACT.topic)}
        self.pub = self.create_publisher(Float64MultiArray, VOLTAGE_COMMAND.topic, EMV_QOS)
        self.create_subscription(Clock, CLOCK, self.log[CLOCK].append, EMV_QOS)
        self.create_subscription(Float64MultiArray, PLANT_TRUTH.topic,
                                 self.log[PLANT_TRUTH.topic].append, EMV_QOS)
        self.create_subscription(Float64MultiArray, PLANT_CONTACT.topic,
                                 self.log[PLANT_CONTACT.topic].append, EMV_QOS)
        self.create_subscription(Float64MultiArray, MEASUREMENT.topic, self.on_meas, EMV_QOS)
        self.answered = -1

    def on_meas(self, msg):
        self.log[MEASUREMENT.topic].append(msg)
        n = msg.data[MEASUREMENT.i_n]
        if self.schedule and n > self.answered:
            self.answered = n
            self.pub.publish(wire.pack(VOLTAGE_COMMAND, (n,) + self.schedule(int(n))))

    def send(self, data, label=VOLTAGE_COMMAND.label):
        msg = wire.message(VOLTAGE_COMMAND)
        msg.layout.dim[0].label = label
        msg.data = data
        self.pub.publish(msg)


def spin_until(executor, done, timeout=30.0):
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    assert done(), 'timed out'


def make_graph(ctx, schedule, **params):
    plant = PlantNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    client = Client(ctx, schedule)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(plant)
    ex.add_node(client)
    return plant, client, ex


def pull(n):
    return 200.0, 0.0


def test_lockstep_free_flight_matches_the_in_process_model(ros_context):
    plant, client, ex = make_graph(ros_context, pull, model='hoffmann2003')
    spin_until(ex, lambda: plant.plant.sim.n >= 45 and client.log[PLANT_CONTACT.topic])
    spin_until(ex, lambda: len(client.log[PLANT_TRUTH.topic]) >= 46)
    reference = Plant(check({'model': 'hoffmann2003'}))
    contacts = []
    for n in range(45):
        contacts += reference.command(n, *pull(n))
    got = client.log[PLANT_CONTACT.topic][0]
    assert got.layout.dim[0].label == 't,v,seat'
    t, v, seat = PLANT_CONTACT.unpack(got)
    assert (t, v, seat) == (contacts[0].t, contacts[0].v, -1.0)
    assert 3.2e-3 < t < 3.7e-3 and v < -0.5

    meas = {m.data[0]: m for m in client.log[MEASUREMENT.topic]}
    assert set(range(45)) <= set(meas)
    for msg in client.log[PLANT_TRUTH.topic][:45]:
        assert msg.layout.dim[0].label == 'n,t,y,v,phi_l,phi_u,f_gas,seat'
        n, t, y, v, phi_l, phi_u, f_gas, seat = PLANT_TRUTH.unpack(msg)
        m = MEASUREMENT.unpack(meas[n], finite=False)
        assert meas[n].layout.dim[0].label == 'n,t,y,i_l,i_u,phi_l,phi_u'
        assert m[1] == t == pytest.approx(n * 1e-4)
        assert (m[2], m[5], m[6]) == (y, phi_l, phi_u)      # no noise: sensors read truth
    seats = [PLANT_TRUTH.unpack(m)[7] for m in client.log[PLANT_TRUTH.topic]]
    assert 0.0 in seats and seats[-1] == -1.0
    stamps = [c.clock.sec + 1e-9 * c.clock.nanosec for c in client.log[CLOCK]]
    # the first sample may be published before the client is discovered
    assert stamps[0] <= 1e-4
    assert [b - a for a, b in zip(stamps, stamps[1:])] == pytest.approx([1e-4] * 45)


def test_bad_commands_are_rejected_counted_and_never_integrated(ros_context, monkeypatch):
    lines = []
    monkeypatch.setattr(RcutilsLogger, 'warning', lambda self, text, **kw: lines.append(text))
    plant, client, ex = make_graph(ros_context, None, model='peterson2006')
    spin_until(ex, lambda: client.log[MEASUREMENT.topic])
    bad = [([0.0, math.nan, 0.0], None), ([0.0, 1.0], None), ([0.0, 1.0, math.inf], None),
           ([5.0, 1.0, 0.0], None), ([0.5, 1.0, 0.0], None), ([0.0, 1.0, 0.0], 'u_l,u_u,n')]
    for data, label in bad:
        client.send(data, label or VOLTAGE_COMMAND.label)
    spin_until(ex, lambda: sum(plant.plant.rejected.values()) == len(bad))
    assert plant.plant.sim.n == 0
    assert dict(plant.plant.rejected) == {'non_finite': 2, 'field_count': 1, 'future': 1,
                                          'bad_index': 1, 'label': 1}
    # each cause is logged (one cause's throttle holds back no other's)
    for cause in plant.plant.rejected:
        assert any(f'({cause}, ' in text for text in lines), (cause, lines)
    client.send([0.0, 10.0, 0.0])
    spin_until(ex, lambda: plant.plant.sim.n == 1)
    client.send([0.0, 10.0, 0.0])         # delivered twice: a duplicate, not a fault
    client.send([0.0, 5.0, 0.0])          # another command for that sample: stale
    spin_until(ex, lambda: plant.plant.rejected['stale'] == 1)
    assert plant.plant.sim.n == 1 and plant.plant.duplicates == 1
    assert sum(plant.plant.rejected.values()) == len(bad) + 1


def test_discovery_republishes_sample_zero_until_a_command(ros_context):
    plant, client, ex = make_graph(ros_context, None, model='hoffmann2003',
                                   republish_period=0.05)
    spin_until(ex, lambda: len(client.log[MEASUREMENT.topic]) >= 3)
    assert {m.data[0] for m in client.log[MEASUREMENT.topic]} == {0.0}
    assert plant.plant.sim.n == 0


def test_gas_force_peak_is_settable_at_run_time_and_other_parameters_are_not(ros_context):
    plant, client, ex = make_graph(ros_context, pull, model='hoffmann2003')
    assert plant.set_parameters([Parameter('gas_force_peak', value=12.5)])[0].successful
    assert plant.plant.sim.gas_force_peak == 12.5
    assert not plant.set_parameters([Parameter('gas_force_peak', value=1e6)])[0].successful
    assert not plant.set_parameters([Parameter('model', value='chung2007')])[0].successful
    spin_until(ex, lambda: plant.plant.sim.n >= 5)
    f_gas = PLANT_TRUTH.unpack(client.log[PLANT_TRUTH.topic][-1])[6]
    assert 0.0 < f_gas <= 12.5


def test_realtime_mode_advances_on_the_wall_clock_and_counts_late_commands(ros_context):
    plant, client, ex = make_graph(ros_context, None, model='hoffmann2003', mode='realtime',
                                   sample_time=2e-3)
    spin_until(ex, lambda: plant.plant.sim.n >= 20)
    client.send([1.0, 5.0, 0.0])                           # sample 1 is long past
    spin_until(ex, lambda: plant.plant.late == 1)
    assert plant.plant.held == (5.0, 0.0)
    status = plant.report()
    assert status['achieved_period_s'] > 0.0 and status['jitter_s'] >= 0.0   # reported, not timed
