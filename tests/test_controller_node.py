"""controller_node with plant_node in one process: alternating valve events."""

import time

import pytest
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.parameters import check_specs
from emv_common.readiness import ReadyWatch
from emv_common.schema import (EVENT_RECORD, FEEDFORWARD, MEASUREMENT, PLANT_CONTACT, VALVE_COMMAND,
                               VOLTAGE_COMMAND)
from emv_common.wire import EMV_QOS
from emv_controller.controller_node import ControllerNode
from emv_controller.inner_loop import InnerLoop, PARAMETERS, Rejected
from emv_plant.plant_node import PlantNode
from test_driver_node import spin_for
from test_plant_node import spin_until


class Listener(Node):
    def __init__(self, context):
        super().__init__('listener', context=context)
        self.records, self.contacts = [], []
        self.create_subscription(Float64MultiArray, EVENT_RECORD.topic,
                                 lambda m: self.records.append(EVENT_RECORD.unpack(m)), EMV_QOS)
        self.create_subscription(Float64MultiArray, PLANT_CONTACT.topic,
                                 lambda m: self.contacts.append(PLANT_CONTACT.unpack(m)), EMV_QOS)
        self.pub_valve = self.create_publisher(Float64MultiArray, VALVE_COMMAND.topic, EMV_QOS)
        self.pub_ff = self.create_publisher(Float64MultiArray, FEEDFORWARD.topic, EMV_QOS)


def graph(ctx, **ctrl):
    nodes = [PlantNode(context=ctx, parameter_overrides=[Parameter('model', value='hoffmann2003')]),
             ControllerNode(context=ctx, parameter_overrides=[
                 Parameter(k, value=v) for k, v in ctrl.items()]),
             Listener(ctx)]
    ex = SingleThreadedExecutor(context=ctx)
    for n in nodes:
        ex.add_node(n)
    return nodes, ex


def test_standalone_alternating_events_land_and_are_recorded(ros_context):
    (plant, ctrl, lis), ex = graph(ros_context, controller='lqr', auto_cycles=4,
                                   auto_interval=0.005)
    spin_until(ex, lambda: len(lis.records) == 4, timeout=60)
    events = [h[1] for h, rows in lis.records]
    assert events == [-1.0, 1.0, -1.0, 1.0]                  # open, close, open, close
    for (header, rows), seat in zip(lis.records, (-1, 1, -1, 1)):
        (cycle, event, n_release, k_fb, y_fb, v_fb, landed, recover_index, end_seat,
         dr_l, dr_u) = header
        assert landed == 1.0 and recover_index == -1.0 and end_seat == seat
        # the plant's coils are the design's: their holds measure the design's resistance
        assert abs(dr_l) < 1e-3 * 50.0 and abs(dr_u) < 1e-3 * 50.0
        assert rows[0][0] == 0 and rows[0][1] == n_release
        assert seat * y_fb > 3.70e-3 - 1e-9 and seat * v_fb > 0.0     # mirrored switch
    firsts = {}
    for t, v, seat in lis.contacts:
        firsts.setdefault(seat, []).append(v)
    assert len(firsts[-1.0]) >= 2 and len(firsts[1.0]) >= 2
    assert ctrl.rejected == {}


def test_the_ready_status_reports_the_readers_each_output_has_matched(ros_context):
    """What the supervisor's gate compares with the readers it sees."""
    (plant, ctrl, lis), ex = graph(ros_context, controller='lqr')
    watch = ReadyWatch(lis)
    spin_until(ex, lambda: watch.matched('controller_node').get(EVENT_RECORD.topic) == 1)
    extra = Node('extra', context=ros_context)
    extra.create_subscription(Float64MultiArray, EVENT_RECORD.topic, lambda m: None, EMV_QOS)
    ex.add_node(extra)
    spin_until(ex, lambda: watch.matched('controller_node').get(EVENT_RECORD.topic) == 2)
    assert watch.matched('controller_node')[VOLTAGE_COMMAND.topic] == \
        ctrl._cmd_pub.pub.get_subscription_count() == 1           # the plant's reader
    assert watch.matched('plant_node')[MEASUREMENT.topic] == 1     # the controller's


