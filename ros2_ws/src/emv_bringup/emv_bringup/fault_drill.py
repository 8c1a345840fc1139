"""``fault_drill [SCENARIO ...]``: the graph survives each fault, measured.

Every scenario starts plant, controller and ILC supervisor (and, where it
matters, the recorder) as their own processes on a private ROS_DOMAIN_ID,
injects one fault, waits for the run to finish and checks what the graph
did against what it must do.  An in-process ``fault_drill`` node watches
/emv/cycle_metrics, /emv/feedforward and /diagnostics, and is the relay or
the rogue publisher where a scenario needs one.  Prints one table:
scenario, runs passed, outcome, data lost, time to recover; ``--json``
writes every run too.  ``--repeat K`` runs every scenario K times and
``--load N`` runs N busy processes beside the drill (a loaded machine, the
way a CI gate is: a drill that passes only on an idle machine is not
passing).

The tests (tests/test_faults.py) run the same scenarios.
"""

import argparse
import json
import math
import os
import statistics
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import namedtuple
from pathlib import Path

import rclpy
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray

from emv_bringup.load import Load
from emv_common import wire
from emv_common import domains
from emv_common.schema import (CLOCK, CYCLE_METRICS, DIAGNOSTICS, EVENT_RECORD, FEEDFORWARD,
                               MEASUREMENT, VOLTAGE_COMMAND)
from emv_common.wire import EMV_QOS
from emv_controller.base import PHASES

__all__ = ['Graph', 'Result', 'SCENARIOS', 'corrupt_commands', 'main', 'run_scenario']

#: one row of the drill's table; ``problems`` lists every check that failed
Result = namedtuple('Result', 'scenario outcome lost recovery detail problems')

_RAW = '/emv/measurement_raw'   # the plant's measurement, remapped, for the lossy relay


def node_command(pkg, exe):
    """argv of a node executable: ``ros2 run`` where a ros2 CLI exists, else the installed one."""
    if shutil.which('ros2'):
        return ['ros2', 'run', pkg, exe]
    return [os.path.join(get_package_prefix(pkg), 'lib', pkg, exe)]


class Monitor(Node):
    """The drill's own node: watches the run; relay and rogue publisher on request."""

    #: node name; the supervisor waits for it (``wait_for_subscribers``)
    NAME = 'fault_drill'

    def __init__(self, context, drop_every=0, duplicate_every=0):
        super().__init__(self.NAME, context=context)
        self.metrics, self.feedforwards, self.records, self.health = [], [], [], {}
        self.health_at = {}      # node -> monotonic time of its last report
        self.create_subscription(Float64MultiArray, CYCLE_METRICS.topic, lambda m: self.metrics.append(
            (time.monotonic(), dict(zip(CYCLE_METRICS.fields, m.data)))), EMV_QOS)
        self.create_subscription(Float64MultiArray, FEEDFORWARD.topic, lambda m: self.feedforwards.append(
            (time.monotonic(), FEEDFORWARD.unpack(m))), EMV_QOS)
        self.create_subscription(Float64MultiArray, EVENT_RECORD.topic, lambda m: self.records.append(
            (time.monotonic(), EVENT_RECORD.unpack(m))), EMV_QOS)
        self.create_subscription(DiagnosticArray, DIAGNOSTICS, self._on_diagnostics, 10)
        self.rogue = self.create_publisher(Float64MultiArray, VOLTAGE_COMMAND.topic, EMV_QOS)
        self.clock = self.create_publisher(Clock, CLOCK, 10)
        self.relayed = {'forwarded': 0, 'dropped': 0, 'duplicated': 0}
        if drop_every or duplicate_every:
            self._every = (drop_every, duplicate_every)
            self._out = self.create_publisher(Float64MultiArray, MEASUREMENT.topic, EMV_QOS)
            self.create_subscription(Float64MultiArray, _RAW, self._relay, EMV_QOS)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            self.health[status.hardware_id] = {kv.key: kv.value for kv in status.values}
            self.health_at[status.hardware_id] = time.monotonic()

    def report_after(self, node, t, timeout=5.0):
        """``node``'s first /diagnostics values received after time ``t``."""
        end = time.monotonic() + timeout
        while self.health_at.get(node, -math.inf) <= t:
            if time.monotonic() > end:
                raise TimeoutError(f'no /diagnostics report of {node} after the run')
            time.sleep(0.02)
        return self.health[node]

    def _relay(self, msg):
        drop, dup = self._every
        k = self.relayed['forwarded'] + self.relayed['dropped']
        if drop and k % drop == drop - 1:
            self.relayed['dropped'] += 1
            return
        self.relayed['forwarded'] += 1
        self._out.publish(msg)
        if dup and k % dup == dup - 1:
            self.relayed['duplicated'] += 1
            self._out.publish(msg)

    def counter(self, node, key):
        """A number from ``node``'s last /diagnostics report (0 if not reported)."""
        return float(self.health.get(node, {}).get(key, 0))


