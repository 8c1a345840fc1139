"""ilc_supervisor with a stub controller in one process: schedule, bad records, gas force."""

import math
import os
import subprocess
import sys
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.readiness import announce_ready
from emv_common.schema import (CYCLE_METRICS, DIAGNOSTICS, EVENT_RECORD, FEEDFORWARD, PLANT_CONTACT,
                               PLANT_TRUTH, VALVE_COMMAND)
from emv_common.wire import EMV_QOS
from emv_ilc.ilc_supervisor_node import SupervisorNode, finished
from emv_plant.plant_node import PlantNode
from test_plant_node import spin_until

T = 1e-4


class StubController(Node):
    """Answers each valve command with a 40-sample event (truth, contact, record).

    Between events it re-publishes the truth of the sample it waits at, as a
    lock-step plant does.  With ``late`` > 0 it subscribes and says it is ready
    only that many seconds after it started publishing (a controller still
    designing); ``summary``: further items of its ready status; ``outputs``:
    the writers whose matches it reports (readiness); ``diagnostics``: it
    reports on /diagnostics at start and every 0.2 s while ``alive``.
    ``misbehave``: cycle -> 'silent' (no record), 'dies' (no record, no more
    diagnostics), 'twice', 'slow' (its 40 samples ``SLOW_SAMPLE`` s apart),
    'bad_shape', or 'restart' (no record; the plant is dead for
    ``RESTART_GAP`` s, then a new one waits at sample 0, valve closed)."""

    RESTART_GAP = 0.8
    SLOW_SAMPLE = 0.03

    def __init__(self, context, misbehave=None, late=0.0, summary=None, outputs=None,
                 diagnostics=False):
        super().__init__('stub_controller', context=context)
        self.summary, self.outputs = summary or {}, outputs
        self.alive = True
        if diagnostics:
            health = self.create_publisher(DiagnosticArray, DIAGNOSTICS, 10)
            self.report = lambda: self.alive and health.publish(DiagnosticArray(
                status=[DiagnosticStatus(name='stub_controller: health')]))
            self.report()
            self.create_timer(0.2, self.report)
        self.commands, self.feedforwards, self.metrics = [], [], []
        self.misbehave = misbehave or {}
        self.rec = self.create_publisher(Float64MultiArray, EVENT_RECORD.topic, EMV_QOS)
        self.contact = self.create_publisher(Float64MultiArray, PLANT_CONTACT.topic, EMV_QOS)
        self.truth = self.create_publisher(Float64MultiArray, PLANT_TRUTH.topic, EMV_QOS)
        self.waits_at = (0.0, 0.0, 4e-3, 0.0, 0.0, 0.0, 0.0, 1.0)   # sample 0, closed
        self.dead_until = None
        self.create_timer(0.05, self._republish)
        if late:
            self._later = self.create_timer(late, self._subscribe)
        else:
            self._subscribe()

    def _republish(self):
        if self.dead_until is not None:
            if time.monotonic() < self.dead_until:
                return
            self.dead_until, self.waits_at = None, (0.0, 0.0, 4e-3, 0.0, 0.0, 0.0, 0.0, 1.0)
        self.truth.publish(wire.pack(PLANT_TRUTH, self.waits_at))

    def _subscribe(self):
        if getattr(self, '_later', None) is not None:
            self.destroy_timer(self._later)
            self._later = None
        self.create_subscription(Float64MultiArray, VALVE_COMMAND.topic, self.on_cmd, EMV_QOS)
        self.create_subscription(Float64MultiArray, FEEDFORWARD.topic,
                                 lambda m: self.feedforwards.append(FEEDFORWARD.unpack(m)),
                                 EMV_QOS)
        self.create_subscription(Float64MultiArray, CYCLE_METRICS.topic,
                                 lambda m: self.metrics.append(CYCLE_METRICS.unpack(m, False)),
                                 EMV_QOS)
        announce_ready(self, self.outputs, controller='stub', **self.summary)

    def on_cmd(self, msg):
        cycle, event, n0 = VALVE_COMMAND.unpack(msg)
        self.commands.append((cycle, event, n0))
        how = self.misbehave.get(int(cycle))
        if how == 'restart':
            self.dead_until = time.monotonic() + self.RESTART_GAP
        if how == 'dies':
            self.alive = False
        if how in ('silent', 'restart', 'dies') or self.dead_until is not None:
            return
        rows, truths = [], []
        for k in range(40):
            n = n0 + k
            seat = -event if k < 2 else (0.0 if k < 35 else event)
            truths.append((n, n * T, 0.0, 0.0, 0.0, 0.0, 0.0, seat))
            y = -event * 4e-3 * math.cos(math.pi * k / 35) if k < 35 else event * 4e-3
            rows.append((k, n, n * T, y, 1.0, 0.0, 0.0, 0.0, 50.0, 0.0, 1.0, y, 0.0,
                         y + 1e-5 if k > 30 else math.nan, math.nan))
        header = (cycle, event, n0, 31.0, -event * 3.7e-3, event * -1.0, 1.0, -1.0, event, 0.0, 0.0)
        if how == 'slow':       # one sample every SLOW_SAMPLE s, then the record
            def tick():
                self._publish_sample(truths.pop(0))
                if not truths:
                    self.destroy_timer(self._slow)
                    self._finish(cycle, event, n0, header, rows, how)
            self._slow = self.create_timer(self.SLOW_SAMPLE, tick)
            return
        for truth in truths:
            self._publish_sample(truth)
        self._finish(cycle, event, n0, header, rows, how)

    def _publish_sample(self, truth):
        self.waits_at = truth
        self.truth.publish(wire.pack(PLANT_TRUTH, truth))

    def _finish(self, cycle, event, n0, header, rows, how):
        self.contact.publish(wire.pack(PLANT_CONTACT, ((n0 + 34.5) * T, event * 0.2, event)))
        if how == 'bad_shape':
            msg = wire.pack(EVENT_RECORD, header, rows)
            msg.data = list(msg.data)[:-3]
            self.rec.publish(msg)
            return
        self.rec.publish(wire.pack(EVENT_RECORD, header, rows))
        if how == 'twice':
            self.rec.publish(wire.pack(EVENT_RECORD, header, rows))


