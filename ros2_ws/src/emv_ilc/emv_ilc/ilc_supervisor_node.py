"""ilc_supervisor: commands valve events, learns between them (seed 000 Sec. VI).

For each cycle: (gas-force step on the plant if due) -> /emv/feedforward ->
/emv/valve_command with its release sample -> wait for /emv/event_record ->
metrics from /emv/plant_contact and /emv/plant_truth -> learn ->
/emv/cycle_metrics and a log line.  Exits when the last cycle is done.

Run: ``ros2 run emv_ilc ilc_supervisor --ros-args -p cycles:=40``.
"""

import json
import math
import os
import sys
import tempfile
import time
from collections import Counter, deque
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64MultiArray

from emv_common import wire
from emv_common.diagnostics import attach_diagnostics, node_of
from emv_common.node_tools import declare_specs, leveled_log, run_node, wall_timer
from emv_common.parameters import Spec, check_specs, finite, one_of
from emv_common.readiness import AGREED, MATCHED, ReadyWatch, announce_ready, disagreement
from emv_common.schema import (CLOCK, CYCLE_METRICS, DIAGNOSTICS, EVENT_RECORD, FEEDFORWARD,
                               FieldError, MEASUREMENT, PLANT_CONTACT, PLANT_TRUTH, VALVE_COMMAND,
                               VOLTAGE_COMMAND)
from emv_common.wire import EMV_QOS
from emv_controller import inner_loop
from emv_controller.base import seat_of
from emv_ilc.learners import SETTINGS
from emv_ilc.metrics import METRIC_FIELDS, estimate_ahead, measured_impact
from emv_ilc.supervisor import Supervisor
from emv_plant.models import MODELS, make_model
from emv_plant.parameters import SHARED

# the per-sample fields of an event record
_S = EVENT_RECORD.samples

__all__ = ['PARAMETERS', 'SupervisorNode', 'finished', 'main', 'report_on_exit']

_INNER = {spec.name: spec for spec in inner_loop.PARAMETERS}