class Graph:
    """plant, controller, supervisor (, recorder) processes plus the Monitor."""

    def __init__(self, out, domain, cycles=10, recorder=False, sim_time=False, plant_args=(),
                 model='hoffmann2003', **monitor_kwargs):
        self.out = Path(out)
        (self.out / 'logs').mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        config = os.path.join(get_package_share_directory('emv_bringup'), 'config',
                              f'{model}.yaml')
        common = ['--ros-args', '--params-file', config] + (
            ['-p', 'use_sim_time:=true'] if sim_time else [])
        self.state_file = self.out / 'supervisor_state.json'
        self.bag = self.out / 'bag'
        self.cycles = cycles
        self.nodes = {
            'plant': node_command('emv_plant', 'plant_node') + common + list(plant_args),
            'controller': node_command('emv_controller', 'controller_node') + common,
            'supervisor': node_command('emv_ilc', 'ilc_supervisor') + common + [
                '-p', f'cycles:={cycles}', '-p', f'state_file:={self.state_file}',
                '-p', f'wait_for_subscribers:={Monitor.NAME}'] + (
                ['-p', 'wait_for_recorder:=recorder'] if recorder else []),
        }
        if recorder:
            self.nodes['recorder'] = node_command('emv_bringup', 'recorder_node') + common + [
                '-p', f'output:={self.bag}'] + (['-p', 'timestamp:=sim'] if sim_time else [])
        self.procs, self._starts = {}, {}
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.monitor = Monitor(self.context, **monitor_kwargs)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.monitor)
        self._spinning = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while self._spinning and self.context.ok():
            self._executor.spin_once(timeout_sec=0.05)

    def start(self, *names):
        """Start the named nodes (all, recorder first, when none are named)."""
        for name in names or sorted(self.nodes, key=lambda n: n != 'recorder'):
            k = self._starts[name] = self._starts.get(name, 0) + 1
            log = open(self.out / 'logs' / f'{name}-{k}.log', 'w')   # noqa: SIM115 - the child's
            self.procs[name] = subprocess.Popen(self.nodes[name], env=self.env, stdout=log,
                                                stderr=subprocess.STDOUT)
            log.close()

    def kill(self, name, sig=signal.SIGKILL):
        """Send ``sig`` to a node and wait for it to end; returns the time (monotonic)."""
        proc = self.procs[name]
        t = time.monotonic()
        proc.send_signal(sig)
        proc.wait(15)
        return t

    def wait(self, done, timeout, what):
        """Wait until ``done()``; raises TimeoutError naming ``what``."""
        end = time.monotonic() + timeout
        while not done():
            if time.monotonic() > end:
                raise TimeoutError(f'timed out waiting for {what}')
            time.sleep(0.02)

    def wait_metrics(self, n, timeout=60.0):
        self.wait(lambda: len(self.monitor.metrics) >= n, timeout, f'{n} cycle metrics')

    def finish(self, timeout=120.0):
        """Wait for the supervisor to end; its exit report ``{done, cycles, skipped}``.
        Raises TimeoutError quoting the end of its log (the drill's folder is
        gone with the test's)."""
        proc = self.procs['supervisor']
        k = self._starts['supervisor']
        log = self.out / 'logs' / f'supervisor-{k}.log'
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            tail = ' | '.join(log.read_text().splitlines()[-4:])
            raise TimeoutError(f'the supervisor (start {k}) still runs after {timeout} s; '
                               f'its log ends: {tail}') from None
        lines = log.read_text().splitlines()
        report = next((json.loads(x) for x in reversed(lines) if x.startswith('{')), None)
        return dict(report or {}, returncode=proc.returncode)

    def close(self):
        """SIGINT to every node still running (SIGKILL after 10 s), then the Monitor."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._spinning = False
        self._thread.join(5)
        self._executor.shutdown()
        self.monitor.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _metrics_after(graph, t):
    return [m for when, m in graph.monitor.metrics if when > t]


def _recovery(graph, t):
    after = [when for when, _ in graph.monitor.metrics if when > t]
    return after[0] - t if after else None


def _finished(graph, report, problems, after=None):
    if not report.get('done') or report.get('returncode') != 0:
        problems.append(f'supervisor did not finish its cycles: {report}')
    missed = [int(m['cycle']) for m in (after or [m for _, m in graph.monitor.metrics])
              if not m['landed']]
    if missed:
        problems.append(f'cycles {missed} missed after the fault')


def _kill_and_restart(graph, name, pause, while_down=lambda: None):
    """Kill ``name`` after 3 cycles, call ``while_down()``, restart it ``pause`` s
    later and let the run finish: ``(t_kill, t_up, report, problems, down)``."""
    graph.start()
    graph.wait_metrics(3)
    t_kill = graph.kill(name)
    # the cycles the kill caught in flight (the last one with metrics, its record
    # possibly cut short, and the next one) are the fault's; the rest must land
    in_flight = max(int(m['cycle']) for _, m in graph.monitor.metrics) + 1
    down = while_down()
    time.sleep(pause)
    t_up = time.monotonic()
    graph.start(name)
    report = graph.finish()
    problems = []
    _finished(graph, report, problems, [m for _, m in graph.monitor.metrics
                                        if int(m['cycle']) > in_flight])
    return t_kill, t_up, report, problems, down


def controller_restart(graph):
    """The controller is killed mid-run and restarted 0.5 s later."""
    t_kill, _, report, problems, _ = _kill_and_restart(graph, 'controller', 0.5)
    skipped = report.get('skipped', [])
    # a cycle lost with the controller taught nothing: the next one of its
    # direction gets the same feedforward (learning resumes from the last good one)
    by_cycle = {int(ff[0][0]): ff for _, ff in graph.monitor.feedforwards}
    for cycle, event, _ in skipped:
        nxt = next((by_cycle[c] for c in sorted(by_cycle)
                    if c > cycle and by_cycle[c][0][1] == event), None)
        if cycle not in by_cycle or nxt is None or nxt[1:] != by_cycle[cycle][1:]:
            problems.append(f'event {event:+d} did not resume from its last feedforward')
    return Result('controller killed, restarted', 'recovered' if not problems else 'FAILED',
                  f'{len(skipped)} cycle(s)', _recovery(graph, t_kill),
                  f'skipped {[(c, r) for c, _, r in skipped]}', problems)


def _applied_feedforward(header, rows):
    """What the controller applied in one event record: ``(u_pre, y_r)``, the
    catching coil's preset voltage by sample (the core's: the resistance
    correction ``dr i`` taken off) and the reference by sample from the switch
    until the first landing (wire coordinates)."""
    h, smp = EVENT_RECORD.header, EVENT_RECORD.samples
    opening = header[h.i_event] < 0
    u, i = (smp.i_u_l, smp.i_i_l) if opening else (smp.i_u_u, smp.i_i_u)
    dr = header[h.i_dr_l] if opening else header[h.i_dr_u]
    phases = [PHASES[int(r[smp.i_phase])] for r in rows]
    u_pre = {int(r[smp.i_k]): r[u] - dr * r[i] if r[u] else 0.0
             for r, p in zip(rows, phases) if p == 'preset'}
    y_r = {}
    for r, p in zip(rows, phases):
        if p == 'feedback':
            y_r[int(r[smp.i_k] - header[h.i_switch_index])] = r[smp.i_y_r]
        elif y_r:
            break       # landed (a re-caught armature tracks the seat, not y_r)
    return u_pre, y_r


def supervisor_restart(graph):
    """The supervisor is killed mid-run and restarted; it resumes from its state file.

    Checked on what the (never restarted) controller applied in the resumed
    cycle, from its event record: the drill's own subscription may discover
    the new supervisor's publishers only after the few cycles it has left."""
    t_kill, t_up, report, problems, state = _kill_and_restart(
        graph, 'supervisor', 0.3, lambda: json.loads(graph.state_file.read_text()))
    h = EVENT_RECORD.header
    record = next((rec for when, rec in graph.monitor.records
                   if when > t_up and int(rec[0][h.i_cycle]) == state['cycle']), None)
    if record is None:
        problems.append('no event record of the resumed cycle')
    else:
        header, rows = record
        event = int(header[h.i_event])
        saved = state['learners'][str(event)]
        u_pre, y_r = _applied_feedforward(header, rows)
        # the learner keeps the opening frame; a closing event's y_r is mirrored on the
        # wire; a learner without a reference leaves the controller its own
        want_u = saved['u_pre']
        want_y = [-event * y for y in saved['y_r']]
        if not u_pre or \
                any(u != want_u[min(k, len(want_u) - 1)] for k, u in u_pre.items()) or \
                (want_y and (not y_r or any(y != want_y[min(j, len(want_y) - 1)]
                                            for j, y in y_r.items()))):
            problems.append('the resumed cycle did not apply the feedforward of the state file')
        if saved['cycle'] == 0:
            problems.append('nothing had been learned before the kill')
    lost = len(report.get('skipped', [])) - len(state['skipped'])
    return Result('supervisor killed, resumed from state file',
                  'recovered' if not problems else 'FAILED', f'{lost} cycle(s)',
                  _recovery(graph, t_kill), f"resumed at cycle {state['cycle']}", problems)


