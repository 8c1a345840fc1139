"""Every speed figure of the bench in one table, each beside its reference from the same run.

Run ``benchmarks/run_all.sh [--json PATH] [--quick]`` (it sets up and sources the
environment first); a few minutes on 2 cores.  Writes the figures as JSON
(default ``out/benchmarks/run_all.json``) so runs can be compared.

Workload of the loop figures: ``lqr`` on ``hoffmann2003`` (the default
scenario), the controller running ``cycles`` (100) alternating events on its
own (``auto_cycles``, 5 ms of plant time between them, ``wait_for_supervisor``
false), so the plant never waits for the supervisor and the loop runs at its
own pace (the ROS runs keep going until stopped).

* no-ROS ceiling: the same loop in one Python process without ROS
  (``Plant.command`` + ``measurement`` + ``truth`` and ``ValveEventRunner.step``
  with the same core), samples/s.
* lock-step samples/s through ROS, for ``plant_node`` + ``controller_node`` as
  two processes (unpinned, both pinned to one CPU with ``taskset``: the loop
  is serial, and with the stock executor, ``EMV_TRANSPORT=stock``), and for
  ``composed --nodes plant_node,controller_node``
  (one process): rate = sample index advance / wall time over ``cycles``
  events, from the first ``/emv/event_record`` a probe subscription in this
  process gets (source timestamps), i.e. start-up and discovery excluded.
  Ratio to the ceiling.
* real-time factor = samples/s x sample time, at 10 kHz (T = 0.1 ms) and
  20 kHz (T = 0.05 ms, a second run with ``sample_time`` 5e-5).
* loop period p50 / p99 (one round trip plus one integration): during further
  events after the rate window, consecutive ``/emv/plant_truth`` source timestamps for
  ``period_samples`` samples (plant_loop.py's held, unspun probe).
* per-sample controller cost of each controller (benchmarks/controller_cost.py),
  beside the plant step; the ILC update (benchmarks/ilc_update.py, N = 20,
  M = 50), beside the bare mat-vec and the sample period.
* wall time of 100 learning cycles (plant + controller + ILC supervisor,
  ``ilc:=true``, the bringup configuration): composed beside multi-process;
  process start to exit, and the supervisor's first to last cycle.
* recorder throughput: ``recorder_node`` in its own process, this process
  publishing three Float64MultiArray topics at rising rates; the highest total
  rate whose bag holds every message (reference: the rate offered).
* peak memory (VmHWM of /proc/PID/status just before the stop) of every node
  process, beside the smallest node (``open_loop_node``).

The project's speed targets are printed with the shortfall where one is missed.  The
no-ROS ceiling runs the compiled kernels (numba) the nodes run, beside the
pure-Python reference in the same run.
"""

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

for var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(var, '1')

import controller_cost  # noqa: E402
import ilc_update  # noqa: E402
import plant_loop  # noqa: E402
from plant_loop import OPEN_LOOP_NODE, PLANT_NODE, Probe  # noqa: E402
from processes import (INSTALL, ROOT, OtherLoad, percentile, read_log,  # noqa: E402
                       start_process, stop_process)

CONFIG = os.path.join(INSTALL, 'emv_bringup', 'share', 'emv_bringup', 'config',
                      'hoffmann2003.yaml')
CONTROLLER_NODE = os.path.join(INSTALL, 'emv_controller', 'lib', 'emv_controller',
                               'controller_node')
SUPERVISOR = os.path.join(INSTALL, 'emv_ilc', 'lib', 'emv_ilc', 'ilc_supervisor')
COMPOSED = os.path.join(INSTALL, 'emv_bringup', 'lib', 'emv_bringup', 'composed')
RECORDER = os.path.join(INSTALL, 'emv_bringup', 'lib', 'emv_bringup', 'recorder_node')
TARGETS = {'multi_process_samples_per_s': 10000, 'composed_samples_per_s': 20000,
           'composed_ratio_to_ceiling': 0.5, 'learning_100_cycles_composed_wall_s': 10.0,
           # the per-sample budget of a 10 kHz loop on one core
           'ceiling_samples_per_s': 100000, 'composed_realtime_factor_10khz': 1.0}