def test_valve_commands_and_feedforward_from_a_supervisor(ros_context):
    (plant, ctrl, lis), ex = graph(ros_context, controller='lqr')
    spin_until(ex, lambda: ctrl.count_subscribers(FEEDFORWARD.topic) >= 0 and
               lis.pub_valve.get_subscription_count() >= 1)
    lis.pub_ff.publish(wire.pack(FEEDFORWARD, (0.0, -1.0), [(80.0,)], []))
    lis.pub_valve.publish(wire.pack(VALVE_COMMAND, (0.0, 1.0, 0.0)))     # wrong: already closed
    spin_until(ex, lambda: ctrl.rejected['wrong_state'] == 1)
    lis.pub_valve.publish(wire.pack(VALVE_COMMAND, (0.0, -1.0, 0.0)))
    spin_until(ex, lambda: len(lis.records) == 1, timeout=60)
    header, rows = lis.records[0]
    assert header[6] == 1.0
    assert rows[0][8] == pytest.approx(80.0)                  # u_l = the preset sample
    assert ctrl.rejected['wrong_state'] == 1
    lis.pub_ff.publish(wire.pack(FEEDFORWARD, (1.0, -1.0), [(500.0,)], []))   # over the supply
    spin_until(ex, lambda: ctrl.rejected['over_supply'] == 1)
    lis.pub_ff.publish(wire.pack(FEEDFORWARD, (1.0, -1.0), [(80.0,)] * 500, []))   # too long
    spin_until(ex, lambda: ctrl.rejected['wrong_length'] == 1)
    lis.pub_ff.publish(wire.pack(FEEDFORWARD, (1.0, -1.0), [(80.0,)], [(-0.02,)]))  # 2 cm
    spin_until(ex, lambda: ctrl.rejected['out_of_range'] == 1)
    assert ctrl.runner.feedforward[-1].u_pre == (80.0,)      # the last good one stays


