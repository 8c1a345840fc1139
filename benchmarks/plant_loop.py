"""Benchmark of the plant loop: the simulator alone, and the lock-step loop through ROS.

Run ``benchmarks/run_plant.sh [--json PATH] [options]`` (it sets up and sources
the environment first), or ``python benchmarks/plant_loop.py`` in a shell that
sourced ``scripts/env.sh``.  About a minute on a 2-core machine with the
defaults; ``--help`` lists the knobs.  Exit code 1 if a check below fails.

1. In process, no ROS (the reference: the ceiling).  For each model of
   ``emv_plant.models.MODELS``: a full valve event in free flight, i.e. a new
   ``Simulator(model, 1e-4)`` (armature on the upper seat, no holding flux),
   then ``event`` samples (400) with a constant lower-coil voltage ``u_l``
   (``LANDING_U_L``) and ``u_u`` = 0; events repeated up to ``samples``
   (20,000) samples.  Timed twice: ``Simulator.step`` alone (samples/s, us
   per sample) and ``step`` + ``Sensors(model).read(sim.state)`` (us per
   sample: the simulation work plant_node does per sample).  Each figure is
   the best of ``repeats`` runs (a ceiling; interference only slows a run
   down).  An untimed check asserts that the event lands on the lower seat.

   A second reference matches the ROS run's workload without ROS:
   ``emv_plant.plant.Plant`` for hoffmann2003 with plant_node's default
   parameters, u_l = u_u = 0 from the start, and per sample
   ``Plant.command`` + ``Plant.measurement`` + ``Simulator.truth`` (all that
   plant_node computes per sample besides filling and publishing messages).

2. Lock-step through ROS: ``plant_node`` (model hoffmann2003) and
   ``open_loop_node`` (u_l = 0, samples = N, answers measurement n with
   command n, exits after N) as two subprocesses, on a private random
   ROS_DOMAIN_ID in 100..200 with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
   With u_l = 0 the armature oscillates freely about mid-stroke and never
   touches a seat.  ``ros_runs`` (3) runs with fresh processes; the median
   is reported, with every run's figure.

   Rate method: this process takes short probes of /emv/plant_truth, a
   topic the plant publishes once per sample anyway.  A probe creates a
   BEST_EFFORT, depth-1 subscription, takes the first message with n >= a
   threshold and destroys the subscription again; so between probes the two
   nodes run exactly as on a bench, with no third reader and no third busy
   process on the two cores.  A probe keeps the sample index n and the
   message's *source timestamp* (stamped by the plant's middleware when it
   publishes), so the probe's own wake-up latency does not enter.  The first
   probe waits for n >= ``warmup`` (1,000), i.e. after discovery and start-up;
   further probes follow about every ``probe_interval`` (1 s) while enough
   samples are left.  rate = (n_last - n_first) / (ts_last - ts_first), so
   start-up, discovery and shutdown are outside the window by construction;
   the table also gives the lowest and highest rate between consecutive
   probes, and the CPU time per sample that each node's process used over
   the window (``/proc/PID/stat``, all threads).

   Loop period percentiles (``--no-period`` skips them): after the rate
   window one probe subscription (BEST_EFFORT, deep queue) stays for about
   ``period_samples`` (2,000) samples *without being spun*, so the
   middleware queues the messages and no Python runs in this process; then
   the queue is drained.  p50/p99/max of the source-timestamp differences of
   consecutive samples n, n + 1 are the plant's per-sample period: one round
   trip plant -> controller -> plant plus one integration.  A third reader
   exists during this window only (the middleware delivers to it), so the
   percentiles are slightly perturbed; the rate above is not.

3. The table gives each ROS figure beside its no-ROS reference from the same
   run; ratio = ROS loop rate / no-ROS rate of hoffmann2003 (free-flight
   event, ``Simulator.step``), and also against the matched plant_node work.
   ``--json PATH`` writes all figures (per run too).  The plant's shutdown
   status line (samples integrated, rejected commands) is checked.  The
   share of the machine's CPU that *other* processes used during the
   in-process part and during the rate windows (``/proc/stat`` minus this
   process and its two nodes) is printed; above 5 % a warning says the
   figures are low and noisy (the two nodes keep both cores nearly busy).

Subprocesses get SIGINT and are waited for, also on error, Ctrl-C or
SIGTERM; on Linux they also get SIGINT should this process die
(PR_SET_PDEATHSIG).  ``measure_lockstep`` can be imported and given another
``plant_cmd`` (e.g. a plant spun by another executor).
"""