def run(ctx, stub_kwargs=None, **params):
    params.setdefault('controller_node', 'stub_controller')
    sup = SupervisorNode(learners={}, context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])
    stub = StubController(ctx, **(stub_kwargs or {}))
    ex = SingleThreadedExecutor(context=ctx)
    for n in (sup, stub):
        ex.add_node(n)
    return sup, stub, ex


def test_schedule_alternates_with_dwell_and_reports_metrics(ros_context):
    sup, stub, ex = run(ros_context, cycles=4, dwell=0.002)
    spin_until(ex, lambda: sup.sup.done and len(stub.metrics) == 4)
    assert [c[1] for c in stub.commands] == [-1.0, 1.0, -1.0, 1.0]
    assert stub.commands[0][2] == 0.0                     # first release at t = 0
    for prev, nxt in zip(stub.commands, stub.commands[1:]):
        assert nxt[2] == prev[2] + 39 + 20                 # last record sample + dwell
    m = sup.sup.results[0]
    assert m['event'] == 'open' and m['landed']
    assert m['contact_velocity'] == pytest.approx(-0.2)    # opening: downwards
    assert m['travel_time'] == pytest.approx(34.5 * T - 1 * T)   # left after sample 1
    assert m['switch_time'] == pytest.approx(31 * T)
    assert m['peak_voltage'] == 50.0 and m['coil_energy'] == pytest.approx(40 * 50.0 * T)
    assert stub.metrics[0][CYCLE_METRICS.i_event] == -1.0


def test_the_first_event_waits_for_the_controllers_ready_status(ros_context):
    """A recorder's subscriptions and the controller's record publisher exist
    before the controller subscribes (it is still designing): discovery alone
    let the supervisor send cycle 0 into the void; the ready status does not."""
    recorder = Node('recorder', context=ros_context)
    for layout in (VALVE_COMMAND, FEEDFORWARD):
        recorder.create_subscription(Float64MultiArray, layout.topic, lambda m: None, EMV_QOS)
    sup, stub, ex = run(ros_context, {'late': 1.5}, cycles=2, dwell=0.002, record_timeout=0.5)
    ex.add_node(recorder)
    spin_until(ex, lambda: sup.sup.done)
    assert [c[:2] for c in stub.commands] == [(0.0, -1.0), (1.0, 1.0)]
    assert [r['cycle'] for r in sup.sup.results] == [0, 1] and not sup.sup.skipped


class Writer:
    """Stands in for a controller's record writer: the test sets its matches."""

    topic_name = EVENT_RECORD.topic

    def __init__(self, matched):
        self.matched = matched

    def get_subscription_count(self):
        return self.matched


def test_the_first_event_waits_until_the_controllers_writer_matched_the_recorder(ros_context):
    """The supervisor saw the recorder's reader of /emv/event_record before the
    controller's writer had matched it, and cycle 0's record missed the bag (a
    fresh-clone CI run under load): a VOLATILE writer sends nothing to a reader
    it has not matched.  The controller reports its matches; the gate waits."""
    recorder = Node('recorder', context=ros_context)
    recorder.create_subscription(Float64MultiArray, EVENT_RECORD.topic, lambda m: None, EMV_QOS)
    writer = Writer(1)                      # the supervisor's reader only
    sup, stub, ex = run(ros_context, {'outputs': [writer]}, cycles=2,
                        dwell=0.002)
    ex.add_node(recorder)
    for _ in range(40):                     # 2 s: everything else is ready long before
        ex.spin_once(timeout_sec=0.05)
    assert not stub.commands
    writer.matched = 2
    spin_until(ex, lambda: sup.sup.done)
    assert [r['cycle'] for r in sup.sup.results] == [0, 1] and not sup.sup.skipped