def plant_restart(graph):
    """The plant is killed mid-run and restarted (sample 0, valve closed)."""
    t_kill, _, report, problems, _ = _kill_and_restart(graph, 'plant', 0.3)
    try:
        graph.wait(lambda: graph.monitor.counter('controller_node', 'plant_restarts') == 1, 5.0,
                   'the controller to report the plant restart')
    except TimeoutError as err:
        problems.append(str(err))
    skipped = report.get('skipped', [])
    return Result('plant killed, restarted', 'recovered' if not problems else 'FAILED',
                  f'{len(skipped)} cycle(s)', _recovery(graph, t_kill),
                  f'skipped {[(c, r) for c, _, r in skipped]}', problems)


def measurement_faults(graph):
    """A lossy link: every 211th measurement dropped, every 101st duplicated."""
    graph.start()
    report = graph.finish()
    t_end = time.monotonic()
    problems = []
    _finished(graph, report, problems)
    if report.get('skipped'):
        problems.append(f"cycles skipped: {report['skipped']}")
    relayed = graph.monitor.relayed
    if not (relayed['dropped'] and relayed['duplicated']):
        problems.append(f'the relay injected no faults: {relayed}')
    health = graph.monitor.report_after('plant_node', t_end)
    # a duplicate (or a sample re-published while the controller waited) is answered
    # again: the plant counts the second answer as a duplicate, never as rejected
    rejected = _rejected_by_cause(health)
    if rejected:
        problems.append(f'unexpected rejections {rejected} for {relayed}')
    return Result('dropped / duplicated measurements', 'recovered' if not problems else 'FAILED',
                  '0 cycles', None, f"{relayed['dropped']} dropped (re-published), "
                  f"{relayed['duplicated']} duplicated, {health.get('duplicates', '?')} "
                  'duplicate answers ignored', problems)