import argparse
import ast
import json
import math
import os
import platform
import random
import signal
import statistics
import subprocess
import sys
import tempfile
import time

from emv_plant.models import MODELS
from emv_plant.sensors import Sensors
from emv_plant.simulator import Simulator
from processes import (INSTALL, ROOT, OtherLoad, cpu_s, percentile, read_log, start_process,
                       stop_process)

PLANT_NODE = os.path.join(INSTALL, 'emv_plant', 'lib', 'emv_plant', 'plant_node')
OPEN_LOOP_NODE = os.path.join(INSTALL, 'emv_controller', 'lib', 'emv_controller',
                              'open_loop_node')
SAMPLE_TIME = 1.0e-4
ROS_MODEL = 'hoffmann2003'

#: lower-coil voltage (V) of the free-flight event: enough to land on the lower
#: seat within 400 samples.  hoffmann2003_printed needs >= 190 V (150 V leaves it
#: at -3.90 mm of -4.0 mm), so it gets its rig supply of 200 V.
LANDING_U_L = {'hoffmann2003': 110.0, 'hoffmann2003_printed': 200.0,
               'peterson2006': 60.0, 'chung2007': 20.0}


# -- 1. in process, no ROS -----------------------------------------------------

def _event_loop(model, u_l, samples, event, sensors=None):
    """Step ``samples`` samples in events of ``event``; return (seconds, stats)."""
    read = sensors.read if sensors is not None else None
    done = events = landed = substeps = stiff = 0
    t0 = time.perf_counter()
    while done < samples:
        sim = Simulator(model, SAMPLE_TIME)
        step = sim.step
        k = min(event, samples - done)
        hit = False
        if read is None:
            for _ in range(k):
                if step(u_l, 0.0):
                    hit = True
        else:
            for _ in range(k):
                if step(u_l, 0.0):
                    hit = True
                read(sim.state)
        done += k
        events += 1
        landed += hit   # any impact; _lands() checks that it is the lower seat
        substeps += sim.substeps_taken
        stiff += sim.stiff_samples
    seconds = time.perf_counter() - t0
    return seconds, {'events': events, 'events_with_impact': landed,
                     'substeps_per_sample': substeps / samples, 'stiff_samples': stiff}


def _lands(model, u_l, event):
    """Whether the event records an impact on the lower seat (untimed check)."""
    sim = Simulator(model, SAMPLE_TIME)
    for _ in range(event):
        if any(c.seat == -1 for c in sim.step(u_l, 0.0)):
            return True
    return False


def bench_models(samples, event, repeats):
    """Samples/s of Simulator.step and us/sample of step + Sensors.read, per model."""
    out = {}
    for name, cls in MODELS.items():
        model = cls()
        sensors = Sensors(model)
        u_l = LANDING_U_L[name]
        t_step, t_read = [], []
        stats = None
        for _ in range(repeats):
            s, stats = _event_loop(model, u_l, samples, event)
            t_step.append(s)
            s, _ = _event_loop(model, u_l, samples, event, sensors)
            t_read.append(s)
        step_s = min(t_step)
        read_s = min(t_read)
        out[name] = {
            'u_l_V': u_l, 'samples': samples, 'event_samples': event, 'repeats': repeats,
            'lands_on_lower_seat': _lands(model, u_l, event),
            'events': stats['events'], 'events_with_impact': stats['events_with_impact'],
            'substeps_per_sample': stats['substeps_per_sample'],
            'stiff_samples': stats['stiff_samples'],
            'step_samples_per_s': samples / step_s,
            'step_us_per_sample': 1e6 * step_s / samples,
            'step_read_us_per_sample': 1e6 * read_s / samples,
            'step_read_samples_per_s': samples / read_s,
        }
    return out


def bench_plant_work(samples, repeats):
    """The ROS run's per-sample plant work without ROS (hoffmann2003, u = 0)."""
    from emv_plant.parameters import check
    from emv_plant.plant import Plant
    times = []
    for _ in range(repeats):
        plant = Plant(check({'model': ROS_MODEL}))
        command, measurement, truth = plant.command, plant.measurement, plant.sim.truth
        t0 = time.perf_counter()
        for n in range(samples):
            command(float(n), 0.0, 0.0)
            measurement()
            truth()
        times.append(time.perf_counter() - t0)
    s = min(times)
    return {'model': ROS_MODEL, 'u_l_V': 0.0, 'samples': samples, 'repeats': repeats,
            'samples_per_s': samples / s, 'us_per_sample': 1e6 * s / samples}