def test_a_controller_on_another_sample_time_is_an_error_naming_both_values(ros_context):
    """The nodes of one graph share model and sample time: a controller that
    says it runs at 0.2 ms beside a 0.1 ms supervisor ends the run unstarted."""
    sup, stub, ex = run(ros_context, {'summary': {'model': 'hoffmann2003', 'sample_time': 2e-4}},
                        cycles=2)
    spin_until(ex, lambda: finished(sup))
    assert sup.failure == (f'stub_controller (pid {os.getpid()}) has sample_time 0.0002, '
                           'ilc_supervisor has 0.0001: every node of the graph must have the same')
    assert sup.status()['fault'] == sup.failure
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    assert not stub.commands and not sup.sup.results


def test_a_controller_on_the_same_design_starts_the_run(ros_context):
    sup, stub, ex = run(ros_context, {'summary': {'model': 'hoffmann2003', 'sample_time': 1e-4}},
                        cycles=2, dwell=0.002)
    spin_until(ex, lambda: sup.sup.done)
    assert sup.failure is None and len(stub.commands) == 2


def test_bad_duplicate_and_missing_records_are_skipped(ros_context):
    sup, stub, ex = run(ros_context, {'misbehave': {0: 'twice', 1: 'bad_shape', 2: 'silent'}},
                        cycles=4, record_timeout=0.5)
    spin_until(ex, lambda: sup.sup.done)
    # cycle 2 (open) never happened, so the valve is still closed for cycle 3:
    # it opens instead of closing
    assert [r['cycle'] for r in sup.sup.results] == [0, 3]
    assert [c[1] for c in stub.commands] == [-1, 1, -1, -1]
    reasons = [s[2] for s in sup.sup.skipped]
    assert reasons.count('unexpected') == 1 and reasons.count('timeout') == 2
    assert sup.rejected['unexpected_record'] == 1


def test_a_slow_event_whose_plant_advances_is_not_timed_out(ros_context):
    """A caught miss runs 600 lock-step samples; beside a test suite that took
    5 s and its record came 3 ms after the 5 s timeout (the cycle was skipped
    and its record rejected).  While the plant's samples advance the event is
    alive: here 1.2 s of samples against a 0.5 s timeout."""
    sup, stub, ex = run(ros_context, {'misbehave': {1: 'slow'}}, cycles=3, dwell=0.002,
                        record_timeout=0.5)
    spin_until(ex, lambda: sup.sup.done)
    assert [r['cycle'] for r in sup.sup.results] == [0, 1, 2] and not sup.sup.skipped


def test_after_a_record_timeout_a_silent_controller_gets_no_command(ros_context):
    """A SIGKILLed controller stays in discovery until its lease ends: after
    its record timed out, the gate once served the dead instance (the fault
    drill's controller restart under load: the next cycles were a mix-up the
    ILC learned from, two misses).  One that reports on /diagnostics and has
    gone silent for 3 s is waited for."""
    sup, stub, ex = run(ros_context, {'misbehave': {1: 'dies'}, 'diagnostics': True},
                        cycles=3, dwell=0.002, record_timeout=3.5)
    spin_until(ex, lambda: sup.sup.skipped)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    assert [c[0] for c in stub.commands] == [0.0, 1.0]       # nothing for cycle 2 yet
    stub.alive = True                                         # it reports again
    spin_until(ex, lambda: sup.sup.done)
    assert [c[0] for c in stub.commands] == [0.0, 1.0, 2.0]
    assert [s[2] for s in sup.sup.skipped] == ['timeout']


def test_a_plant_that_restarts_after_the_record_timeout_gets_its_release_at_sample_0(
        ros_context):
    """The plant dies with cycle 1 in flight and comes back only after the
    record timeout fired.  The supervisor once sent cycle 2 at once, numbered
    after the dead plant's last sample (79 + dwell); the controller then held
    the new, unheld plant until that sample and released a fallen armature
    (the fault drill's plant_restart, 1 run in 5).  A restarted plant's first
    event releases at its sample 0."""
    sup, stub, ex = run(ros_context, {'misbehave': {1: 'restart'}}, cycles=4, dwell=0.002,
                        record_timeout=0.5)
    spin_until(ex, lambda: sup.sup.done)
    assert [c[2] for c in stub.commands[:2]] == [0.0, 39 + 20]
    # the new plant waits closed at sample 0: cycle 2 opens it from there
    assert stub.commands[2] == (2.0, -1.0, 0.0)
    assert [r['cycle'] for r in sup.sup.results] == [0, 2, 3]
    assert [s[2] for s in sup.sup.skipped] == ['timeout']
    assert sup.resyncs['plant_restarted'] == 1