def _rejected_by_cause(health):
    return {k.split('.', 1)[1]: float(v) for k, v in health.items()
            if k.startswith('rejected.') and float(v)}


def corrupt_commands():
    """100 voltage commands no plant may apply, 20 of each kind."""
    out = []
    for k in range(20):
        msgs = [wire.pack(VOLTAGE_COMMAND, (float(k), float('nan'), 0.0)),
                wire.pack(VOLTAGE_COMMAND, (float(k), 0.0, float('inf'))),
                wire.pack(VOLTAGE_COMMAND, (k + 0.5, 1.0, 1.0))]
        wrong_label = wire.pack(VOLTAGE_COMMAND, (float(k), 1.0, 1.0))
        wrong_label.layout.dim[0].label = 'n,u_u,u_l'
        short = wire.message(VOLTAGE_COMMAND)
        short.data = [float(k), 1.0]
        out += msgs + [wrong_label, short]
    return out


#: what the plant must reject of :func:`corrupt_commands`, per cause
CORRUPT_CAUSES = {'non_finite': 40.0, 'bad_index': 20.0, 'label': 20.0, 'field_count': 20.0}


def _undisturbed_metrics(graph):
    """Cycle metrics of the same graph without a fault (its own domain and folder)."""
    domain = domains.claim()
    ref = Graph(graph.out / 'undisturbed', domain, cycles=graph.cycles)
    try:
        ref.start()
        report = ref.finish()
        if not report.get('done'):
            raise TimeoutError(f'the undisturbed run did not finish: {report}')
        return [m for _, m in ref.monitor.metrics]
    finally:
        ref.close()
        domains.release(domain)