_LOG_TIME = re.compile(r'\[(\d+\.\d+)\]')


def _auto_args(cycles, sample_time):
    return ['--ros-args', '--params-file', CONFIG, '-p', f'auto_cycles:={cycles}',
            '-p', 'wait_for_supervisor:=false', '-p', 'auto_interval:=0.005',
            '-p', f'sample_time:={sample_time}']


def _vm_hwm_kb(pid):
    """Peak resident set (kB) of a live process, or NaN."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmHWM:'):
                    return float(line.split()[1])
    except OSError:
        pass
    return math.nan


class _OthersLoad(OtherLoad):
    """plant_loop's measure of other processes' CPU, counting every reaped child as ours."""

    def _ours_s(self):
        t = os.times()
        return time.process_time() + t.children_user + t.children_system


def _env(domain):
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


# -- the no-ROS ceiling ------------------------------------------------------------

def no_ros_loop(cycles, sample_time=1.0e-4, repeats=3, compiled=True):
    """Samples/s of plant + valve-event controller (lqr with its ekf, as controller_node
    runs it) in one process, no ROS (best of repeats); ``compiled`` False: the
    pure-Python reference plant and controller."""
    from emv_controller.registry import make_controller
    from emv_controller.valve_event import ValveEventRunner
    from emv_plant.parameters import check
    from emv_plant.plant import Plant
    from emv_plant.models import make_model
    model = make_model('hoffmann2003')
    core = make_controller('lqr', model, sample_time, model.default_supply, 'ekf',
                           compiled=compiled)
    gap = round(0.005 / sample_time)
    best = None
    for _ in range(repeats):
        runner = ValveEventRunner(core, 1, 200, 20)
        plant = Plant(check({'model': 'hoffmann2003', 'sample_time': sample_time}), compiled)
        n = events = auto_at = 0
        m = plant.measurement()
        t0 = time.perf_counter()
        while events < cycles:
            if not runner.busy and n >= auto_at:
                runner.command(events, -runner.last_event, n)
            (u_l, u_u), rec = runner.step(n, *m[1:])
            if rec is not None:
                events += 1
                auto_at = rec.rows[-1][1] + gap
            plant.command(float(n), u_l, u_u)
            plant.sim.truth()
            m = plant.measurement()
            n += 1
        rate = n / (time.perf_counter() - t0)
        best = rate if best is None else max(best, rate)
    return {'samples': n, 'samples_per_s': best, 'sample_time': sample_time}


# -- lock-step through ROS -------------------------------------------------------------

def lockstep_run(kind, domain, cycles, sample_time=1.0e-4, period_samples=2000, timeout=180.0):
    """One auto-cycle loop run (``kind``: processes | pinned | stock | composed); its figures."""
    # the controller runs events until it is stopped: the window is the `cycles`
    # events after the first record the probe gets (discovery takes a while),
    # the loop-period probe runs during the events after it
    args = _auto_args(1_000_000, sample_time)
    pin = ['taskset', '-c', str((os.cpu_count() or 1) - 1)] if shutil.which('taskset') else []
    if kind == 'composed':
        cmds = {'composed': [COMPOSED, '--nodes', 'plant_node,controller_node'] + args}
    else:
        pre = pin if kind == 'pinned' else []
        cmds = {'plant_node': pre + [PLANT_NODE] + args,
                'controller_node': pre + [CONTROLLER_NODE] + args}
    env = _env(domain)
    if kind == 'stock':
        env['EMV_TRANSPORT'] = 'stock'
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    logs = {name: tempfile.TemporaryFile() for name in cmds}
    procs, probe, out = {}, None, {'kind': kind, 'cycles': cycles, 'sample_time': sample_time}
    try:
        # the probe first, so it has matched before the first event (a composed
        # run is over in seconds); no preexec_fn in a process with DDS threads
        probe = Probe(domain, procs)
        from emv_common.schema import EVENT_RECORD
        from emv_common.wire import EMV_QOS
        from std_msgs.msg import Float64MultiArray
        records = []
        i_n = EVENT_RECORD.samples.fields.index('n')
        probe.node.create_subscription(
            Float64MultiArray, EVENT_RECORD.topic,
            lambda msg, info: records.append((msg.data[0],
                                              msg.data[-len(EVENT_RECORD.samples.fields) + i_n],
                                              info['source_timestamp'] * 1e-9)), EMV_QOS)
        for name, cmd in cmds.items():
            procs[name] = subprocess.Popen(cmd, env=env, cwd=ROOT, stdin=subprocess.DEVNULL,
                                           stdout=logs[name], stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout
        other = None
        # (cycle, last sample n, source time) of every record
        while len(records) < cycles + 1:
            probe.executor.spin_once(timeout_sec=0.05)
            probe._check_alive()
            if other is None and records:
                other = OtherLoad([p.pid for p in procs.values()])
            if time.monotonic() > deadline:
                raise TimeoutError(f'{kind}: {len(records)} of {cycles} records in {timeout} s')
        (c0, n0, t0), (c1, n1, t1) = records[0], records[cycles]
        out.update(samples_per_s=(n1 - n0) / (t1 - t0), window_samples=int(n1 - n0),
                   window_events=int(c1 - c0), first_event=int(c0),
                   window_s=t1 - t0, other_cpu_share=other.share() if other else math.nan)
        msgs = probe.collect(n1 + 1, 30.0, hold_s=period_samples / out['samples_per_s'],
                             depth=2 * period_samples)
        periods = sorted(tb - ta for (na, ta), (nb, tb) in zip(msgs, msgs[1:]) if nb == na + 1)
        out.update(period_pairs=len(periods), period_p50_us=1e6 * percentile(periods, 50),
                   period_p99_us=1e6 * percentile(periods, 99))
        out['peak_kb'] = {name: _vm_hwm_kb(p.pid) for name, p in procs.items()}
    finally:
        try:
            if probe is not None:
                probe.close()
        finally:
            texts = _stop_all(procs, logs)
    problems = [f'{name} exited with {p.returncode}: {texts[name][-300:]}'
                for name, p in procs.items() if p.returncode not in (0, None)]
    out['problems'] = problems
    return out


def _stop_all(procs, logs):
    """Stop ``procs`` in reverse start order; their logs' texts, logs closed."""
    for name in reversed(list(procs)):
        stop_process(procs[name])
    texts = {name: read_log(log) for name, log in logs.items()}
    for log in logs.values():
        log.close()
    return texts