# -- 2. lock-step through ROS --------------------------------------------------

def _plant_status(text):
    """The dict of plant_node's shutdown line 'plant_node status: {...}', or None."""
    for line in reversed(text.splitlines()):
        if 'plant_node status: ' in line:
            try:
                return ast.literal_eval(line.split('plant_node status: ', 1)[1].strip())
            except (ValueError, SyntaxError):
                return None
    return None


class Probe:
    """Short-lived subscriptions to /emv/plant_truth in this process."""

    def __init__(self, domain_id, procs):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from emv_common import wire
        from emv_common.schema import PLANT_TRUTH
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('plant_loop_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.msg_type = type(wire.message(PLANT_TRUTH))
        self.topic = PLANT_TRUTH.topic
        self.qos = lambda depth: QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                                            history=HistoryPolicy.KEEP_LAST, depth=depth)
        self.procs = procs

    def _check_alive(self):
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f'{name} exited early with code {proc.returncode}')

    def collect(self, min_n, timeout, hold_s=0.0, depth=1):
        """Subscribe until a message with n >= min_n comes; return ``[(n, source_ts_s)]``.

        With ``hold_s`` > 0 the subscription then stays for ``hold_s`` s
        *without spinning* (the middleware queues up to ``depth`` messages,
        no Python runs here), and all queued messages are returned.
        """
        got = []

        def on_truth(msg, info):
            n = msg.data[0]
            if n >= min_n:
                got.append((n, info['source_timestamp'] * 1e-9))

        sub = self.node.create_subscription(self.msg_type, self.topic, on_truth,
                                            self.qos(depth))
        try:
            deadline = time.monotonic() + timeout
            while not got:
                self.executor.spin_once(timeout_sec=0.05)
                if not got:
                    self._check_alive()
                    if time.monotonic() > deadline:
                        raise TimeoutError(f'no {self.topic} sample n >= {min_n} '
                                           f'within {timeout} s')
            if hold_s > 0.0:
                time.sleep(hold_s)
                # drain what was queued during the hold; stop at the first message
                # published after it (source timestamps are system time)
                hold_end = time.time()
                idle = 0
                while idle < 3 and got[-1][1] < hold_end:
                    before = len(got)
                    self.executor.spin_once(timeout_sec=0.01)
                    idle = idle + 1 if len(got) == before else 0
                got = [m for m in got if m[1] < hold_end]
        finally:
            self.node.destroy_subscription(sub)
        return got

    def close(self):
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