def _bits(metrics):
    # repr round-trips a float exactly and makes NaN equal to NaN
    return {k: repr(v) for k, v in metrics.items()}


def rogue_burst(graph):
    """A rogue node publishes 100 corrupt voltage commands mid-run: the plant
    rejects exactly those (per cause) and the run is the undisturbed one, to
    the last bit (lock-step does not depend on timing)."""
    reference = _undisturbed_metrics(graph)
    graph.start()
    graph.wait_metrics(2)
    graph.wait(lambda: graph.monitor.rogue.get_subscription_count() > 0, 5.0, 'the plant')
    for msg in corrupt_commands():
        graph.monitor.rogue.publish(msg)
    report = graph.finish()
    t_end = time.monotonic()
    problems = []
    _finished(graph, report, problems)
    health = {}
    try:
        health = graph.monitor.report_after('plant_node', t_end)
    except TimeoutError as err:
        problems.append(str(err))
    rejected = _rejected_by_cause(health)
    if rejected != CORRUPT_CAUSES:
        problems.append(f'the plant rejected {rejected}, the burst held {CORRUPT_CAUSES}')
    metrics = [m for _, m in graph.monitor.metrics]
    if list(map(_bits, metrics)) != list(map(_bits, reference)):
        differ = [int(a['cycle']) for a, b in zip(metrics, reference) if _bits(a) != _bits(b)]
        problems.append(f'the run differs from the undisturbed one: {len(metrics)} vs '
                        f'{len(reference)} cycles, cycles {differ} differ')
    total = sum(rejected.values())
    return Result('100 corrupt voltage commands', 'rejected all' if not problems else 'FAILED',
                  '0 cycles', None, f'{total:.0f} rejected by the plant, '
                  f"{health.get('duplicates', '?')} duplicate answers; run identical to the "
                  'undisturbed one' if not problems else f'{total:.0f} rejected', problems)


def clock_jump(graph):
    """Sim time on every node; /clock jumps 1000 s ahead and back to 0 mid-run."""
    graph.start()
    graph.wait_metrics(3)
    t_jump = time.monotonic()
    for sec in (1000, 0):
        msg = Clock()
        msg.clock.sec = sec
        graph.monitor.clock.publish(msg)
        time.sleep(0.05)
    report = graph.finish()
    graph.kill('recorder', signal.SIGINT)
    problems = []
    _finished(graph, report, problems, _metrics_after(graph, t_jump))
    counts = _bag_counts(graph.bag)
    for topic in (EVENT_RECORD.topic, CYCLE_METRICS.topic):
        if counts.get(topic) != graph.cycles:
            problems.append(f'{topic}: {counts.get(topic)} in the bag, {graph.cycles} published')
    return Result('sim-time clock jumps', 'unaffected' if not problems else 'FAILED',
                  f'{graph.cycles * 2 - sum(counts.get(t, 0) for t in (EVENT_RECORD.topic, CYCLE_METRICS.topic))} messages',
                  None, 'timers on the steady clock; bag complete', problems)


def recorder_kill(graph):
    """The recorder is SIGKILLed mid-run; bag_recover rebuilds a bag from what it left."""
    from emv_bringup.recover import recover
    graph.start()
    graph.wait_metrics(graph.cycles - 5)
    graph.kill('recorder')
    before = len(graph.monitor.metrics)      # published before the kill, at least
    report = graph.finish()
    problems = []
    _finished(graph, report, problems)
    counts = recover(graph.bag, graph.out / 'recovered')
    got = _bag_counts(graph.out / 'recovered')
    if got != counts:
        problems.append(f'recovered bag reads {got}, wrote {counts}')
    # every closed chunk is kept, the open one (whatever it held) lost, nothing later
    # (one more than the drill had seen: the recorder may have taken one in flight)
    kept = got.get(CYCLE_METRICS.topic, 0)
    if not 0 < kept <= before + 1:
        problems.append(f'{kept} cycle metrics recovered of the {before} published before '
                        'the kill')
    return Result('recorder SIGKILLed mid-run', 'recovered bag' if not problems else 'FAILED',
                  f'the open chunk ({max(before - kept, 0)} cycles)', None,
                  f'bag_recover: {sum(counts.values())} messages, {kept} cycles', problems)


def _bag_counts(bag):
    from rosbags.highlevel import AnyReader
    with AnyReader([Path(bag)]) as reader:
        out = {}
        for c in reader.connections:
            out[c.topic] = out.get(c.topic, 0) + c.msgcount
        return out