PARAMETERS = (
    Spec('cycles', 40, 'integer in [1, 100000]', lambda x: type(x) is int and 1 <= x <= 100000,
         'valve events to run (one cycle = one full armature travel)'),
    Spec('dwell', 0.005, '[0.001, 10] s of plant time', finite(0.001, 10.0),
         'from the end of an event record to the next release'),
    SHARED['initial_state']._replace(description='seat the valve starts on (the first event '
                                                 'leaves it)'),
    Spec('ilc', True, 'true | false', one_of(True, False), 'learn the feedforward'),
    Spec('ilc_settings', 'best', ' | '.join(SETTINGS), one_of(*SETTINGS),
         'best: the preset level from each outcome (emv_ilc.energy); paper: seed 000 Sec. VI '
         'as printed; svd: seed 000 with a simulated p_phi and a cubic landing plan'),
    Spec('v_target', 0.03, '(0, 1] m/s', finite(0.0, 1.0, lo_open=True),
         'best: the impact velocity the energy loop lands at'),
    Spec('travel_limit', 4.5e-3, '(0, 0.02] s', finite(0.0, 0.02, lo_open=True),
         'best: the travel an on-time landing of the design model takes at most (it '
         'calibrates the energy loop)'),
    Spec('late_slack', 3.0e-4, '[0, 0.01] s', finite(0.0, 0.01),
         'best: a landing this much slower than the calibrated one is late (too little '
         'energy: the armature stalled near the seat and was pulled in)'),
    Spec('learn', 'both', 'both | open | close', one_of('both', 'open', 'close'),
         'directions that learn (the other keeps the controller\'s own feedforward)'),
    # the inner loop the learner is designed for: the controller node's own specs
    *(_INNER[name]._replace(description=f'{what} (as the controller node)')
      for name, what in (('controller', 'the inner loop the learner is designed for'),
                         ('model', 'model the learner is designed on'),
                         ('estimator', "the inner loop's state estimate"))),
    SHARED['sample_time']._replace(description='sample period'),
    SHARED['supply_voltage']._replace(description='no feedforward beyond this is released'),
    Spec('gas_force_step', 0.0, '[0, 100] N', finite(0.0, 100.0),
         'gas-force peak increment every gas_force_every openings (seed 000: 2 N)'),
    Spec('gas_force_every', 10, 'integer >= 1', lambda x: type(x) is int and x >= 1,
         'openings between gas-force steps'),
    Spec('gas_force_max', 20.0, '[0, 2000] N', finite(0.0, 2000.0),
         'the gas-force peak stops growing here (seed 000: 20 N at the 100th opening)'),
    Spec('gas_force_sign', 1.0, '+1 (opposes opening) | -1', one_of(1.0, -1.0),
         'sign of the gas force'),
    Spec('plant_node', 'plant_node', 'node name', lambda x: isinstance(x, str) and bool(x),
         'node whose gas_force_peak parameter the scenario sets (simulator only)'),
    Spec('controller_node', 'controller_node', 'node name',
         lambda x: isinstance(x, str) and bool(x),
         'the inner-loop node: every start (the first event, and after a restart) waits for its '
         'ready status on /emv/ready and its own valve-command, feedforward and event-record '
         'endpoints'),
    Spec('wait_for_recorder', '', 'node name, or empty', lambda x: isinstance(x, str),
         'before the first event, wait until this node is ready and subscribes to every topic '
         'of the graph'),
    Spec('wait_for_subscribers', '', 'comma-separated node names, or empty',
         lambda x: isinstance(x, str),
         'before the first event, wait until these nodes subscribe to /emv/cycle_metrics and '
         '/emv/feedforward (a monitor that must see every cycle; a new publisher is discovered '
         'up to a few seconds late, a short run is over by then)'),
    Spec('plant_truth', True, 'true | false', one_of(True, False),
         'true: a simulator (figures from /emv/plant_truth and /emv/plant_contact); false: '
         'real hardware (from /emv/measurement and the event records; no impact velocity)'),
    Spec('truth_lag_wait', 0.0, '[0, 10] s', finite(0.0, 10.0),
         'real time (a plant whose per-sample topics lag its records): a record waits up '
         'to this long for the truth up to its end; 0: lock-step, the truth is current'),
    Spec('measurement_seats', True, 'true | false', one_of(True, False),
         'plant_truth false: follow the seat in every /emv/measurement sample; false: from '
         "the event records' positions only (a 10 kHz real-time loop spares the supervisor "
         'the third of a core its measurement subscription costs)'),
    Spec('state_file', '', 'file path, or empty', lambda x: isinstance(x, str),
         'written atomically after every cycle; if it exists at start-up the run resumes '
         'from it (schedule and learned feedforward)'),
    Spec('record_timeout', 5.0, '(0, 600] s (wall clock)', finite(0.0, 600.0, lo_open=True),
         'a cycle whose record has not come after this long, nor a new plant sample '
         '(where the seats come per sample), is skipped'),
)
_TICK = 0.01
_GRAPH_TOPICS = (CLOCK, MEASUREMENT.topic, PLANT_TRUTH.topic, PLANT_CONTACT.topic,
                 VOLTAGE_COMMAND.topic, EVENT_RECORD.topic, VALVE_COMMAND.topic,
                 FEEDFORWARD.topic, CYCLE_METRICS.topic)
# wall time a record waits for the contact / truth messages of its event
_SETTLE = 0.02
# s without /diagnostics (published every 1 s) after which a node counts as dead
_SILENT = 3.0


def _wire(x):
    """A metric as a float: open/close as -1/+1, a missing value as NaN."""
    if x is None:
        return math.nan
    if isinstance(x, str):
        return -1.0 if x == 'open' else 1.0
    return float(x)