def _lockstep_window(probe, procs, samples, warmup, probe_interval, period_samples, deadline):
    """The probes of one run (see the module docstring); returns the figures."""
    margin = max(500, samples // 20)
    out = {}
    points = probe.collect(warmup, max(1.0, deadline - time.monotonic()))[:1]
    cpu0 = {name: cpu_s(p.pid) for name, p in procs.items()}
    other = OtherLoad([p.pid for p in procs.values()])
    # probes about every probe_interval s while the run has samples left
    # (the first gap is short, to estimate the rate)
    interval, rate = min(0.5, probe_interval), None
    reserve = margin + (int(1.5 * period_samples) if period_samples else 0)
    while True:
        if rate is not None:
            interval = min(probe_interval, 0.8 * (samples - reserve - points[-1][0]) / rate)
            if interval < 0.2:
                break
        time.sleep(interval)
        if time.monotonic() > deadline:
            raise TimeoutError('lock-step run exceeded its time limit')
        points.append(probe.collect(points[-1][0] + 1, 30.0)[0])
        (n0, t0), (n1, t1) = points[-2], points[-1]
        rate = (n1 - n0) / (t1 - t0)
    cpu1 = {name: cpu_s(p.pid) for name, p in procs.items()}
    out['other_cpu_share'] = other.share()
    (n0, t0), (n1, t1) = points[0], points[-1]
    rates = [(b[0] - a[0]) / (b[1] - a[1]) for a, b in zip(points, points[1:])]
    out.update({
        'samples_per_s': (n1 - n0) / (t1 - t0), 'us_per_sample': 1e6 * (t1 - t0) / (n1 - n0),
        'window_first_n': int(n0), 'window_samples': int(n1 - n0), 'window_s': t1 - t0,
        'probes': len(points), 'interval_rate_min': min(rates), 'interval_rate_max': max(rates),
        # CPU time per sample over the window, both nodes, all threads
        'cpu_us_per_sample': {name: 1e6 * (cpu1[name] - cpu0[name]) / (n1 - n0)
                              for name in procs}})
    if period_samples:
        msgs = probe.collect(n1 + 1, 30.0, hold_s=period_samples / out['samples_per_s'],
                             depth=2 * period_samples)
        periods = sorted(tb - ta for (na, ta), (nb, tb) in zip(msgs, msgs[1:]) if nb == na + 1)
        out.update({
            'period_messages': len(msgs), 'period_pairs': len(periods),
            'period_mean_us': 1e6 * statistics.fmean(periods) if periods else math.nan,
            'period_p50_us': 1e6 * percentile(periods, 50),
            'period_p99_us': 1e6 * percentile(periods, 99),
            'period_max_us': 1e6 * periods[-1] if periods else math.nan})
    return out


def measure_lockstep(samples=20000, warmup=1000, probe_interval=1.0, period_samples=2000,
                     plant_cmd=None, domain_id=None, timeout=120.0):
    """Lock-step rate of plant_node + open_loop_node, one run (see the module docstring)."""
    domain_id = domain_id if domain_id is not None else random.randint(100, 200)
    if plant_cmd is None:
        plant_cmd = [PLANT_NODE, '--ros-args', '-p', f'model:={ROS_MODEL}']
    loop_cmd = [OPEN_LOOP_NODE, '--ros-args', '-p', 'u_l:=0.0', '-p', f'samples:={samples}']
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'   # this process's probes
    plant = loop = probe = None
    plant_log = tempfile.TemporaryFile()
    loop_log = tempfile.TemporaryFile()
    result = {'samples': samples, 'model': ROS_MODEL, 'u_l_V': 0.0, 'domain_id': domain_id,
              'plant_cmd': plant_cmd}
    loop_rc = plant_rc = None
    failed = True
    try:
        # both nodes before this process's middleware threads exist (fork + threads)
        plant = start_process(plant_cmd, env, plant_log)
        t_spawn = time.monotonic()
        loop = start_process(loop_cmd, env, loop_log)
        procs = {'plant_node': plant, 'open_loop_node': loop}
        probe = Probe(domain_id, procs)
        deadline = t_spawn + timeout
        result.update(_lockstep_window(probe, procs, samples, warmup, probe_interval,
                                       period_samples, deadline))
        loop_rc = loop.wait(max(1.0, deadline - time.monotonic()))
        result['open_loop_wall_s'] = time.monotonic() - t_spawn
        failed = False
    finally:
        # the probe first, then the controller, then the plant
        try:
            if probe is not None:
                probe.close()
        finally:
            try:
                loop_rc = stop_process(loop)
            finally:
                plant_rc = stop_process(plant)
        plant_text, loop_text = read_log(plant_log), read_log(loop_log)
        plant_log.close()
        loop_log.close()
        if failed:
            print(f'plant_loop: lock-step run failed; plant_node output:\n{plant_text[-2000:]}\n'
                  f'open_loop_node output:\n{loop_text[-2000:]}', file=sys.stderr)
    status = _plant_status(plant_text)
    result.update({'open_loop_rc': loop_rc, 'plant_rc': plant_rc, 'plant_status': status})
    problems = []
    if loop_rc != 0:
        problems.append(f'open_loop_node exited with {loop_rc}: {loop_text[-500:]}')
    if plant_rc != 0:
        problems.append(f'plant_node exited with {plant_rc}: {plant_text[-500:]}')
    if status is None:
        problems.append(f'no plant_node status line: {plant_text[-500:]}')
    elif status.get('sample') != samples or status.get('rejected'):
        problems.append(f'plant_node status {status}, expected sample {samples}, no rejects')
    result['problems'] = problems
    return result


def measure_lockstep_runs(runs, **kwargs):
    """``runs`` fresh lock-step runs; the median rate and every run."""
    each = [measure_lockstep(**kwargs) for _ in range(runs)]
    rates = [r['samples_per_s'] for r in each]
    out = {'runs': each, 'samples': each[0]['samples'], 'model': ROS_MODEL, 'u_l_V': 0.0,
           'samples_per_s': statistics.median(rates),
           'us_per_sample': 1e6 / statistics.median(rates),
           'run_rate_min': min(rates), 'run_rate_max': max(rates),
           'interval_rate_min': min(r['interval_rate_min'] for r in each),
           'interval_rate_max': max(r['interval_rate_max'] for r in each),
           'problems': [p for r in each for p in r['problems']],
           'other_cpu_share': max(r['other_cpu_share'] for r in each)}
    for name in ('plant_node', 'open_loop_node'):
        out.setdefault('cpu_us_per_sample', {})[name] = statistics.median(
            r['cpu_us_per_sample'][name] for r in each)
    if all('period_p50_us' in r for r in each):
        for key in ('period_p50_us', 'period_p99_us'):
            out[key] = statistics.median(r[key] for r in each)
        out['period_max_us'] = max(r['period_max_us'] for r in each)
        out['period_pairs'] = sum(r['period_pairs'] for r in each)
    return out


# -- 3. report -----------------------------------------------------------------

def _fmt(x, digits=0):
    return 'n/a' if x is None or (isinstance(x, float) and math.isnan(x)) else f'{x:,.{digits}f}'


def report(inproc, work, ros):
    """The table printed to stdout."""
    first = next(iter(inproc.values()))
    lines = ['', f"In process, no ROS: Simulator(model, 1e-4), free-flight valve events of "
             f"{first['event_samples']} samples from the upper seat, u_u = 0,",
             f"{first['samples']:,} samples per model, best of {first['repeats']} runs",
             f"{'model':<22}{'u_l V':>7}{'impacts':>9}{'substeps':>10}{'step /s':>10}"
             f"{'step us':>9}{'+read us':>10}"]
    for name, r in inproc.items():
        impacts = f"{r['events_with_impact']}/{r['events']}"
        if not r['lands_on_lower_seat']:
            impacts += ' (does not land!)'
        lines.append(f"{name:<22}{r['u_l_V']:>7.0f}{impacts:>9}{r['substeps_per_sample']:>10.2f}"
                     f"{_fmt(r['step_samples_per_s']):>10}{r['step_us_per_sample']:>9.1f}"
                     f"{r['step_read_us_per_sample']:>10.1f}")
    lines.append(f"{'plant_node work':<22}{0:>7.0f}{'-':>9}{'':>10}"
                 f"{_fmt(work['samples_per_s']):>10}{work['us_per_sample']:>9.1f}{'':>10}"
                 f'   ({ROS_MODEL}: Plant.command + measurement + truth)')
    if ros is None:
        return '\n'.join(lines)
    ref = inproc[ROS_MODEL]
    r = ros
    runs = r['runs']
    cpu = r['cpu_us_per_sample']
    lines += ['', f"Lock-step through ROS: plant_node ({ROS_MODEL}) + open_loop_node (u_l = 0 V), "
              f"{r['samples']:,} samples per run, median of {len(runs)} runs",
              f"{'':<32}{'measured':>14}{'no-ROS ref.':>13}{'ratio':>8}",
              f"{'loop rate, samples/s':<32}{_fmt(r['samples_per_s']):>14}"
              f"{_fmt(ref['step_samples_per_s']):>13}"
              f"{r['samples_per_s'] / ref['step_samples_per_s']:>8.3f}"
              f'   ref.: {ROS_MODEL} Simulator.step, free flight',
              f"{'':<32}{'':>14}{_fmt(work['samples_per_s']):>13}"
              f"{r['samples_per_s'] / work['samples_per_s']:>8.3f}"
              '   ref.: plant_node work, u_l = 0',
              f"{'us per sample (1 / rate)':<32}{r['us_per_sample']:>14.1f}"
              f"{ref['step_read_us_per_sample']:>13.1f}{'':>8}"
              '   ref.: step + Sensors.read',
              f"{'rate of each run':<32}"
              f"{' / '.join(_fmt(x['samples_per_s']) for x in runs):>14}"
              '   (fresh processes each)',
              f"{'rate between probes, min..max':<32}"
              f"{_fmt(r['interval_rate_min']) + '..' + _fmt(r['interval_rate_max']):>14}"
              f"{'':>21}   (every ~1 s; {sum(x['probes'] for x in runs)} probes)",
              f"{'CPU us per sample: plant, loop':<32}"
              f"{_fmt(cpu['plant_node']) + ', ' + _fmt(cpu['open_loop_node']):>14}"
              f"{'':>21}   (all threads, over the rate window)"]
    if 'period_p50_us' in r:
        lines.append(f"{'loop period p50 / p99 / max, us':<32}"
                     f"{_fmt(r['period_p50_us']) + ' / ' + _fmt(r['period_p99_us']):>14}"
                     f" / {_fmt(r['period_max_us'])}   ({r['period_pairs']:,} consecutive "
                     'samples, source timestamps)')
    for p in r['problems']:
        lines.append(f'PROBLEM: {p}')
    return '\n'.join(lines)


def git_revision():
    """``HEAD`` of the checkout, with ``-dirty`` when ros2_ws/src has changes."""
    try:
        head = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=ROOT, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--', 'ros2_ws/src'], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return (head + '-dirty' if dirty else head) or None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', metavar='PATH', help='also write the figures as JSON here')
    ap.add_argument('--samples', type=int, default=20000, help='in-process samples per model')
    ap.add_argument('--event', type=int, default=400, help='samples per valve event')
    ap.add_argument('--repeats', type=int, default=3, help='in-process runs, best taken')
    ap.add_argument('--ros-samples', type=int, default=20000,
                    help='lock-step samples per run (open_loop_node samples:=N)')
    ap.add_argument('--ros-runs', type=int, default=3, help='lock-step runs, median taken')
    ap.add_argument('--warmup', type=int, default=1000, help='lock-step samples before timing')
    ap.add_argument('--probe-interval', type=float, default=1.0, help='s between rate probes')
    ap.add_argument('--period-samples', type=int, default=2000,
                    help='consecutive samples for the loop-period percentiles')
    ap.add_argument('--no-period', action='store_true', help='skip the loop-period percentiles')
    ap.add_argument('--no-ros', action='store_true', help='in-process figures only')
    args = ap.parse_args(argv)
    if args.ros_samples < args.warmup + 3 * max(500, args.ros_samples // 20) + (
            0 if args.no_period else 2 * args.period_samples):
        ap.error('--ros-samples is too small for --warmup and --period-samples')

    # SIGTERM runs the finally blocks (subprocesses get SIGINT and are waited for)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    started = time.monotonic()
    load_start = os.getloadavg()[0]
    other = OtherLoad()
    inproc = bench_models(args.samples, args.event, args.repeats)
    work = bench_plant_work(args.samples, args.repeats)
    other_inproc = other.share()
    ros = None if args.no_ros else measure_lockstep_runs(
        max(1, args.ros_runs), samples=args.ros_samples, warmup=args.warmup,
        probe_interval=args.probe_interval,
        period_samples=0 if args.no_period else args.period_samples)
    load_end = os.getloadavg()[0]
    cpus = os.cpu_count() or 1
    print(report(inproc, work, ros))
    shares = {'in_process': other_inproc}
    if ros is not None:
        shares['ros_lockstep'] = ros['other_cpu_share']
    print('CPU used by other processes meanwhile: ' + ', '.join(
        f'{k} {100 * v:.0f} %' for k, v in shares.items()) + f' of {cpus} CPUs')
    if max(shares.values()) > 0.05:
        print('WARNING: other work ran on the machine during the benchmark: '
              'the figures are low and noisy')
    figures = {'in_process': inproc, 'plant_work_no_ros': work, 'ros_lockstep': ros,
               'elapsed_s': time.monotonic() - started, 'git': git_revision(),
               'machine': {'cpus': cpus, 'python': platform.python_version(),
                           'platform': platform.platform(),
                           'loadavg_1min_start': load_start, 'loadavg_1min_end': load_end,
                           'other_cpu_share': shares}}
    if ros is not None:
        from rclpy.utilities import get_rmw_implementation_identifier
        figures['machine']['rmw'] = get_rmw_implementation_identifier()
        ref = inproc[ROS_MODEL]['step_samples_per_s']
        figures['ratio_ros_to_no_ros'] = ros['samples_per_s'] / ref
        figures['ratio_ros_to_plant_work'] = ros['samples_per_s'] / work['samples_per_s']
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(figures, f, indent=2)
            f.write('\n')
    bad = (ros is not None and ros['problems']) or not all(
        r['lands_on_lower_seat'] for r in inproc.values())
    return 1 if bad else 0


if __name__ == '__main__':
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print('plant_loop: interrupted', file=sys.stderr)
        sys.exit(130)