def learning_run(kind, domain, cycles, timeout=240.0):
    """Wall time of ``cycles`` learning cycles (plant, controller, ILC supervisor)."""
    sup_args = ['--ros-args', '--params-file', CONFIG, '-p', f'cycles:={cycles}',
                '-p', 'ilc:=true']
    if kind == 'composed':
        cmds = {'composed': [COMPOSED] + sup_args}
        last = 'composed'
    else:
        cmds = {'plant_node': [PLANT_NODE, '--ros-args', '--params-file', CONFIG],
                'controller_node': [CONTROLLER_NODE, '--ros-args', '--params-file', CONFIG],
                'ilc_supervisor': [SUPERVISOR] + sup_args}
        last = 'ilc_supervisor'
    env = _env(domain)
    logs = {name: tempfile.TemporaryFile() for name in cmds}
    procs, peak = {}, {}
    t_start = time.monotonic()
    try:
        for name, cmd in cmds.items():
            procs[name] = start_process(cmd, env, logs[name])
        deadline = t_start + timeout
        while procs[last].poll() is None:
            for name, p in procs.items():
                peak[name] = max(peak.get(name, 0.0), _vm_hwm_kb(p.pid) if p.poll() is None
                                 else 0.0)
            if time.monotonic() > deadline:
                raise TimeoutError(f'{kind} learning run: not done in {timeout} s')
            time.sleep(0.1)
        wall = time.monotonic() - t_start
    finally:
        texts = _stop_all(procs, logs)
    stamps = [float(_LOG_TIME.search(line).group(1)) for line in texts[last].splitlines()
              if _LOG_TIME.search(line) and ('ready: starting' in line or
                                             f'({cycles} of {cycles})' in line)]
    done = f'({cycles} of {cycles})' in texts[last]
    return {'kind': kind, 'cycles': cycles, 'wall_s': wall, 'done': done,
            'cycles_wall_s': stamps[-1] - stamps[0] if len(stamps) == 2 else math.nan,
            'peak_kb': peak, 'rc': procs[last].returncode}