def test_gas_force_scenario_steps_the_plant_parameter(ros_context):
    # the stub plays the plant's truth; the real plant only takes the parameter
    plant = PlantNode(context=ros_context, cli_args=['--ros-args', '-r',
                                                     f'{PLANT_TRUTH.topic}:=/unused/truth'])
    sup, stub, ex = run(ros_context, cycles=5, gas_force_step=2.0, gas_force_every=2,
                        gas_force_sign=-1.0)
    ex.add_node(plant)
    spin_until(ex, lambda: sup.sup.done)
    # counted in openings (cycles 0, 2, 4 are the 1st, 2nd, 3rd): the 2nd one steps
    assert plant.plant.sim.gas_force_peak == pytest.approx(-2.0)
    assert [r['gas_force_peak'] for r in sup.sup.results] == [0.0, 0.0, -2.0, -2.0, -2.0]


def test_without_truth_topics_figures_come_from_the_sensors(ros_context):
    """plant_truth:=false (a driver node, no simulator topics): the supervisor
    runs on /emv/measurement and the event records alone."""
    from emv_controller.controller_node import ControllerNode
    plant = PlantNode(context=ros_context, cli_args=[
        '--ros-args', '-r', f'{PLANT_TRUTH.topic}:=/hidden/truth',
        '-r', f'{PLANT_CONTACT.topic}:=/hidden/contact'])
    controller = ControllerNode(context=ros_context, parameter_overrides=[
        Parameter('wait_for_supervisor', value=True)])
    sup = SupervisorNode(learners={}, context=ros_context, parameter_overrides=[
        Parameter('cycles', value=2), Parameter('plant_truth', value=False)])
    truth = []
    watcher = Node('watcher', context=ros_context)
    watcher.create_subscription(Float64MultiArray, '/hidden/contact',
                                lambda m: truth.append(PLANT_CONTACT.unpack(m)), EMV_QOS)
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (plant, controller, sup, watcher):
        ex.add_node(n)
    spin_until(ex, lambda: sup.sup.done)
    assert [r['event'] for r in sup.sup.results] == ['open', 'close']
    for r in sup.sup.results:
        seat = -1 if r['event'] == 'open' else 1
        assert r['landed'] and any(c[2] == seat for c in truth)   # it did land there
        # seen by the sensor: towards the seat the plant reports, within the
        # stroke's speeds; travel from leaving 0.2 mm off the seat, so a little
        # shorter than the 3.5-4 ms of the papers
        assert r['contact_velocity'] * seat > 0.0 and abs(r['contact_velocity']) < 5.0
        assert 2.5e-3 < r['travel_time'] < 4.5e-3


def test_waits_for_the_named_subscribers_before_the_first_event(ros_context):
    """``wait_for_subscribers``: no valve command until every named node
    subscribes to /emv/cycle_metrics and /emv/feedforward."""
    sup, stub, ex = run(ros_context, cycles=2, dwell=0.002, wait_for_subscribers='watcher, ')
    for _ in range(40):                     # 2 s: everything else is ready long before
        ex.spin_once(timeout_sec=0.05)
    assert not stub.commands
    watcher = Node('watcher', context=ros_context)
    for layout in (CYCLE_METRICS, FEEDFORWARD):
        watcher.create_subscription(Float64MultiArray, layout.topic, lambda m: None, EMV_QOS)
    ex.add_node(watcher)
    spin_until(ex, lambda: sup.sup.done)
    assert [c[1] for c in stub.commands] == [-1.0, 1.0]


@pytest.mark.parametrize('controller', ['clf', 'flatness', 'pi'])
def test_ilc_for_a_controller_without_an_ilc_design_exits_2_saying_so(ros_domain, controller):
    """Seed 000's learning needs a linear closed loop and an equilibrium preset
    voltage: the supervisor refuses the others at start-up, in one line."""
    r = subprocess.run([sys.executable, '-m', 'emv_ilc.ilc_supervisor_node', '--ros-args',
                        '-p', f'controller:={controller}', '-p', 'model:=chung2007'],
                       env=dict(os.environ, ROS_DOMAIN_ID=str(ros_domain)),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and 'Traceback' not in r.stderr
    assert f"'{controller}' has no ILC design" in r.stderr and 'ilc:=false' in r.stderr