def fake_plant(ctx, **params):
    """A controller node and a Listener that plays the plant: ``(ctrl, lis, cmds, meas, ex)``."""
    ctrl = ControllerNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    lis = Listener(ctx)
    cmds = []
    lis.create_subscription(Float64MultiArray, VOLTAGE_COMMAND.topic,
                            lambda m: cmds.append(VOLTAGE_COMMAND.unpack(m)), EMV_QOS)
    meas = lis.create_publisher(Float64MultiArray, MEASUREMENT.topic, EMV_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (ctrl, lis):
        ex.add_node(n)
    spin_until(ex, lambda: meas.get_subscription_count() >= 1 and
               lis.pub_valve.get_subscription_count() >= 1)
    return ctrl, lis, cmds, meas, ex


def test_lost_measurements_abort_the_event_and_make_the_coils_safe(ros_context):
    ctrl, lis, cmds, meas, ex = fake_plant(ros_context, measurement_timeout=0.2)
    lis.pub_valve.publish(wire.pack(VALVE_COMMAND, (0.0, -1.0, 0.0)))
    spin_until(ex, lambda: ctrl.loop.pending is not None)
    for n in range(5):     # a released armature in flight, then the plant goes silent
        meas.publish(wire.pack(MEASUREMENT, (float(n), n * 1e-4, 4e-3 - n * 1e-5, 0.0, 0.0, 0.0, 0.0)))
    spin_until(ex, lambda: len(cmds) >= 5)
    assert ctrl.runner.busy
    spin_until(ex, lambda: lis.records and len(cmds) >= 6, timeout=5)
    assert lis.records[0][0][6] == 0.0                        # recorded as a miss
    assert cmds[-1] == (5.0, 0.0, 0.0)                        # seat unknown: both coils off
    assert not ctrl.runner.busy


def test_a_measurement_this_node_was_slow_to_answer_is_not_a_lost_plant(ros_context):
    """The watchdog counts from the last command sent: a stall of the
    controller's own process (longer than the timeout) aborts nothing."""
    ctrl, lis, cmds, meas, ex = fake_plant(ros_context, measurement_timeout=0.2)
    lis.pub_valve.publish(wire.pack(VALVE_COMMAND, (0.0, -1.0, 0.0)))
    spin_until(ex, lambda: ctrl.loop.pending is not None)
    step = ctrl.loop.step

    def slow(m):
        if m[0] == 2.0:
            time.sleep(0.3)
        return step(m)
    ctrl.loop.step = slow
    for n in range(4):
        meas.publish(wire.pack(MEASUREMENT, (float(n), n * 1e-4, 4e-3 - n * 1e-5, 0.0, 0.0, 0.0, 0.0)))
        spin_until(ex, lambda: len(cmds) > n)
        spin_for(ex, 0.12)     # the watchdog's checks run (every 0.1 s) before the next
    assert ctrl.runner.busy and not lis.records and not ctrl._timed_out


def test_bad_measurements_are_rejected_per_cause_and_not_answered(ros_context):
    ctrl, lis, cmds, meas, ex = fake_plant(ros_context)

    def send(values, label=MEASUREMENT.label):
        msg = wire.message(MEASUREMENT)
        msg.layout.dim[0].label = label
        msg.data = values
        meas.publish(msg)
    seated = [4e-3, 1.0, 0.0, 0.01, 0.0]
    send([0.0, 0.0] + seated)                                  # good: answered
    spin_until(ex, lambda: len(cmds) == 1)
    send([1.0, 1e-4, float('nan')] + seated[1:])               # non_finite
    send([1.0, 1e-4] + seated[:-1])                            # field_count
    send([1.0, 1e-4] + seated, label='n,t,y')                  # label
    send([1.0, 1e-4, 0.02] + seated[1:])                       # out_of_range: 2 cm
    send([1.5, 1e-4] + seated)                                 # out_of_range: index
    send([2.0, 2e-4] + seated)                                 # good: answered
    send([1.0, 1e-4] + seated)                                 # stale
    spin_until(ex, lambda: sum(ctrl.rejected.values()) == 6 and len(cmds) == 2)
    assert dict(ctrl.rejected) == {'non_finite': 1, 'field_count': 1, 'label': 1,
                                   'out_of_range': 2, 'stale': 1}
    assert [c[0] for c in cmds] == [0.0, 2.0]                  # only the good ones answered
    assert ctrl.status()['rejected'] == dict(ctrl.rejected)


@pytest.mark.parametrize('controller, model', [
    ('lqr', 'hoffmann2003'), ('posflux', 'peterson2006'),
    ('clf', 'peterson2006'), ('flatness', 'chung2007'), ('pi', 'chung2007')])
def test_every_controller_lands_through_the_nodes(ros_context, controller, model):
    """Each controller on its paper's model: an opening released at t = 0 and a
    closing from the held open seat, both landed."""
    plant = PlantNode(context=ros_context, parameter_overrides=[Parameter('model', value=model)])
    ctrl = ControllerNode(context=ros_context, parameter_overrides=[
        Parameter('controller', value=controller), Parameter('model', value=model),
        Parameter('auto_cycles', value=2), Parameter('auto_interval', value=0.005)])
    lis = Listener(ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (plant, ctrl, lis):
        ex.add_node(n)
    spin_until(ex, lambda: len(lis.records) == 2, timeout=120)
    assert [h[6] for h, _ in lis.records] == [1.0, 1.0]          # both landed
    seats = [seat for _, _, seat in lis.contacts]
    assert -1.0 in seats and 1.0 in seats                        # opening and closing
    assert max(abs(v) for _, v, _ in lis.contacts) < 3.0


def test_after_a_plant_restart_a_release_numbered_for_the_old_plant_is_refused():
    """A restarted plant starts unheld, so its first event releases at sample 0.
    A command sent before the supervisor saw the restart counts the old plant's
    samples: taken, it had the new plant held at the hold voltage up to that
    sample while the armature fell (the fault drill's plant_restart)."""
    loop = InnerLoop(check_specs(PARAMETERS, {'model': 'hoffmann2003'}), lambda *a: None)
    y_seat = loop.runner.core.model.y_seat
    loop.resync(y_seat)                     # our start
    loop.valve_command(0, -1, 800)
    loop.resync(y_seat)                     # sample 0 again: the plant restarted
    assert loop.pending is None and loop.plant_restarts == 1
    with pytest.raises(Rejected, match='numbered for the plant before its restart'):
        loop.valve_command(1, -1, 859)
    assert loop.rejected['stale_valve_command'] == 1 and loop.pending is None
    loop.valve_command(2, -1, 0)
    loop.step((0.0, 0.0, y_seat, 0.0, 0.0, 0.0, 0.0))
    assert loop.runner.busy                 # released at the new plant's sample 0