# -- recorder ------------------------------------------------------------------------

def recorder_trial(domain, rate, seconds=2.0):
    """Publish 3 topics at ``rate`` msgs/s in total for ``seconds``.

    Returns (offered msgs/s, sent, recorded, recorder peak kB)."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from emv_common import lockstep
    from emv_common.schema import MEASUREMENT, PLANT_TRUTH, VOLTAGE_COMMAND
    from emv_common.wire import EMV_QOS
    bag = tempfile.mkdtemp(prefix='emv_rec_bench_')
    shutil.rmtree(bag)
    log = tempfile.TemporaryFile()
    rec = start_process([RECORDER, '--ros-args', '-p', f'output:={bag}'], _env(domain), log)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('recorder_bench', context=ctx)
    layouts = (MEASUREMENT, PLANT_TRUTH, VOLTAGE_COMMAND)
    pubs = [lockstep.ArrayPublisher(node, lay, EMV_QOS) for lay in layouts]
    sent = 0
    peak = math.nan
    try:
        deadline = time.monotonic() + 20.0
        while any(p.pub.get_subscription_count() == 0 for p in pubs):
            if time.monotonic() > deadline or rec.poll() is not None:
                raise RuntimeError(f'recorder did not subscribe: {read_log(log)[-500:]}')
            time.sleep(0.05)
        time.sleep(0.5)
        total = int(rate * seconds)
        t0 = time.perf_counter()
        for k in range(total // 3):
            t_due = t0 + 3 * k / rate
            while time.perf_counter() < t_due:
                pass
            for lay, pub in zip(layouts, pubs):
                pub.publish([float(k)] + [0.5] * (lay.size - 1))
                sent += 1
        offered = sent / (time.perf_counter() - t0)
        for p in pubs:
            from rclpy.duration import Duration
            p.pub.wait_for_all_acked(Duration(seconds=5.0))
        time.sleep(0.5)
        peak = _vm_hwm_kb(rec.pid)
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        stop_process(rec, timeout=30.0)
        log.close()
    from emv_bringup.analysis import load
    counts = load(bag).counts
    recorded = sum(counts.get(lay.topic, 0) for lay in layouts)
    shutil.rmtree(bag, ignore_errors=True)
    return offered, sent, recorded, peak


def recorder_throughput(domain, rates):
    trials = []
    for rate in rates:
        offered, sent, recorded, peak = recorder_trial(domain, rate)
        trials.append({'rate': rate, 'offered_msgs_per_s': offered, 'sent': sent,
                       'recorded': recorded, 'peak_kb': peak})
        if recorded < sent:
            break
    lossless = [t for t in trials if t['recorded'] == t['sent']]
    return {'trials': trials,
            'lossless_msgs_per_s': max((t['offered_msgs_per_s'] for t in lossless),
                                       default=math.nan),
            'first_loss_at': next((t['offered_msgs_per_s'] for t in trials
                                   if t['recorded'] < t['sent']), None),
            'peak_kb': max((t['peak_kb'] for t in trials), default=math.nan)}


def smallest_node_peak(domain):
    """VmHWM of open_loop_node (the smallest node of the graph), the memory reference."""
    log = tempfile.TemporaryFile()
    p = start_process([OPEN_LOOP_NODE], _env(domain), log)
    try:
        time.sleep(3.0)
        return _vm_hwm_kb(p.pid)
    finally:
        stop_process(p)
        log.close()


# -- report ----------------------------------------------------------------------------

def _f(x, digits=0):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return 'n/a'
    return f'{x:,.{digits}f}'


def _target(value, target, higher=True, unit=''):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return 'target not measured'
    ok = value >= target if higher else value <= target
    if ok:
        return f'target {target:,}{unit}: met'
    factor = target / value if higher else value / target
    return f'target {target:,}{unit}: MISSED by {factor:.2f}x'


def table(r):
    ceil, ceil20 = r['ceiling'], r['ceiling_20khz']
    rows = [('figure', 'measured', 'reference (same run)', 'ratio / note')]
    py = r['ceiling_python']
    rows.append(('no-ROS ceiling (compiled kernels), samples/s', _f(ceil['samples_per_s']),
                 f"{_f(py['samples_per_s'])} pure Python",
                 _target(ceil['samples_per_s'], TARGETS['ceiling_samples_per_s'])))
    for kind, label in (('processes', 'multi-process lock-step, samples/s'),
                        ('pinned', 'multi-process, both on one CPU, samples/s'),
                        ('stock', 'multi-process, stock executor (fallback), samples/s'),
                        ('composed', 'composed (one process), samples/s')):
        x = r['loop'][kind]
        note = f"{x['samples_per_s'] / ceil['samples_per_s']:.3f} of ceiling"
        if kind == 'processes':
            note += '; ' + _target(x['samples_per_s'], TARGETS['multi_process_samples_per_s'])
        if kind == 'composed':
            note += '; ' + _target(x['samples_per_s'], TARGETS['composed_samples_per_s']) + \
                '; ' + _target(x['samples_per_s'] / ceil['samples_per_s'],
                               TARGETS['composed_ratio_to_ceiling'])
        rows.append((label, _f(x['samples_per_s']),
                     f"{_f(ceil['samples_per_s'])} no-ROS ceiling", note))
    for kind in ('processes', 'composed'):
        x, x20 = r['loop'][kind], r['loop_20khz'][kind]
        rows.append((f'real-time factor, {kind}: 10 kHz / 20 kHz',
                     f"{x['samples_per_s'] * 1e-4:.2f} / {x20['samples_per_s'] * 5e-5:.2f}",
                     f"{ceil['samples_per_s'] * 1e-4:.2f} / {ceil20['samples_per_s'] * 5e-5:.2f}"
                     ' no-ROS', _target(x['samples_per_s'] * 1e-4,
                                        TARGETS['composed_realtime_factor_10khz'])
                     if kind == 'composed' else '>= 1: faster than the rig'))
    for kind in ('processes', 'pinned', 'stock', 'composed'):
        x = r['loop'][kind]
        rows.append((f'loop period p50 / p99, {kind}, us',
                     f"{_f(x['period_p50_us'])} / {_f(x['period_p99_us'])}",
                     f"{_f(1e6 / ceil['samples_per_s'], 1)} no-ROS per sample",
                     'round trip + one integration'))
    for c in r['controllers']:
        rows.append((f"controller {c['controller']} ({c['model']}) update p50 / p99, us",
                     f"{c['update_p50_us']:.1f} / {c['update_p99_us']:.1f}",
                     f"{c['plant_p50_us']:.1f} / {c['plant_p99_us']:.1f} plant step",
                     f"design {c['design_s']:.2f} s"))
    ilc = r['ilc']
    rows.append((f"ILC update (N = {ilc['N']}, M = {ilc['M']}) p50 / p99, us",
                 f"{ilc['update_us_median']:.0f} / {ilc['update_us_p99']:.0f}",
                 f"{ilc['matvec_us_median']:.1f} bare mat-vec", 'once per cycle'))
    lc, lp = r['learning']['composed'], r['learning']['processes']
    rows.append((f"{lc['cycles']} learning cycles, composed, wall s (start to exit)",
                 f"{lc['wall_s']:.1f}", f"{lp['wall_s']:.1f} multi-process",
                 _target(lc['wall_s'], TARGETS['learning_100_cycles_composed_wall_s'],
                         higher=False, unit=' s')))
    rows.append(('  of which first to last cycle, s', f"{lc['cycles_wall_s']:.1f}",
                 f"{lp['cycles_wall_s']:.1f} multi-process", ''))
    rec = r['recorder']
    rows.append(('recorder throughput without loss, msgs/s (3 topics)',
                 _f(rec['lossless_msgs_per_s']),
                 f"first loss at {_f(rec['first_loss_at'])} offered"
                 if rec['first_loss_at'] else 'no loss at the highest rate offered', ''))
    ref_kb = r['memory_reference_kb']
    peaks = dict(r['learning']['processes']['peak_kb'])
    peaks['composed (3 nodes)'] = r['learning']['composed']['peak_kb'].get('composed')
    peaks['recorder_node'] = rec['peak_kb']
    for name, kb in peaks.items():
        rows.append((f'peak memory {name}, MB', _f(kb / 1024.0, 1),
                     f'{_f(ref_kb / 1024.0, 1)} open_loop_node', ''))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = ['| ' + ' | '.join(c.ljust(w) for c, w in zip(row, widths)) + ' |' for row in rows]
    lines.insert(1, '| ' + ' | '.join('-' * w for w in widths) + ' |')
    return '\n'.join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--json', default=os.path.join(ROOT, 'out', 'benchmarks', 'run_all.json'))
    ap.add_argument('--cycles', type=int, default=100, help='valve events per loop run')
    ap.add_argument('--quick', action='store_true', help='fewer repeats (a smoke run)')
    args = ap.parse_args(argv)
    import random
    domain = random.randint(100, 200)
    started = time.monotonic()
    other = _OthersLoad()
    r = {'machine': {'cpus': os.cpu_count(), 'loadavg_start': os.getloadavg()[0],
                     'git': plant_loop.git_revision()}}
    from emv_common import lockstep
    r['machine']['transport'] = 'fast' if lockstep.fast else 'stock'
    print('no-ROS ceiling ...', file=sys.stderr)
    r['ceiling'] = no_ros_loop(args.cycles, 1e-4, 1 if args.quick else 3)
    r['ceiling_20khz'] = no_ros_loop(args.cycles, 5e-5, 1 if args.quick else 3)
    r['ceiling_python'] = no_ros_loop(args.cycles, 1e-4, 1, compiled=False)
    r['loop'], r['loop_20khz'] = {}, {}
    for kind in ('processes', 'pinned', 'stock', 'composed'):
        print(f'lock-step {kind} ...', file=sys.stderr)
        r['loop'][kind] = lockstep_run(kind, domain, args.cycles)
        domain += 1
    for kind in ('processes', 'composed'):
        print(f'lock-step {kind} at 20 kHz ...', file=sys.stderr)
        r['loop_20khz'][kind] = lockstep_run(kind, domain, args.cycles, 5e-5)
        domain += 1
    print('controllers, ILC ...', file=sys.stderr)
    r['controllers'] = []
    for controller, model in controller_cost.PAIRS:
        design, cq, pq = controller_cost.measure(controller, model)
        r['controllers'].append({'controller': controller, 'model': model, 'design_s': design,
                                 'update_p50_us': cq[49], 'update_p99_us': cq[98],
                                 'plant_p50_us': pq[49], 'plant_p99_us': pq[98]})
    r['ilc'] = ilc_update.measure(*ilc_update.SIZES[0], 500 if args.quick else 2000,
                                  2 if args.quick else 5)
    r['learning'] = {}
    for kind in ('composed', 'processes'):
        print(f'100 learning cycles, {kind} ...', file=sys.stderr)
        r['learning'][kind] = learning_run(kind, domain, 100)
        domain += 1
    print('recorder ...', file=sys.stderr)
    r['recorder'] = recorder_throughput(domain, (4000, 8000, 16000, 32000, 64000))
    domain += 1
    r['memory_reference_kb'] = smallest_node_peak(domain)
    r['machine']['other_cpu_share'] = other.share()
    r['elapsed_s'] = time.monotonic() - started
    print()
    print(table(r))
    print(f"\n{os.cpu_count()} CPUs, transport {r['machine']['transport']}, other processes used "
          f"{100 * r['machine']['other_cpu_share']:.0f} % of the CPUs meanwhile; "
          f"{r['elapsed_s']:.0f} s")
    problems = [p for x in list(r['loop'].values()) + list(r['loop_20khz'].values())
                for p in x['problems']]
    problems += [f"learning run {x['kind']} not done (rc {x['rc']})"
                 for x in r['learning'].values() if not x['done']]
    for p in problems:
        print('PROBLEM:', p)
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, 'w') as f:
        json.dump(r, f, indent=1)
        f.write('\n')
    print(f'figures written to {args.json}')
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
