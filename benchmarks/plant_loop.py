"""Benchmark of the plant loop: the simulator alone, and the lock-step loop through ROS.

Run ``benchmarks/run_plant.sh [--json PATH] [options]`` (it sets up and sources
the environment first), or ``python benchmarks/plant_loop.py`` in a shell that
sourced ``scripts/env.sh``.  About 40 s on a 2-core machine with the defaults.

1. In process, no ROS (the reference, i.e. the ceiling).  For each model of
   ``emv_plant.models.MODELS``: a full valve event in free flight, i.e. a new
   ``Simulator(model, 1e-4)`` (armature on the upper seat, no holding flux),
   then ``event`` samples (400) with a constant lower-coil voltage ``u_l``
   (table ``LANDING_U_L``) and ``u_u`` = 0; repeated up to ``samples``
   (20,000) samples.  Timed twice: ``Simulator.step`` alone (samples/s) and
   ``step`` + ``Sensors(model).read(sim.state)`` (microseconds per sample,
   which is the plant's per-sample work in plant_node).  Each figure is the
   median of ``repeats`` runs.  Every event must record an impact on the
   lower seat; the table says how many did.

   A second reference matches the ROS run's workload exactly, without ROS:
   ``emv_plant.plant.Plant`` for hoffmann2003 with default parameters, u_l =
   u_u = 0 from the start, and per sample ``Plant.command`` +
   ``Plant.measurement`` + ``Simulator.truth`` (what plant_node computes per
   sample before packing messages).

2. Lock-step through ROS: ``plant_node`` (model hoffmann2003) and
   ``open_loop_node`` (u_l = 0, samples = N, answers measurement n with
   command n) as two subprocesses, on a private random ROS_DOMAIN_ID in
   100..200 with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.  With u_l = 0 the
   armature oscillates freely about mid-stroke and never touches a seat.

   Method: this process takes short probes of /emv/plant_truth, a topic the
   plant publishes once per sample anyway.  A probe creates a BEST_EFFORT,
   depth-1 subscription, takes the first message with n >= the probe's
   threshold, and destroys the subscription again; so between probes the
   two nodes run exactly as in a real bench, with no third reader and no
   third busy process on the two cores.  Each probe keeps the sample index
   n and the message's *source timestamp* (stamped by the plant's
   middleware at publication), so the probe's own wake-up latency does not
   enter.  The first probe waits for n >= ``warmup`` (1,000), i.e. after
   discovery and start-up; further probes follow about every
   ``probe_interval`` seconds while the run has enough samples left.
   rate = (n_last - n_first) / (ts_last - ts_first); the spread is the
   lowest and highest rate between consecutive probes.  Start-up, discovery
   and shutdown of the nodes are outside the window by construction.

   Loop period percentiles (optional, ``--no-period`` skips them): after the
   rate window one persistent BEST_EFFORT subscription takes
   ``period_samples`` consecutive truth messages; p50/p99 of the differences
   of source timestamps of consecutive samples n, n + 1 are the plant's
   per-sample period (one full round trip plant -> controller -> plant plus
   one integration).  A third reader on the loop's topic is there during
   this window only, so these are slightly perturbed; the rate above is not.

   The ratio printed is ROS loop rate / no-ROS rate of hoffmann2003 (free
   flight event, ``Simulator.step``), and also against the matched no-ROS
   workload.  The plant's own status line at shutdown (samples, rejected
   commands) is checked.

Subprocesses get SIGINT and are waited for, also on error or Ctrl-C; on
Linux they also get SIGINT should this process die (PR_SET_PDEATHSIG).
``measure_lockstep`` is importable with another ``plant_cmd`` (e.g. a plant
spun by another executor).
"""

import argparse
import ast
import ctypes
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

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
INSTALL = os.path.join(ROOT, 'ros2_ws', 'install')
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
        step_s = statistics.median(t_step)
        read_s = statistics.median(t_read)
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
    s = statistics.median(times)
    return {'model': ROS_MODEL, 'u_l_V': 0.0, 'samples': samples, 'repeats': repeats,
            'samples_per_s': samples / s, 'us_per_sample': 1e6 * s / samples}