class SupervisorNode(Node):
    """Translate between the wire and :class:`emv_ilc.supervisor.Supervisor`."""

    def __init__(self, learners=None, **node_kwargs):
        super().__init__('ilc_supervisor', **node_kwargs)
        # one line per rejection cause per second (leveled_log: not rclpy's throttle)
        self._warn = leveled_log(self, 1.0)
        p = check_specs(PARAMETERS, declare_specs(self, PARAMETERS))
        self.params = p
        supply = p['supply_voltage'] or MODELS[p['model']].default_supply
        if learners is None and p['ilc']:
            from emv_ilc.learners import make_learners
            learners = make_learners(p, supply)
        first = -1 if p['initial_state'] == 'closed' else 1
        self.sup = Supervisor(p['cycles'], first, round(p['dwell'] / p['sample_time']),
                              p['sample_time'], supply, learners or {}, p['gas_force_step'],
                              p['gas_force_every'], p['gas_force_sign'], p['gas_force_max'])
        if p['state_file'] and Path(p['state_file']).exists():
            self._resume(p['state_file'])
        self.contacts = deque(maxlen=1000)
        self.truth = deque(maxlen=200000)
        self.rejected = Counter()
        self.resyncs = Counter()
        self._truth_n = None
        self._plant_restarted = False
        self._gas_applied = 0.0
        self._gas_future = None
        self._sent_at = None
        self._commanded = set()
        # the controller instance and endpoint gids the last command went to; a
        # restart retires them (a SIGKILLed node's endpoints linger in discovery)
        self._serving = (None, frozenset())
        self._retired_instances, self._retired = set(), set()
        self._records = deque()
        self._started = False
        #: why this run cannot start (None: nothing); it ends the run (exit code 1)
        self.failure = None
        self.ready = ReadyWatch(self, self._on_ready_status)
        self._heard = {}    # node name -> monotonic time of its last /diagnostics
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, 10)
        self._valve = self.create_publisher(Float64MultiArray, VALVE_COMMAND.topic, EMV_QOS)
        self._ff = self.create_publisher(Float64MultiArray, FEEDFORWARD.topic, EMV_QOS)
        self._metrics = self.create_publisher(Float64MultiArray, CYCLE_METRICS.topic, EMV_QOS)
        self.create_subscription(Float64MultiArray, EVENT_RECORD.topic, self._on_record, EMV_QOS)
        if p['plant_truth']:
            self.create_subscription(Float64MultiArray, PLANT_CONTACT.topic, self._on_contact,
                                     EMV_QOS)
            self.create_subscription(Float64MultiArray, PLANT_TRUTH.topic, self._on_truth,
                                     EMV_QOS)
        else:   # the armature's seat as the sensors tell it
            self._y_seat = make_model(p['model']).y_seat
            if p['measurement_seats']:
                self.create_subscription(Float64MultiArray, MEASUREMENT.topic,
                                         self._on_measurement, EMV_QOS)
        self._plant_params = AsyncParameterClient(self, p['plant_node'])
        wall_timer(self, _TICK, self._on_tick)
        self.diagnostics = attach_diagnostics(self, self.status)
        self.get_logger().info(f"{p['cycles']} cycles (numbered from 0), ILC "
                               f"{'on' if learners else 'off'} ({p['controller']} on "
                               f"{p['model']}), gas step {p['gas_force_step']} N / "
                               f"{p['gas_force_every']} openings up to {p['gas_force_max']} N")
        announce_ready(self, cycles=p['cycles'], ilc=bool(learners),
                       controller=p['controller'], model=p['model'])

    # -- inputs ---------------------------------------------------------------

    def _resume(self, path):
        try:
            state = json.loads(Path(path).read_text())
            self.sup.restore(state)
        except (OSError, ValueError, KeyError, TypeError) as err:
            raise ValueError(f'state_file {path}: cannot resume from it ({err}); move it away '
                             'to start afresh') from None
        self.get_logger().info(f'resuming from {path} at cycle {self.sup.cycle} '
                               f'({self.sup.cycles} cycles)')

    def _save(self):
        """Write the state file atomically (a crash leaves the old or the new one)."""
        path = Path(self.params['state_file'])
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + '.')
        with os.fdopen(fd, 'w') as f:
            json.dump(self.sup.state(), f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)

    @property
    def _per_sample(self):
        """The seat is followed in every plant sample (truth or measurement),
        not only in the event records."""
        return self.params['plant_truth'] or self.params['measurement_seats']

    def _reject(self, cause, text):
        self.rejected[cause] += 1
        self._warn('warning', f'rejected ({cause}, {self.rejected[cause]} so far): {text}', cause)

    def _on_ready_status(self, name, instance, summary):
        details = ', '.join(f'{k} {v}' for k, v in summary.items() if not k.startswith(MATCHED))
        self.get_logger().info(f'{name} ready (instance {instance[:8]}): {details}')
        text = disagreement(self.get_name(), {key: self.params[key] for key in AGREED},
                            name, summary)
        if text and self.failure is None:
            self.failure = text
            self.get_logger().error(f'{text}; not starting the run')

    def _on_diagnostics(self, msg):
        now = time.monotonic()
        for status in msg.status:
            node = node_of(status.name)
            if node is not None:
                self._heard[node] = now

    def _on_contact(self, msg):
        try:
            self.contacts.append(PLANT_CONTACT.unpack(msg))
        except FieldError as err:
            self._reject(err.cause, f'contact message: {err}')

    def _on_truth(self, msg):
        try:
            d = PLANT_TRUTH.unpack(msg)
        except FieldError as err:
            return self._reject(err.cause, f'truth message: {err}')
        self._on_sample(d[PLANT_TRUTH.i_n], d[PLANT_TRUTH.i_t], d[PLANT_TRUTH.i_seat])

    def _on_measurement(self, msg):
        try:
            m = MEASUREMENT.unpack(msg, finite=False)
        except FieldError as err:
            return self._reject(err.cause, f'measurement: {err}')
        n, t, y = m[MEASUREMENT.i_n], m[MEASUREMENT.i_t], m[MEASUREMENT.i_y]
        if not (math.isfinite(n) and math.isfinite(t) and math.isfinite(y)):
            return self._reject('non_finite', f'measurement {m}')
        self._on_sample(n, t, seat_of(y, self._y_seat))

    def _on_sample(self, n, t, seat):
        """Plant sample ``n`` at time ``t`` with the armature on ``seat`` (0 in flight)."""
        if self._truth_n is not None and n < self._truth_n:
            self._plant_restarted = True   # a new plant counts from sample 0 again
            self.truth.clear()
            self.contacts.clear()
        elif self._sent_at and self._truth_n is not None and n > self._truth_n:
            # the plant advances: the event is alive, however slowly the machine runs
            # it (a caught miss of 600 lock-step samples took 5 s beside a test suite)
            self._sent_at = time.monotonic()
        self._truth_n = n
        self.truth.append((t, seat))

    def _on_record(self, msg):
        try:
            header, rows = EVENT_RECORD.unpack(msg)
        except FieldError as err:
            return self._reject(err.cause, f'event record skipped: {err}')
        # contacts and truth travel on other topics: give them a tick to arrive
        self._records.append((time.monotonic(), header, rows))

    def _ingest(self, header, rows):
        if not self._per_sample:
            for r in rows:          # the seats from the record's positions
                self._on_sample(r[_S.i_n], r[_S.i_t], seat_of(r[_S.i_y], self._y_seat))
        contacts = list(self.contacts) if self.params['plant_truth'] else measured_impact(
            header, rows, self._y_seat, sample_time=self.params['sample_time'],
            estimate_ahead=estimate_ahead(self.ready.summary(self.params['controller_node'])))
        m = self.sup.record(header, rows, contacts, list(self.truth))
        if m is None:
            return self._reject('unexpected_record', f'cycle {header[0]:.0f}, event '
                                f'{header[1]:+.0f} was not awaited')
        self._sent_at = None
        self._publish_metrics(m)
        self._cycle_done()

    def _cycle_done(self):
        if self.params['state_file']:
            self._save()

    def _resync(self, reason):
        """Plant or controller restarted: skip the awaited cycle, discover the graph
        again, re-apply the gas force, time the next release afresh."""
        self.resyncs[reason.replace(' ', '_')] += 1
        lost = f'cycle {self.sup.waiting[0]} skipped' if self.sup.waiting else 'no cycle lost'
        self.get_logger().error(f'{reason}: {lost}, resynchronising')
        if reason.startswith('controller'):
            instance, gids = self._serving
            self._retired_instances.add(instance)
            self._retired |= gids
        self.sup.resync(reason, None if reason == 'plant restarted' else self._truth_n or 0)
        self._records.clear()
        self._sent_at = None
        self._started = False
        self._gas_applied = None
        self._cycle_done()

    def _timed_out(self):
        """No record within ``record_timeout``: skip the cycle.  The plant may
        have died with it and be starting again, so with per-sample seats the
        next release waits for a sample that comes after the timeout (a lock-step
        plant re-publishes the one it waits at; a restarted one's sample 0 makes
        this a plant restart) instead of numbering from the old plant's last.
        From the records alone nothing tells: release at once (sample 0, which a
        restarted plant's first event needs)."""
        sup = self.sup
        self.get_logger().error(f'no record for cycle {sup.waiting[0]}: skipped')
        if self._per_sample:
            sup.resync('timeout', self._truth_n)
            self.truth.clear()
            self._started = False
        else:
            sup.resync('timeout', None)
        self._sent_at = None
        self._cycle_done()

    # -- schedule ---------------------------------------------------------------

    def _settled(self, arrived, header, rows):
        """A record is ingested ``_SETTLE`` s after it arrived (contacts travel on
        their own topic); with ``truth_lag_wait`` (real time: the plant's samples
        come from another process) once those up to its end are in, or after
        that many seconds."""
        waited = time.monotonic() - arrived
        if waited < _SETTLE:
            return False
        wait = self.params['truth_lag_wait'] if self.params['plant_truth'] else 0.0
        caught_up = self._truth_n is not None and rows and self._truth_n >= rows[-1][_S.i_n]
        return not wait or caught_up or waited >= wait

    def _on_tick(self):
        sup = self.sup
        while self._records and self._settled(*self._records[0]):
            self._ingest(*self._records.popleft()[1:])
        if self._plant_restarted:
            self._plant_restarted = False
            return self._resync('plant restarted')
        if sup.waiting is not None:
            if self._controllers() - self._commanded:
                # a new controller (a restart) never got the valve command; a killed
                # one stays in discovery until its lease ends, a stopped one leaves
                return self._resync('controller restarted')
            if self.count_publishers(EVENT_RECORD.topic) == 0:
                return self._resync('controller lost')
            if self._sent_at and time.monotonic() - self._sent_at > self.params['record_timeout']:
                self._timed_out()
            return
        if sup.done or self._gas_future is not None:
            return
        if not self._started:
            self._started = self._ready()
            if not self._started:
                return
        self._check_seat()
        gas = sup.gas_force_peak()
        if gas != self._gas_applied and self.params['gas_force_step']:
            self._gas_future = self._plant_params.set_parameters(
                [Parameter('gas_force_peak', value=gas)])
            self._gas_future.add_done_callback(lambda f, g=gas: self._gas_done(f, g))
            return
        self._command()

    def _ready(self):
        """Gate before the first event and after a restart: the controller has
        said it is ready (a new instance after a restart) and its own endpoints
        are matched, the plant's data flows, and (if named) the recorder is
        ready and subscribed to every topic and the ``wait_for_subscribers`` to
        the supervisor's results, and every writer has matched the readers this
        node sees (:meth:`_unmatched`), so nothing of the run is missed."""
        name = self.params['controller_node']
        instance = self.ready.instance(name)
        if self.failure is not None or instance is None or instance in self._retired_instances:
            return False
        heard = self._heard.get(name)
        if heard is not None and time.monotonic() - heard > _SILENT:
            # it reported on /diagnostics and went silent: dead, though a SIGKILLed
            # node stays in discovery until its lease ends (after a record timeout the
            # gate once served the dead instance, and the ILC learned from the mix-up)
            return False
        gids = self._controller_endpoints()
        if gids is None:
            return False
        plant = (PLANT_CONTACT.topic, PLANT_TRUTH.topic) if self.params['plant_truth'] else (
            MEASUREMENT.topic,)
        if any(self.count_publishers(topic) == 0 for topic in plant):
            return False
        if not self.truth and self._per_sample:
            return False     # matched, but the data path is up only once sample 0 arrived
        recorder = self.params['wait_for_recorder']
        if recorder and (self.ready.instance(recorder) is None or not all(
                self._subscribed(recorder, topic) for topic in _GRAPH_TOPICS
                # not in this graph: a driver has no /clock, no truth
                if self.count_publishers(topic))):
            return False
        names = [n.strip() for n in self.params['wait_for_subscribers'].split(',') if n.strip()]
        if not all(self._subscribed(name, topic) for name in names
                   for topic in (CYCLE_METRICS.topic, FEEDFORWARD.topic)):
            return False
        unmatched = self._unmatched(name)
        if unmatched:
            # said only when the wait lasts (a match takes milliseconds)
            self.get_logger().warning(f'waiting: {unmatched}', throttle_duration_sec=5.0,
                                      skip_first=True)
            return False
        self._serving = (instance, gids)
        self.get_logger().info(f'{name} (instance {instance[:8]}) and the graph are ready: '
                               f'starting at cycle {self.sup.cycle}')
        return True

    def _controller_endpoints(self):
        """gids of the controller node's live valve-command and feedforward
        subscriptions and event-record publisher, or None while one is missing."""
        name, gids = self.params['controller_node'], set()
        for topic, infos in ((VALVE_COMMAND.topic, self.get_subscriptions_info_by_topic),
                             (FEEDFORWARD.topic, self.get_subscriptions_info_by_topic),
                             (EVENT_RECORD.topic, self.get_publishers_info_by_topic)):
            mine = {bytes(i.endpoint_gid) for i in infos(topic) if i.node_name == name}
            if not mine - self._retired:
                return None
            gids |= mine
        return frozenset(gids)

    def _unmatched(self, controller):
        """'' once every reader this node sees is matched by the writer that
        feeds it: its own, and those the controller and the plant report
        (emv_common.readiness); else the first that is not, in words."""
        counts = [(self.get_name(), pub.topic_name, pub.get_subscription_count())
                  for pub in (self._valve, self._ff, self._metrics)]
        counts += [(name, topic, n) for name in (controller, self.params['plant_node'])
                   for topic, n in self.ready.matched(name).items()]
        for name, topic, n in counts:
            if n < (readers := self._readers(topic)):
                return f"{topic} has {readers} readers, {name}'s writer matched {n}"
        return ''

    def _readers(self, topic):
        # a TRANSIENT_LOCAL reader never matches a VOLATILE writer (CONTRACT.md)
        return sum(i.qos_profile.durability != DurabilityPolicy.TRANSIENT_LOCAL
                   for i in self.get_subscriptions_info_by_topic(topic))

    def _subscribed(self, node_name, topic):
        return any(info.node_name == node_name
                   for info in self.get_subscriptions_info_by_topic(topic))

    def _gas_done(self, future, gas):
        self._gas_future = None
        ok = future.result() is not None and all(r.successful for r in future.result().results)
        if not ok:
            self.get_logger().error(f'could not set gas_force_peak = {gas} N on '
                                    f"{self.params['plant_node']}")
        self._gas_applied = gas
        self.get_logger().info(f'gas_force_peak = {gas:+.1f} N from cycle {self.sup.cycle}')

    def _check_seat(self):
        """The next event leaves the seat the valve is on."""
        sup = self.sup
        # (in real time the per-sample topics may lag the last record: not yet news)
        current = self._truth_n is not None and self._truth_n >= (sup.last_n or 0)
        if self.truth and current and self.truth[-1][1] == sup.next_event:
            # the valve moved without us (resumed after the controller finished the
            # cycle in flight, or a miss caught on the seat it left) or not at all
            # (a lost command): the other way, then
            event = sup.next_event = -sup.next_event
            self.get_logger().warning(f'cycle {sup.cycle}: the valve is already '
                                      f"{'closed' if event < 0 else 'open'}; it "
                                      f"{'opens' if event < 0 else 'closes'} instead")

    def _command(self):
        sup = self.sup
        event = sup.next_event
        try:
            ff = sup.feedforward(event)
        except ValueError as err:
            self.get_logger().error(f'{err}: the controller keeps its own feedforward')
            ff = None
        if ff is not None:
            self._ff.publish(wire.pack(FEEDFORWARD, (float(sup.cycle), float(event)),
                                              [(u,) for u in ff[0]], [(y,) for y in ff[1]]))
        cycle, event, n_start = sup.next_command()
        self._commanded = self._controllers()
        self._valve.publish(wire.pack(VALVE_COMMAND, (float(cycle), float(event), float(n_start))))
        self._sent_at = time.monotonic()

    def _controllers(self):
        """Endpoint ids of the event-record publishers (the controllers) now."""
        infos = self.get_publishers_info_by_topic(EVENT_RECORD.topic)
        return {bytes(i.endpoint_gid) for i in infos}

    def _publish_metrics(self, m):
        self._metrics.publish(wire.pack(CYCLE_METRICS, [_wire(m[f]) for f in METRIC_FIELDS]))
        v, tt = m['contact_velocity'], m['travel_time']
        bound = m.get('contact_velocity_bound')
        impact = f'v_c = {v:+.4f} m/s' if v is not None else 'no impact' if bound is None else \
            f'v_c unknown (it changes by {bound:.3f} m/s within the last sample)'
        travel = 'travel -' if tt is None else f'travel {tt * 1e3:.3f} ms'
        self.get_logger().info(f"cycle {m['cycle']} {m['event']} ({len(self.sup.results)} of "
                               f"{self.sup.cycles}): {'landed' if m['landed'] else 'MISS'}, "
                               f"{impact}, {travel}")

    def flush(self, timeout=2.0):
        """Wait until every subscriber acknowledged what was published (reliable
        delivery ends with the publisher: the last metrics must reach the recorder)."""
        if self.context.ok():
            late = [pub.topic_name for pub in (self._metrics, self._ff, self._valve)
                    if not pub.wait_for_all_acked(Duration(seconds=timeout))]
            if late:
                self.get_logger().warning(f'not acknowledged by every subscriber within '
                                          f'{timeout} s: {late}')

    def status(self):
        """Counters for /diagnostics."""
        sup = self.sup
        return {'cycle': sup.cycle, 'cycles': sup.cycles, 'done': sup.done,
                'skipped': len(sup.skipped), 'rejected': dict(self.rejected),
                'resyncs': dict(self.resyncs), 'fault': self.failure or '',
                'warning': f'{len(sup.skipped)} cycle(s) skipped' if sup.skipped else ''}

    def summary(self):
        """Results of the run so far, JSON-ready."""
        return {'cycles': self.sup.results, 'skipped': self.sup.skipped}


def finished(node):
    """The run is over: every cycle done, or it cannot start (``node.failure``)."""
    return node.sup.done or node.failure is not None


def report_on_exit(node):
    """At the end of a run: wait until the last metrics are acknowledged, then
    print the supervisor's one-line JSON result on stderr (the executable's and
    the composed process's exit report)."""
    node.flush()
    print(json.dumps({'done': node.sup.done, 'cycles': len(node.sup.results),
                      'skipped': node.sup.skipped, 'fault': node.failure}), file=sys.stderr)


def main(args=None):
    """Entry point of the ``ilc_supervisor`` executable (exit code 1 on a failure)."""
    return run_node(SupervisorNode, args, until=finished, on_exit=report_on_exit)


if __name__ == '__main__':
    sys.exit(main())