#: name -> (scenario, Graph options)
SCENARIOS = {
    'controller_restart': (controller_restart, {}),
    'supervisor_restart': (supervisor_restart, {}),
    'plant_restart': (plant_restart, {}),
    'measurement_faults': (measurement_faults, {
        'plant_args': ['-r', f'{MEASUREMENT.topic}:={_RAW}', '-p', 'republish_period:=0.02'],
        'drop_every': 211, 'duplicate_every': 101}),
    'rogue_burst': (rogue_burst, {}),
    'clock_jump': (clock_jump, {'recorder': True, 'sim_time': True}),
    'recorder_kill': (recorder_kill, {'recorder': True, 'cycles': 40}),
}


def run_scenario(name, out, domain, cycles=10):
    """Run one scenario in ``out`` on ``domain``; its :class:`Result`."""
    scenario, options = SCENARIOS[name]
    options = dict({'cycles': cycles}, **options)
    graph = Graph(out, domain, **options)
    try:
        return scenario(graph)
    except (TimeoutError, subprocess.TimeoutExpired) as err:
        return Result(name, 'FAILED', '?', None, str(err), [str(err)])
    finally:
        graph.close()


def table(runs, load=0):
    """The drill's table as text lines: one row per scenario over its runs."""
    rows = [('scenario', 'runs passed', 'load', 'outcome', 'data lost', 'time to recover',
             'detail')]
    for name, results in runs.items():
        passed = [r for r in results if not r.problems]
        shown = next((r for r in results if r.problems), results[-1])
        times = [r.recovery for r in passed if r.recovery is not None]
        recovery = '-' if not times else (f'{times[0]:.2f} s' if len(times) == 1 else
                                          f'{statistics.median(times):.2f} s (median; '
                                          f'{min(times):.2f}-{max(times):.2f})')
        rows.append((shown.scenario, f'{len(passed)} of {len(results)}', str(load),
                     shown.outcome, shown.lost, recovery, shown.detail))
    widths = [max(len(str(row[i])) for row in rows) for i in range(len(rows[0]) - 1)]
    return [' | '.join(str(c).ljust(w) for c, w in zip(row, widths + [0])) for row in rows]


def main(argv=None):
    """Entry point of the ``fault_drill`` executable (exit 1 if any run failed)."""
    ap = argparse.ArgumentParser(prog='fault_drill', description=__doc__.split('\n')[0])
    ap.add_argument('scenarios', nargs='*', help=f"default: all of {', '.join(SCENARIOS)}")
    ap.add_argument('--out', default='out/fault_drill', help='logs, state files and bags')
    ap.add_argument('--cycles', type=int, default=10, help='valve cycles per scenario')
    ap.add_argument('--repeat', type=int, default=1, help='runs of every scenario')
    ap.add_argument('--load', type=int, default=0,
                    help='busy processes beside the drill (2 loads both cores here)')
    ap.add_argument('--json', help='also write every run to this JSON file')
    a = ap.parse_args(argv)
    unknown = set(a.scenarios) - set(SCENARIOS)
    if unknown:
        ap.error(f'unknown scenario(s) {sorted(unknown)}; choose from {list(SCENARIOS)}')
    if a.repeat < 1 or a.load < 0:
        ap.error('--repeat needs >= 1 and --load >= 0')
    names = a.scenarios or list(SCENARIOS)
    runs = {name: [] for name in names}
    with Load(a.load):
        for rep in range(a.repeat):
            for name in names:
                out = Path(a.out) / (f'{rep}' if a.repeat > 1 else '') / name
                if out.exists():
                    shutil.rmtree(out)
                print(f'fault_drill: {name}' + (f' (run {rep + 1} of {a.repeat})'
                                                if a.repeat > 1 else '') +
                      (f', load {a.load}' if a.load else '') + ' ...', flush=True)
                domain = domains.claim()
                try:
                    r = run_scenario(name, out, domain, a.cycles)
                finally:
                    domains.release(domain)
                runs[name].append(r)
                print(f'  {r.outcome}: {r.detail}' + ''.join(f'\n  problem: {p}'
                                                          for p in r.problems), flush=True)
    print('\n'.join(table(runs, a.load)))
    if a.json:
        Path(a.json).write_text(json.dumps({'load': a.load, 'runs': {
            name: [r._asdict() for r in results] for name, results in runs.items()}}, indent=1))
    return 0 if not any(r.problems for results in runs.values() for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