# -- 2. lock-step through ROS --------------------------------------------------

def _pdeathsig():
    """In the child: get SIGINT if the benchmark process dies (Linux only)."""
    try:
        ctypes.CDLL('libc.so.6', use_errno=True).prctl(1, signal.SIGINT)   # PR_SET_PDEATHSIG
    except OSError:
        pass


def _start(cmd, env, log):
    return subprocess.Popen(cmd, env=env, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT,
                            preexec_fn=_pdeathsig if sys.platform.startswith('linux') else None)


def _stop(proc, timeout=10.0):
    """SIGINT, wait; escalate only if the process does not exit.  Returns its code."""
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.wait(3.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return proc.returncode


def _read(log):
    log.flush()
    log.seek(0)
    return log.read().decode(errors='replace')


def _plant_status(text):
    """The dict of plant_node's shutdown line 'plant_node status: {...}', or None."""
    for line in reversed(text.splitlines()):
        if 'plant_node status: ' in line:
            try:
                return ast.literal_eval(line.split('plant_node status: ', 1)[1].strip())
            except (ValueError, SyntaxError):
                return None
    return None


def _percentile(sorted_xs, q):
    if not sorted_xs:
        return math.nan
    i = min(len(sorted_xs) - 1, max(0, math.ceil(q / 100.0 * len(sorted_xs)) - 1))
    return sorted_xs[i]


class _Probe:
    """Short-lived subscriptions to /emv/plant_truth in this process."""

    def __init__(self, domain_id, procs):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from emv_plant.contract import PLANT_TRUTH
        self._rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('plant_loop_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.msg_type = type(PLANT_TRUTH.message())
        self.topic = PLANT_TRUTH.topic
        self.qos = lambda depth: QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                                            history=HistoryPolicy.KEEP_LAST, depth=depth)
        self.procs = procs

    def _check_alive(self):
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f'{name} exited early with code {proc.returncode}')

    def collect(self, min_n, count, timeout, depth=1, stop_n=math.inf):
        """Messages ``(n, source_ts_s)`` with n >= min_n: ``count`` of them, or
        up to n >= stop_n, whichever first."""
        got = []

        def on_truth(msg, info):
            n = msg.data[0]
            if n >= min_n:
                got.append((n, info['source_timestamp'] * 1e-9))

        sub = self.node.create_subscription(self.msg_type, self.topic, on_truth,
                                            self.qos(depth))
        try:
            deadline = time.monotonic() + timeout
            while len(got) < count and not (got and got[-1][0] >= stop_n):
                self.executor.spin_once(timeout_sec=0.05)
                if time.monotonic() > deadline:
                    self._check_alive()
                    raise TimeoutError(f'no {self.topic} sample n >= {min_n} within {timeout} s')
                if not got:
                    self._check_alive()
        finally:
            self.node.destroy_subscription(sub)
        return got

    def close(self):
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


def measure_lockstep(samples=20000, warmup=1000, probe_interval=1.0, period_samples=2000,
                     plant_cmd=None, domain_id=None, timeout=120.0):
    """Lock-step rate of plant_node + open_loop_node (see the module docstring)."""
    domain_id = domain_id if domain_id is not None else random.randint(100, 200)
    if plant_cmd is None:
        plant_cmd = [PLANT_NODE, '--ros-args', '-p', f'model:={ROS_MODEL}']
    loop_cmd = [OPEN_LOOP_NODE, '--ros-args', '-p', 'u_l:=0.0', '-p', f'samples:={samples}']
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'   # this process's probes
    margin = max(500, samples // 20)
    plant = loop = probe = None
    plant_log = tempfile.TemporaryFile()
    loop_log = tempfile.TemporaryFile()
    result = {'samples': samples, 'model': ROS_MODEL, 'u_l_V': 0.0, 'domain_id': domain_id,
              'plant_cmd': plant_cmd, 'method': 'source timestamps of /emv/plant_truth probes'}
    try:
        plant = _start(plant_cmd, env, plant_log)
        probe = _Probe(domain_id, {'plant_node': plant})
        t_spawn = time.monotonic()
        loop = _start(loop_cmd, env, loop_log)
        probe.procs['open_loop_node'] = loop
        deadline = t_spawn + timeout
        points = [probe.collect(warmup, 1, timeout)[0]]
        result['first_probe_after_s'] = time.monotonic() - t_spawn
        # probes about every probe_interval s while the run has samples left
        # (the first gap is short, to estimate the rate)
        interval = min(0.5, probe_interval)
        rate = None
        while True:
            if rate is not None:
                left = samples - margin - (period_samples if period_samples else 0) - points[-1][0]
                interval = min(probe_interval, 0.8 * left / rate)
                if interval < 0.2:
                    break
            time.sleep(interval)
            if time.monotonic() > deadline:
                raise TimeoutError('lock-step run exceeded its time limit')
            points.append(probe.collect(points[-1][0] + 1, 1, 30.0)[0])
            (n0, t0), (n1, t1) = points[-2], points[-1]
            rate = (n1 - n0) / (t1 - t0)
        (n0, t0), (n1, t1) = points[0], points[-1]
        rates = [(b[0] - a[0]) / (b[1] - a[1]) for a, b in zip(points, points[1:])]
        result.update({
            'samples_per_s': (n1 - n0) / (t1 - t0), 'us_per_sample': 1e6 * (t1 - t0) / (n1 - n0),
            'window_samples': int(n1 - n0), 'window_s': t1 - t0, 'probes': len(points),
            'interval_rate_min': min(rates), 'interval_rate_max': max(rates)})
        if period_samples:
            msgs = probe.collect(n1 + 1, period_samples, 60.0, depth=1000, stop_n=samples - 1)
            periods = sorted(tb - ta for (na, ta), (nb, tb) in zip(msgs, msgs[1:]) if nb == na + 1)
            result.update({
                'period_messages': len(msgs), 'period_pairs': len(periods),
                'period_p50_us': 1e6 * _percentile(periods, 50),
                'period_p99_us': 1e6 * _percentile(periods, 99),
                'period_max_us': 1e6 * periods[-1] if periods else math.nan})
        loop_rc = loop.wait(max(1.0, deadline - time.monotonic()))
        result['open_loop_wall_s'] = time.monotonic() - t_spawn
        result['open_loop_rc'] = loop_rc
    finally:
        # the probe first, then the controller, then the plant
        if probe is not None:
            probe.close()
        loop_rc = _stop(loop)
        plant_rc = _stop(plant)
        plant_text, loop_text = _read(plant_log), _read(loop_log)
        plant_log.close()
        loop_log.close()
    status = _plant_status(plant_text)
    result.update({'plant_rc': plant_rc, 'plant_status': status})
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


# -- 3. report -----------------------------------------------------------------

def _fmt(x, digits=0):
    return 'n/a' if x is None or (isinstance(x, float) and math.isnan(x)) else f'{x:,.{digits}f}'


def report(inproc, work, ros):
    lines = ['', 'In process, no ROS: Simulator(model, 1e-4), free-flight valve events '
             f"of {next(iter(inproc.values()))['event_samples']} samples from the upper seat, "
             f"u_u = 0, {next(iter(inproc.values()))['samples']:,} samples, median of "
             f"{next(iter(inproc.values()))['repeats']}",
             f"{'model':<22}{'u_l V':>7}{'impacts':>9}{'substeps':>10}{'step /s':>10}"
             f"{'step us':>9}{'+read us':>10}"]
    for name, r in inproc.items():
        impacts = f"{r['events_with_impact']}/{r['events']}" + ('' if r['lands_on_lower_seat']
                                                                 else '!')
        lines.append(f"{name:<22}{r['u_l_V']:>7.0f}{impacts:>9}{r['substeps_per_sample']:>10.2f}"
                     f"{_fmt(r['step_samples_per_s']):>10}{r['step_us_per_sample']:>9.1f}"
                     f"{r['step_read_us_per_sample']:>10.1f}")
    lines.append(f"{'plant work, u_l = 0':<22}{0:>7.0f}{'-':>9}{'':>10}"
                 f"{_fmt(work['samples_per_s']):>10}{work['us_per_sample']:>9.1f}{'':>10}"
                 '   (Plant.command + measurement + truth, hoffmann2003)')
    if ros is None:
        return '\n'.join(lines)
    ref = inproc[ROS_MODEL]['step_samples_per_s']
    r = ros
    lines += ['', f"Lock-step through ROS: plant_node ({ROS_MODEL}) + open_loop_node (u_l = 0), "
              f"{r['samples']:,} samples, 2 processes",
              f"{'':<34}{'measured':>12}{'reference (no ROS)':>20}{'ratio':>8}",
              f"{'loop rate, samples/s':<34}{_fmt(r['samples_per_s']):>12}"
              f"{_fmt(ref):>20}{r['samples_per_s'] / ref:>8.3f}   ({ROS_MODEL} step, free flight)",
              f"{'':<34}{'':>12}{_fmt(work['samples_per_s']):>20}"
              f"{r['samples_per_s'] / work['samples_per_s']:>8.3f}   (plant work, u_l = 0)",
              f"{'us per sample':<34}{r['us_per_sample']:>12.1f}"
              f"{inproc[ROS_MODEL]['step_read_us_per_sample']:>20.1f}"
              f"{'':>8}   (reference: step + Sensors.read)",
              f"{'rate between probes, min..max':<34}"
              f"{_fmt(r['interval_rate_min']) + '..' + _fmt(r['interval_rate_max']):>12}"
              f"{'':>28}   ({r['probes']} probes, {r['window_samples']:,} samples, "
              f"{r['window_s']:.1f} s)"]
    if 'period_p50_us' in r:
        lines.append(f"{'loop period p50 / p99 / max, us':<34}"
                     f"{_fmt(r['period_p50_us']) + ' / ' + _fmt(r['period_p99_us']):>12}"
                     f" / {_fmt(r['period_max_us'])}   ({r['period_pairs']:,} consecutive "
                     'samples, a probe listening)')
    for p in r['problems']:
        lines.append(f'PROBLEM: {p}')
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', metavar='PATH', help='also write the figures as JSON here')
    ap.add_argument('--samples', type=int, default=20000, help='in-process samples per model')
    ap.add_argument('--event', type=int, default=400, help='samples per valve event')
    ap.add_argument('--repeats', type=int, default=3, help='in-process runs, median taken')
    ap.add_argument('--ros-samples', type=int, default=20000,
                    help='lock-step samples (open_loop_node samples:=N)')
    ap.add_argument('--warmup', type=int, default=1000, help='lock-step samples before timing')
    ap.add_argument('--probe-interval', type=float, default=1.0, help='s between rate probes')
    ap.add_argument('--period-samples', type=int, default=2000,
                    help='consecutive samples for the loop-period percentiles')
    ap.add_argument('--no-period', action='store_true', help='skip the loop-period percentiles')
    ap.add_argument('--no-ros', action='store_true', help='in-process figures only')
    args = ap.parse_args(argv)
    if args.ros_samples < args.warmup + 3 * max(500, args.ros_samples // 20) + (
            0 if args.no_period else args.period_samples):
        ap.error('--ros-samples is too small for --warmup and --period-samples')

    # SIGTERM runs the finally blocks (subprocesses get SIGINT and are waited for)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    started = time.monotonic()
    inproc = bench_models(args.samples, args.event, args.repeats)
    work = bench_plant_work(args.samples, args.repeats)
    ros = None if args.no_ros else measure_lockstep(
        args.ros_samples, args.warmup, args.probe_interval,
        0 if args.no_period else args.period_samples)
    print(report(inproc, work, ros))
    figures = {'in_process': inproc, 'plant_work_no_ros': work, 'ros_lockstep': ros,
               'elapsed_s': time.monotonic() - started,
               'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                           'platform': platform.platform()}}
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
    sys.exit(main())
