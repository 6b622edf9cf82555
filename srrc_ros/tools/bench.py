"""
srrc-bench: loop rate against the rclpy floor, real-time deadlines, simulation and recording.

Runs, in one invocation: (1) the lockstep graph (separate processes and one
process) beside the bare three-hop echo floor, (2) the real-time rig at 1 kHz with the
recorder beside the bare and the like-for-like echo floors, with its CPU per sample, threads,
hops and watchdog trips, (2b) the cost of misses on the twin, (3) core simulation throughput
beside a plain per-sample Python loop, (4) recorder throughput and CPU share, (5) srrc-study
on a local Ray with 1 and 2 workers beside the in-process batched core. Writes
``bench/results.json`` and prints a Markdown table. Every timing is reported next to its
reference measured in the same run; the machine is shared, so nothing here passes or fails
on an absolute time. ``--smoke`` uses tiny sizes (the tests).
"""

import argparse
import json
import math
import os
from pathlib import Path
import platform
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from srrc_ros.analysis import report
from srrc_ros.tools.common import (
    config_path,
    confine_dds,
    node_parameters,
    PACKAGE_DIR,
    read_parameters,
    write_parameters,
)
from srrc_ros.tools.rig import fifo, fifo_allowed

BENCHMARKS = ('lockstep', 'realtime', 'misses', 'core', 'recorder', 'study', 'foxglove',
              'identify')
SIZES = {
    'full': {'echo_samples': 10000, 'lockstep_duration': 10.0, 'rounds': 2,
             'realtime_duration': 60.0, 'realtime_echo_duration': 20.0, 'sim_duration': 10.0,
             'mc_variants': 1000, 'mc_duration': 40.0, 'recorder_rates': [500, 1000, 2000, 4000],
             'recorder_topics': 6, 'recorder_seconds': 5.0,
             'study_K': '1:4:4', 'study_ratios': '1.5:3:4', 'study_variants': 100,
             'study_empty_tasks': 500, 'miss_seeds': 3, 'miss_prbs_seconds': 8.0},
    'smoke': {'echo_samples': 300, 'lockstep_duration': 0.3, 'rounds': 1,
              'realtime_duration': 3.0, 'realtime_echo_duration': 1.0, 'sim_duration': 0.2,
              'mc_variants': 20, 'mc_duration': 0.2, 'recorder_rates': [200],
              'recorder_topics': 2, 'recorder_seconds': 1.0,
              'study_K': '2.368', 'study_ratios': '1.7,3.0', 'study_variants': 4,
              'study_empty_tasks': 20, 'miss_seeds': 1, 'miss_prbs_seconds': 2.0},
}
DRIVE_STATUS = '/rig/drive: loop'


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line interface."""
    parser = argparse.ArgumentParser(prog='srrc-bench', description=__doc__.split('\n\n')[0])
    parser.add_argument('--smoke', action='store_true', help='tiny sizes (seconds, not minutes)')
    parser.add_argument('--only', nargs='+', choices=BENCHMARKS, default=list(BENCHMARKS))
    parser.add_argument('--out', type=Path, default=Path('bench') / 'results.json')
    parser.add_argument('--params', type=Path, default=config_path('table1_slow_rrc.yaml'))
    parser.add_argument('--rounds', type=int, help='lockstep/echo repetitions (median)')
    parser.add_argument('--echo-samples', type=int)
    parser.add_argument('--lockstep-duration', type=float, help='rig time per lockstep run [s]')
    parser.add_argument('--realtime-duration', type=float, help='real-time run length [s]')
    parser.add_argument('--realtime-echo-duration', type=float,
                        help='length of the 1 kHz echo floor beside each real-time run [s]')
    parser.add_argument('--mc-variants', type=int)
    parser.add_argument('--mc-duration', type=float, help='rig time per variant [s]')
    parser.add_argument('--sim-duration', type=float, help='scalar simulate / plain loop [s]')
    parser.add_argument('--recorder-rates', type=int, nargs='+', help='msg/s per topic')
    parser.add_argument('--recorder-topics', type=int)
    parser.add_argument('--recorder-seconds', type=float)
    args = parser.parse_args(argv)
    sizes = dict(SIZES['smoke' if args.smoke else 'full'])
    for key in sizes:
        if getattr(args, key, None) is not None:
            sizes[key] = getattr(args, key)
    args.sizes = sizes
    return args


# -- processes ---------------------------------------------------------------------------------

def child_env() -> dict:
    """Environment of every child: confined DDS, this checkout importable, unbuffered."""
    env = confine_dds()
    env['PYTHONUNBUFFERED'] = '1'
    root = str(PACKAGE_DIR.parent)
    env['PYTHONPATH'] = os.pathsep.join([root] + [p for p in env.get('PYTHONPATH', '').split(
        os.pathsep) if p and p != root])
    env.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 1))
    return env


def start(module, *args, log=None, rt_priority=0) -> subprocess.Popen:
    """Start ``python -m module`` in its own process group; stdout piped (text)."""
    proc = subprocess.Popen([sys.executable, '-m', module, *map(str, args)], env=child_env(),
                            stdout=subprocess.PIPE, stderr=log or subprocess.DEVNULL,
                            stdin=subprocess.DEVNULL, text=True, start_new_session=True)
    if rt_priority:
        fifo(rt_priority, proc.pid)  # as srrc-rig --rt-priority does for the control nodes
    return proc


def stop(proc, timeout=15.0) -> int | None:
    """SIGINT, then SIGKILL the process group; return the exit code."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGINT)
            proc.wait(timeout)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    return proc.returncode


def json_line(proc, timeout) -> dict | None:
    """The last JSON line a process prints before it exits (or None)."""
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop(proc)
        out, _ = proc.communicate()
    for line in reversed((out or '').splitlines()):
        if line.startswith('{'):
            return json.loads(line)
    return None


def cpu_seconds(pid) -> float:
    """User + system CPU time of a process [s] from /proc/<pid>/stat."""
    with open(f'/proc/{pid}/stat') as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class DiagnosticsListener:
    """Collect the suite's /rig/diagnostics in this process (own context, spin thread)."""

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_diagnostics', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.statuses = []
        self.node.create_subscription(DiagnosticArray, '/rig/diagnostics', self.on_array,
                                      100)
        self.running = True
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.thread.start()

    def on_array(self, array) -> None:
        """Keep every status as (name, {key: value})."""
        for status in array.status:
            self.statuses.append((status.name, {kv.key: kv.value for kv in status.values}))

    def spin(self) -> None:
        """Spin until closed."""
        while self.running:
            self.executor.spin_once(timeout_sec=0.1)

    def take(self, name=DRIVE_STATUS) -> list:
        """Return and forget the collected windows of status ``name`` (values as numbers)."""
        return self.take_all().get(name, [])

    def take_all(self) -> dict:
        """Return and forget every collected window: ``{status name: [values]}`` (numbers)."""
        statuses, self.statuses = self.statuses, []
        windows = {}
        for name, values in statuses:
            windows.setdefault(name, []).append({k: number(v) for k, v in values.items()})
        return windows

    def close(self) -> None:
        """Stop spinning and shut the context down."""
        self.running = False
        self.thread.join()
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def number(text) -> float | str:
    """A diagnostic value as a float when it is one."""
    try:
        return float(text)
    except ValueError:
        return text


def write_params(base, directory, name, diagnostics=None, **drive) -> Path:
    """``base`` with drive and (for every node) ``diagnostics.*`` overrides, as a new file."""
    document = read_parameters(base)
    node_parameters(document, '/**/drive').update(drive)
    if diagnostics:
        node_parameters(document, '/**').setdefault('diagnostics', {}).update(diagnostics)
    return write_parameters(Path(directory) / f'{name}.yaml', document, sort_keys=True)


def run_rig(params, listener, *extra, timeout=600.0, sample_threads=None) -> tuple:
    """
    Run srrc-rig to completion; return (exit code, windows, wall seconds, output).

    ``windows`` maps every status name seen on /rig/diagnostics to its windows.
    ``sample_threads = (after_s, window_s)``: take srrc_ros.bench.threads snapshots of the
    rig's process tree ``after_s`` and ``after_s + window_s`` seconds after the start; the
    difference is then ``windows['threads']`` (with ``window_s``).
    """
    listener.take_all()
    started = time.monotonic()
    proc = start('srrc_ros.tools.rig', '--params', params, '--quiet', *extra,
                 log=subprocess.STDOUT)
    threads = {}
    watcher = None
    if sample_threads:
        watcher = threading.Thread(target=sample_tree, args=(proc, *sample_threads, threads),
                                   daemon=True)
        watcher.start()
    try:
        output, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        stop(proc)
        output, _ = proc.communicate()
    if watcher is not None:
        watcher.join(timeout=5.0)
    time.sleep(0.5)  # the last /diagnostics
    windows = listener.take_all()
    if threads:
        windows['threads'] = threads
    return proc.returncode, windows, time.monotonic() - started, output or ''


def sample_tree(proc, after_s, window_s, out) -> None:
    """Thread CPU and wake-ups of ``proc``'s tree over a window (see run_rig) into ``out``."""
    from srrc_ros.bench.threads import ThreadSampler

    sampler = ThreadSampler(proc.pid)
    time.sleep(after_s)
    if proc.poll() is not None:
        return
    sampler.start()
    time.sleep(window_s)
    if proc.poll() is None:
        out.update(window_s=window_s, processes=sampler.difference())


CONTROL_NODES = ('drive', 'speed_controller', 'disturbance_observer', 'disturbance_injector')


def cpu_per_sample(windows) -> tuple:
    """
    CPU seconds per sample of the control processes, from the nodes' diagnostics windows.

    Each node reports its process's CPU time and its samples per window (nodes/diagnostics.py);
    per process, the CPU of its windows that had samples (all but its first report, which
    holds the start-up) over their samples counts once, whichever of its nodes reported it
    (the drive's if it is there). The sum over processes is the loop's cost of one sample.
    Returns ``(total, {pid: (node, seconds)})``; NaN without such windows.
    """
    per_pid = {}
    for name, entries in windows.items():
        node = name.split(':')[0].rsplit('/', 1)[-1]
        if node not in CONTROL_NODES or not isinstance(entries, list):
            continue
        busy = [w for w in entries[1:] if w.get('samples', 0) > 0
                and isinstance(w.get('process_cpu_s'), float)]
        if not busy:
            continue
        pid = int(busy[0].get('pid', 0))
        value = sum(w['process_cpu_s'] for w in busy) / sum(w['samples'] for w in busy)
        if pid not in per_pid or node == 'drive':
            per_pid[pid] = (node, value)
    total = sum(v for _, v in per_pid.values()) if per_pid else math.nan
    return total, {str(pid): entry for pid, entry in per_pid.items()}


# -- 1. lockstep vs the echo floor ---------------------------------------------------------------

def run_echo(single_process, *args, timeout=300.0, rt_priority=0, recorded=False) -> dict:
    """
    Run the bare three-hop echo (three processes, or three nodes in one); its JSON result.

    ``recorded``: the like-for-like floor, with a recorder-like reader of every hop in a
    process of its own (``--role sink``, normal scheduling like the recorder); the result
    then has ``sink_received``, the messages it took per topic.
    """
    module = 'srrc_ros.bench.echo'
    extra = ['--recorded'] if recorded else []
    sink = start(module, '--role', 'sink', *args) if recorded else None
    try:
        if single_process:
            result = json_line(start(module, '--role', 'all', *args, *extra,
                                     rt_priority=rt_priority), timeout)
        else:
            relays = [start(module, '--role', role, *args, rt_priority=rt_priority)
                      for role in ('relay1', 'relay2')]
            try:
                result = json_line(start(module, '--role', 'source', *args, *extra,
                                         rt_priority=rt_priority), timeout)
            finally:
                for relay in relays:
                    stop(relay)
    finally:
        if sink is not None:
            stop(sink)
            counts = json_line(sink, 10.0)
    if not result or 'error' in result:
        raise RuntimeError(f'echo failed: {result}')
    if sink is not None:
        result['sink_received'] = (counts or {}).get('received')
    return result


FINISHED = re.compile(r'run finished after (\d+) samples .* in ([0-9.]+) s')


def loop_rate(output) -> float:
    """Samples/s of a lockstep run from the drive's closing log line (sample 0 to the end)."""
    match = FINISHED.search(output)
    if not match or not float(match.group(2)):
        raise RuntimeError(f'no "run finished" line from the drive in: {output[-500:]!r}')
    return int(match.group(1)) / float(match.group(2))


LOOPS = {  # lockstep graphs: name -> srrc-rig arguments
    'loop': ['--without', 'disturbance_injector'],  # drive -> speed_controller -> observer
    'full graph': [],  # the loop plus the disturbance injector
}


RECORDED = 'full graph recorded'  # the full graph with --bag
LOCKSTEP_WINDOW_S = 0.25  # diagnostics.period of the lockstep runs


def smoke_loops(args) -> dict:
    """The lockstep graphs to run: all of LOOPS, or with ``--smoke`` the full graph only."""
    return {'full graph': LOOPS['full graph']} if args.smoke else LOOPS


def bench_lockstep(args, work, listener) -> dict:
    """
    Graph and echo rates, both layouts, interleaved rounds; medians and ratios.

    Per layout: the echo with rclpy's typed messages (the floor of a plain rclpy node) and
    with CDR bytes (the suite's wire path), the drive -> speed_controller -> observer loop
    and the full graph with the disturbance injector.
    """
    sizes = args.sizes
    # Short diagnostics windows: the first report of a node (start-up, left out of the CPU
    # per sample) then ends well before sample 0.
    params = write_params(args.params, work, 'lockstep', {'period': LOCKSTEP_WINDOW_S},
                          mode='lockstep', duration=sizes['lockstep_duration'])
    rows = {}
    runs = 0
    for layout, single in (('separate processes', False), ('one process', True)):
        rates = {name: [] for name in ('echo typed', 'echo raw', *LOOPS, RECORDED)}
        cpus = {name: [] for name in (*LOOPS, RECORDED)}
        for _ in range(sizes['rounds']):
            for wire in ('typed', 'raw'):
                rates[f'echo {wire}'].append(run_echo(
                    single, '--samples', sizes['echo_samples'], '--wire', wire)['rate'])
            for name, extra in smoke_loops(args).items():
                code, windows, _, output = run_rig(params, listener, *extra,
                                                   *(['--single-process'] if single else []))
                if code != 0:
                    raise RuntimeError(f'lockstep rig failed ({layout}, {name}): exit {code}')
                rates[name].append(loop_rate(output))
                cpus[name].append(cpu_per_sample(windows)[0])
            # The reference of the real-time CPU with the recorder on (the lockstep drive
            # paces on it, so only the CPU per sample compares, not the rate); --smoke: one
            # process only, to keep the smoke test short.
            if args.smoke and not single:
                continue
            runs += 1
            code, windows, _, output = run_rig(params, listener, '--bag',
                                               Path(work) / f'lockstep_bag_{runs}',
                                               *(['--single-process'] if single else []))
            if code != 0:
                raise RuntimeError(f'lockstep rig failed ({layout}, {RECORDED}): exit {code}')
            rates[RECORDED].append(loop_rate(output))
            cpus[RECORDED].append(cpu_per_sample(windows)[0])
        rates = {name: values for name, values in rates.items() if values}
        row = {f'{name} rates': values for name, values in rates.items()}
        row.update({f'{name} rate': statistics.median(values) for name, values in rates.items()})
        for name in cpus.keys() & rates.keys():
            finite = [c for c in cpus[name] if math.isfinite(c)]
            row[f'{name} cpu per sample s'] = statistics.median(finite) if finite else math.nan
        for name in LOOPS.keys() & rates.keys():
            for wire in ('typed', 'raw'):
                row[f'{name} / echo {wire}'] = statistics.median(
                    g / e for g, e in zip(rates[name], rates[f'echo {wire}']))
        rows[layout] = row
    return {'executor': os.environ.get('SRRC_EXECUTOR', 'events'), 'layouts': rows,
            'samples_per_run': int(round(sizes['lockstep_duration'] * 1000)) + 1}


# -- 2. real time at 1 kHz ----------------------------------------------------------------------

RT_PRIORITY = 50  # SCHED_FIFO priority of the real-time runs that use it


def bench_realtime(args, work, listener) -> dict:
    """
    60 s at 1 kHz with every node and the recorder, in separate processes and in one.

    Each layout runs with normal scheduling and, where this machine allows it and the sizes
    are not ``--smoke`` (the same code under another policy), with the control nodes under
    SCHED_FIFO (``srrc-rig --rt-priority``). Returns ``{'layouts':
    {name: result}}`` with the drive's diagnostics, the bag counts, the watchdog trips, the
    CPU per sample of the control processes (and, per process and kind of thread, CPU and
    wake-ups per sample over the middle of the run: srrc_ros.bench.threads) and, as the
    references, two floors driven by a 1 kHz timer in the same layout and scheduling: the
    bare echo (CDR bytes) and the like-for-like echo with a recorder-like reader of every hop
    (``echo_recorded``). Their round-trip latency and deadline misses are the floor of the
    loop's; ``vs_floor`` has the ratios to both.
    """
    layouts = {'separate processes': [], 'one process': ['--single-process']}
    priorities = [0] + ([RT_PRIORITY] if fifo_allowed(RT_PRIORITY) and not args.smoke else [])
    results = {}
    for priority in priorities:
        for layout, extra in layouts.items():
            name = layout + (', SCHED_FIFO' if priority else '')
            rt = ['--rt-priority', priority] if priority else []
            result = realtime_run(args, work, listener, name.replace(' ', '_').replace(',', ''),
                                  [*extra, *rt])
            # --smoke: in separate processes only the like-for-like floor (a shorter test).
            floors = (('echo', False), ('echo_recorded', True))
            for key, recorded in floors[1:] if args.smoke and not extra else floors:
                result[key] = run_echo(
                    bool(extra), '--wire', 'raw', '--rate', 1000, '--seconds',
                    args.sizes['realtime_echo_duration'], rt_priority=priority,
                    timeout=args.sizes['realtime_echo_duration'] + 120.0, recorded=recorded)
            result['vs_floor'] = floor_ratios(result)
            if not priority and (not args.smoke or extra):
                # Shorter variants of the same layout (--smoke: one process only, to keep the
                # smoke test short): without the recorder, which prices its deliveries, and
                # pinned to CPUs (srrc-rig --loop-cpus / --recorder-cpus).
                short = args.sizes['realtime_echo_duration']
                tag = name.replace(' ', '_')
                result['without_recorder'] = short_run(realtime_run(
                    args, work, listener, tag + '_unrecorded', extra, short, record=False))
                result['pinned'] = {
                    label: short_run(realtime_run(args, work, listener, f'{tag}_pinned_{i}',
                                                  [*extra, *pins], short))
                    for i, (label, pins) in enumerate(list(pinnings().items())[
                        :1 if args.smoke else None])}
            results[name] = result
    return {'layouts': results}


def short_run(result) -> dict:
    """The summary of a shorter real-time variant (see bench_realtime)."""
    return {k: result[k] for k in result if k in (
        'samples', 'miss_ratio', 'latency_p50_s', 'latency_p99_s_median_window',
        'watchdog_trips', 'cpu_per_sample_s', 'cpu_per_sample_by_process', 'threads',
        'duration_s', 'bag')}


def pinnings() -> dict:
    """The CPU pinnings measured: ``{label: srrc-rig arguments}`` (none on one CPU)."""
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) < 2:
        return {}
    first, last = cpus[0], cpus[-1]
    return {f'recorder on CPU {last}': ['--recorder-cpus', last],
            f'loop on CPU {first}, recorder on CPU {last}': ['--loop-cpus', first,
                                                               '--recorder-cpus', last]}


def floor_ratios(result) -> dict:
    """Misses and p99 latency of a real-time run over each floor's (same layout, same run)."""
    ratios = {}
    for key in ('echo', 'echo_recorded'):
        echo = result.get(key)
        if not echo:
            continue
        ratios[key] = {
            'miss_ratio': result['miss_ratio'] / echo['miss_ratio'] if echo['miss_ratio']
            else math.inf if result['miss_ratio'] else 1.0,
            'latency_p99': result['latency_p99_s_median_window'] / echo['latency_p99_s'],
        }
    return ratios


WATCHDOG_TRIP = re.compile(r'no fresh \S*motor_torque_command for')


def realtime_run(args, work, listener, name, extra, duration=None, record=True) -> dict:
    """One real-time run of the suite (see bench_realtime); ``record`` False: no recorder."""
    duration = duration or args.sizes['realtime_duration']
    params = write_params(args.params, work, f'realtime_{name}', mode='realtime',
                          duration=duration)
    bag = Path(work) / f'realtime_bag_{name}'
    recording = ['--bag', bag] if record else []
    # The threads are sampled over the middle of the run (after start-up and discovery).
    code, statuses, _, output = run_rig(params, listener, '--mode', 'realtime', *recording,
                                        *extra, timeout=duration + 120.0,
                                        sample_threads=(3.0 + 0.25 * duration,
                                                        0.5 * duration))
    windows = statuses.get(DRIVE_STATUS, [])
    full = [w for w in windows if w.get('samples', 0) > 1 and 'latency_p50_s' in w]
    steady = full[1:-1] if len(full) >= 3 else full
    missed = max([w.get('total missed', 0.0) for w in windows] or [0.0])
    # The drive's own total (its closing log line) beats a sum over windows, of which a
    # listener may miss some while the machine is saturated.
    match = FINISHED.search(output)
    published = int(match.group(1)) if match else 0
    samples = published or sum(w.get('samples', 0) for w in windows)
    result = {
        'exit_code': code, 'duration_s': duration, 'windows': len(windows), 'samples': samples,
        'missed': missed, 'miss_ratio': missed / samples if samples else math.nan,
        'latency_p50_s': statistics.median([w['latency_p50_s'] for w in full]) if full
        else math.nan,
        'latency_p99_s_median_window': statistics.median([w['latency_p99_s'] for w in steady])
        if steady else math.nan,
        'latency_p99_s_worst_window': max([w['latency_p99_s'] for w in full] or [math.nan]),
        'latency_max_s': max([w['latency_max_s'] for w in full] or [math.nan]),
        'period_jitter_s': math.sqrt(statistics.fmean([w['period_jitter_s'] ** 2 for w in full]))
        if full else math.nan,
        'period_max_s': max([w.get('period_max_s', math.nan) for w in full] or [math.nan]),
        'windows_detail': windows,
    }
    # Watchdog trips: the drive's count on /diagnostics, or its ERROR lines if more of those
    # arrived (a window lost by a saturated listener).
    result['watchdog_trips'] = max([int(w.get('total watchdog trips', 0)) for w in windows]
                                   + [len(WATCHDOG_TRIP.findall(output))])
    result['cpu_per_sample_s'], result['cpu_per_sample_by_process'] = cpu_per_sample(statuses)
    result['threads'] = per_sample_threads(statuses.get('threads'),
                                           samples / duration if samples else 1000.0)
    result['gc_collections_per_1000_samples'] = gc_rate(windows)
    if record:
        result['bag'] = bag_counts(bag, published)
        result['hops'] = hop_latencies(bag)
    return result


def gc_rate(windows) -> list | None:
    """The drive process's garbage collections per 1000 samples, by generation."""
    totals, samples = None, 0
    for window in windows:
        text = window.get('gc_collections')
        if not isinstance(text, str) or not window.get('samples'):
            continue
        counts = [int(n) for n in text.split('/')]
        totals = counts if totals is None else [a + b for a, b in zip(totals, counts)]
        samples += window['samples']
    return [1000.0 * n / samples for n in totals] if totals and samples else None


def per_sample_threads(threads, rate) -> dict:
    """A thread snapshot difference (srrc_ros.bench.threads) per sample at ``rate`` [1/s]."""
    if not threads:
        return {}
    samples = threads['window_s'] * rate
    return {process: {kind: {'cpu_us': 1e6 * entry['cpu_s'] / samples,
                             'wakeups': entry['wakeups'] / samples}
                      for kind, entry in kinds.items()}
            for process, kinds in threads['processes'].items()}


HOPS = (  # (name, from topic, to topic), in /rig
    ('speed_controller: joint_states -> torque_reference', 'joint_states', 'torque_reference'),
    ('disturbance_observer: torque_reference -> motor_torque_command', 'torque_reference',
     'motor_torque_command'),
    ('disturbance_injector: joint_states -> load_torque_command', 'joint_states',
     'load_torque_command'),
)


def hop_latencies(bag, namespace='/rig') -> dict:
    """
    Per hop of the loop, p50 and p99 [s] of the delay between two topics of a sample.

    From one bag: each message's log time (when the recorder took it) and its stamp (the
    sample it answers); a hop is the log time of the answer minus that of its input (the
    recorder's own delay cancels but for its jitter). (A sample's stamp is no reference: on
    the sim backend the grid follows the ticks, not the wall clock.)
    """
    from srrc_ros.bag.reader import Bag, stamp_ns
    try:
        messages = Bag(bag).raw_messages({f'{namespace}/{topic}' for hop in HOPS
                                          for topic in hop[1:]})
    except (OSError, ValueError) as error:
        return {'error': str(error)}
    times = {}
    for message in messages:
        try:
            key = stamp_ns(message.data)
        except ValueError:
            continue
        times.setdefault(message.topic.rsplit('/', 1)[-1], {}).setdefault(
            key, message.log_time_ns)
    result = {}
    for name, source, target in HOPS:
        after, before = times.get(target, {}), times.get(source, {})
        delays = sorted((after[k] - before[k]) * 1e-9 for k in after if k in before)
        if delays:
            result[name] = {'p50_s': delays[len(delays) // 2],
                            'p99_s': delays[min(len(delays) - 1, int(0.99 * len(delays)))],
                            'samples': len(delays)}
    return result


def bag_counts(bag, published) -> dict:
    """Messages per topic in the bag next to the samples the drive published."""
    from srrc_ros.bag.reader import Bag
    try:
        topics = Bag(bag).topics
    except (OSError, ValueError) as error:
        return {'error': str(error)}
    counts = {name: info.count for name, info in topics.items()}
    return {'counts': counts, 'drive_samples_published': published,
            'joint_states_lost': published - counts.get('/rig/joint_states', 0)
            if published else None}


# -- 2b. the cost of misses, on the twin ------------------------------------------------------

def bench_misses(args, realtime=None) -> dict:
    """
    Residual vibration and the |omega_L/T_L| peak against the miss ratio (bench/misses.py).

    The twin (core.simulation with per-sample applied ages) of the parameter file's run, the
    misses drawn at each ratio; ``measured`` adds the miss ratio of each real-time layout of
    this invocation, when it ran, with the nearest row of the table at or above it.
    """
    from srrc_ros.bench.misses import miss_cost, MISS_RATIOS
    from srrc_ros.core.config import load_experiment

    sizes = args.sizes
    ratios = MISS_RATIOS if not args.smoke else (0.0, 0.01, 0.1)
    result = miss_cost(load_experiment(args.params), ratios, sizes['miss_seeds'],
                       sizes['miss_prbs_seconds'])
    measured = {}
    for layout, run in ((realtime or {}).get('layouts') or {}).items():
        ratio = run.get('miss_ratio', math.nan)
        above = [r for r in result['rows'] if r['miss_ratio'] >= ratio]
        measured[layout] = {'miss_ratio': ratio,
                            'costs_at_most': above[0] if above else result['rows'][-1]}
    result['measured'] = measured
    return result


# -- 3. core simulation --------------------------------------------------------------------------

def bench_core(args) -> dict:
    """Scalar simulate and the batched Monte Carlo beside the plain Python loop (best of 2)."""
    import dataclasses

    import numpy as np

    from srrc_ros.bench.reference import reference_loop
    from srrc_ros.core.config import load_experiment
    from srrc_ros.core.simulation import monte_carlo_rigs, simulate

    sizes = args.sizes
    experiment = load_experiment(args.params)
    short = dataclasses.replace(experiment, duration=sizes['sim_duration'])
    n = short.num_samples
    def best_of(rounds, function, *args):
        # The shortest of ``rounds`` runs: one run here was seen to take twice the next one's
        # time (fresh memory for the Monte Carlo's arrays; other tenants of the host).
        best, result = math.inf, None
        for _ in range(rounds):
            del result
            started = time.perf_counter()
            result = function(*args)
            best = min(best, time.perf_counter() - started)
        return best, result

    timings = {}
    timings['plain_loop'], plain = best_of(2, reference_loop, short)
    timings['simulate_scalar'], scalar = best_of(2, simulate, short)
    agree = all(np.array_equal(np.asarray(plain[k]), getattr(scalar, k)) for k in plain)
    batch = dataclasses.replace(experiment, duration=sizes['mc_duration'])
    rigs, _ = monte_carlo_rigs(batch.true_rig, sizes['mc_variants'], 0.2)
    mc_seconds, result = best_of(2, simulate, batch, rigs)
    finite = bool(np.isfinite(result.omega_L[-1]).all())
    del result
    plain_rate = n / timings['plain_loop']
    mc_rate = sizes['mc_variants'] * batch.num_samples / mc_seconds
    return {
        'samples': n, 'plain_loop_rate': plain_rate,
        'simulate_scalar_rate': n / timings['simulate_scalar'],
        'scalar_vs_plain': timings['plain_loop'] / timings['simulate_scalar'],
        'plain_equals_simulate': bool(agree),
        'mc_variants': sizes['mc_variants'], 'mc_samples_per_variant': batch.num_samples,
        'mc_seconds': mc_seconds, 'mc_variant_sample_rate': mc_rate,
        'mc_vs_plain': mc_rate / plain_rate, 'mc_finite': finite,
    }


# -- 4. recorder ---------------------------------------------------------------------------------

def bench_recorder(args, work) -> dict:
    """Rising publish rates on several topics; counts in the bag and recorder CPU share."""
    from srrc_ros.bag.reader import Bag
    from srrc_ros.bench.load import TOPICS

    sizes = args.sizes
    topics = TOPICS[:sizes['recorder_topics']]
    steps = []
    for rate in sizes['recorder_rates']:
        bag = Path(work) / f'recorder_{rate}'
        topic_list = '[' + ','.join(f"'{t}'" for t in topics) + ']'
        recorder = start('srrc_ros.nodes.recorder', '--ros-args', '-r', '__ns:=/recbench',
                         '-p', f'bag_path:={bag}', '-p', f'topics:={topic_list}')
        load = start('srrc_ros.bench.load', '--namespace', '/recbench', '--topics',
                     len(topics), '--rate', rate, '--seconds', sizes['recorder_seconds'])
        cpu0 = wall0 = None
        result = None
        for line in load.stdout:
            if line.strip() == 'start':
                cpu0, wall0 = cpu_seconds(recorder.pid), time.monotonic()
            elif line.startswith('{'):
                cpu1, wall1 = cpu_seconds(recorder.pid), time.monotonic()
                result = json.loads(line)
        load.wait()
        stop(recorder)
        if not result or 'sent' not in result:
            steps.append({'rate_per_topic': rate, 'error': str(result)})
            continue
        try:
            counts = {name: info.count for name, info in Bag(bag).topics.items()}
        except (OSError, ValueError) as error:
            counts = {'error': str(error)}
        lost = {t: n - counts.get(t, 0) for t, n in result['sent'].items()}
        cpu_share = (cpu1 - cpu0) / (wall1 - wall0) if cpu0 is not None else math.nan
        steps.append({
            'rate_per_topic': rate, 'topics': len(topics),
            'achieved_rate_per_topic': result['rate_per_topic'],
            'messages_per_s': result['rate_per_topic'] * len(topics),
            'sent': sum(result['sent'].values()), 'recorded': sum(
                counts.get(t, 0) for t in result['sent']),
            'lost': sum(lost.values()), 'recorder_cpu_share': cpu_share,
        })
    lossless = [s['messages_per_s'] for s in steps if s.get('lost') == 0]
    return {'steps': steps, 'max_lossless_messages_per_s': max(lossless) if lossless else 0.0}


# -- 5. design study on Ray ----------------------------------------------------------------------

def bench_study(args) -> dict:
    """
    srrc-study throughput on a local Ray with 1 and 2 workers beside the in-process core.

    The same designs run in this process (study.evaluate_chunk: the batched core, one design
    after the other) and as Ray tasks; the rates are variant-samples per second (2 runs per
    plant: load step and overload). Ray's overhead per task is timed with empty tasks on the
    same instance after the workers are up; ray.init is reported apart. The Ray records must
    equal the in-process ones.
    """
    from srrc_ros.core.config import load_experiment
    from srrc_ros.tools import study

    sizes = args.sizes
    Ks = study.parse_values('K', sizes['study_K'], 0.0, False)
    ratios = study.parse_values('ratio', sizes['study_ratios'], 0.0, True)
    points = [(K, ratio) for K in Ks for ratio in ratios]
    setup = study.make_setup(load_experiment(args.params), sizes['study_variants'], 0.2, 0,
                             None, 2.0, 0.1)
    work = len(points) * 2 * len(setup.plants) * setup.experiment.num_samples

    def run_in_process():
        started = time.perf_counter()
        records = [study.comparable(r) for r in study.evaluate_chunk(setup, points)]
        return records, time.perf_counter() - started

    expected, before = run_in_process()
    result = {'designs': len(points), 'variants': len(setup.plants),
              'samples_per_run': setup.experiment.num_samples, 'variant_samples': work,
              'ray': {}}
    for workers in (1, 2):
        started = time.perf_counter()
        ray = study.start_ray(None, workers)
        try:
            init = time.perf_counter() - started
            empty = study.remote_function(ray, 'empty_task')
            ray.get([empty.remote() for _ in range(4 * workers)])  # workers up and warm
            started = time.perf_counter()
            ray.get([empty.remote(i) for i in range(sizes['study_empty_tasks'])])
            per_task = (time.perf_counter() - started) / sizes['study_empty_tasks']
            records = []
            started = time.perf_counter()
            tasks = study.submit(ray, setup, points, None, records.extend)
            seconds = time.perf_counter() - started
        finally:
            ray.shutdown()
        got = sorted((study.comparable(r) for r in records),
                     key=lambda r: (r['K'], r['omega_q_ratio']))
        result['ray'][str(workers)] = {
            'init_s': init, 'seconds': seconds, 'tasks': tasks, 'rate': work / seconds,
            'overhead_per_task_s': per_task, 'equal_to_in_process': got == expected}
    again, after = run_in_process()
    # The machine is shared: the in-process reference runs before and after the Ray runs and
    # the faster of the two counts.
    result.update(in_process_s=min(before, after), in_process_s_before_after=[before, after],
                  in_process_rate=work / min(before, after),
                  in_process_repeatable=again == expected)
    one, two = result['ray']['1'], result['ray']['2']
    result['ray_1_vs_in_process'] = one['rate'] / result['in_process_rate']
    result['scaling_efficiency'] = two['rate'] / (2.0 * one['rate'])
    return result


# -- 6. the Foxglove bridge on a real-time run -------------------------------------------------

def bench_foxglove(args, work, listener) -> dict:
    """
    Benchmark 2's real-time run with ``srrc-rig --foxglove`` and a client on every channel.

    Separate processes, normal scheduling, one WebSocket client subscribed to every channel.
    Compare its loop figures with benchmark 2's ``separate processes`` layout for the cost of
    the bridge. Adds ``foxglove``: the bridge's CPU time and share of one core, and the
    messages the client received per topic and per second.
    """
    import socket

    from websockets.sync.client import connect

    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        port = probe.getsockname()[1]
    seen = {'received': {}, 'cpu_s': 0.0, 'first': None, 'last': None}
    done = threading.Event()

    def bridge_pid():
        for entry in os.listdir('/proc'):
            try:
                with open(f'/proc/{entry}/cmdline', 'rb') as stream:
                    command = stream.read().split(b'\0')
            except OSError:
                continue
            if b'srrc_ros.nodes.foxglove_bridge' in command and str(port).encode() in command:
                return int(entry)
        return None

    def watch():
        deadline = time.monotonic() + 120.0
        while not done.is_set() and time.monotonic() < deadline:
            try:
                ws = connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                             open_timeout=2, max_size=None)
                break
            except OSError:
                time.sleep(0.2)
        else:
            return
        pid = bridge_pid()
        topics = {}
        with ws:
            while not done.is_set():
                try:
                    frame = ws.recv(timeout=0.5)
                except TimeoutError:
                    frame = None
                except Exception:  # noqa: B902 - the bridge ended with the run
                    break
                if isinstance(frame, str) and json.loads(frame).get('op') == 'advertise':
                    channels = json.loads(frame)['channels']
                    topics.update({c['id']: c['topic'] for c in channels})
                    ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                        {'id': c['id'], 'channelId': c['id']} for c in channels]}))
                elif isinstance(frame, bytes) and frame[:1] == b'\x01':
                    topic = topics.get(int.from_bytes(frame[1:5], 'little'), '?')
                    seen['received'][topic] = seen['received'].get(topic, 0) + 1
                    seen['last'] = time.monotonic()
                    seen['first'] = seen['first'] or seen['last']
                if pid is not None:
                    try:
                        seen['cpu_s'] = cpu_seconds(pid)
                    except OSError:
                        pid = None

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    try:
        result = realtime_run(args, work, listener, 'foxglove', ['--foxglove', port])
    finally:
        done.set()
        thread.join(timeout=5.0)
    span = (seen['last'] - seen['first']) if seen['first'] else 0.0
    total = sum(seen['received'].values())
    result['foxglove'] = {
        'bridge_cpu_s': seen['cpu_s'],
        'bridge_cpu_share': seen['cpu_s'] / result['duration_s'] if result['duration_s']
        else math.nan,
        'client_messages': total, 'client_messages_per_s': total / span if span else 0.0,
        'received': seen['received'],
    }
    return result


# -- report --------------------------------------------------------------------------------------

BENCH_COLUMNS = ('benchmark', 'measured', 'reference (same run)', 'ratio', 'target')


def bench_identify(args) -> dict:
    """Identification accuracy (srrc_ros.bench.identify); prints its tables."""
    from srrc_ros.bench.identify import identify_benchmark
    result = identify_benchmark(args.smoke)
    print(result['table'], flush=True)
    return result


def table(results: dict) -> str:
    """The Markdown table of the results (``analysis.report.table``), one row per benchmark."""
    rows = []
    lockstep = results.get('lockstep')
    if lockstep:
        for layout, row in lockstep['layouts'].items():
            for name in (name for name in LOOPS if f'{name} rate' in row):
                rows.append([
                    f"lockstep {name}, {layout} ({lockstep['executor']})",
                    f"{row[f'{name} rate']:,.0f} samples/s",
                    f"echo, typed messages {row['echo typed rate']:,.0f}/s; echo, CDR bytes "
                    f"{row['echo raw rate']:,.0f}/s",
                    f"{row[f'{name} / echo typed']:.2f} x; {row[f'{name} / echo raw']:.2f} x",
                    '>= 0.7 x (CDR bytes)'])
                cpu = row.get(f'{name} cpu per sample s', math.nan)
                if math.isfinite(cpu):
                    rows.append([f'lockstep {name}, {layout}: CPU per sample',
                                 f'{cpu * 1e6:.0f} us', '', '', ''])
            cpu = row.get(f'{RECORDED} cpu per sample s', math.nan)
            if f'{RECORDED} rate' in row:
                rows.append([f'lockstep full graph with the recorder, {layout}',
                             f"{row[f'{RECORDED} rate']:,.0f} samples/s (paced by the "
                             f"recorder), CPU per sample {cpu * 1e6:.0f} us", '', '', ''])
    for layout, realtime in results.get('realtime', {}).get('layouts', {}).items():
        ms = 1e3
        rows.append([f"real time 1 kHz, {layout}, {realtime['duration_s']:g} s, recorder on",
                     f"misses {realtime['missed']:.0f} / {realtime['samples']:.0f} = "
                     f"{realtime['miss_ratio']:.3%}", '', '', '<= 0.1 %'])
        rows.append([f'latency stamp -> command at drive, {layout}',
                     f"p50 {realtime['latency_p50_s'] * ms:.3f} ms, p99 "
                     f"{realtime['latency_p99_s_median_window'] * ms:.3f} ms (median 1-s window; "
                     f"worst {realtime['latency_p99_s_worst_window'] * ms:.3f}), max "
                     f"{realtime['latency_max_s'] * ms:.2f} ms", '', '', 'p99 <= 0.5 ms'])
        rows.append([f'period jitter (RMS), {layout}',
                     f"{realtime['period_jitter_s'] * ms:.3f} ms, longest period "
                     f"{realtime['period_max_s'] * ms:.2f} ms", '', '', ''])
        for key, what in (('echo', 'bare echo'),
                          ('echo_recorded', 'echo + recorder-like reader of every hop')):
            echo = realtime.get(key)
            if not echo:
                continue
            ratio = realtime.get('vs_floor', {}).get(key)
            rows.append([f'floor: {what} at 1 kHz (CDR bytes), {layout}',
                         f"misses {echo['miss_ratio']:.3%}; p50 {echo['latency_p50_s'] * ms:.3f} "
                         f"ms, p99 {echo['latency_p99_s'] * ms:.3f} ms, max "
                         f"{echo['latency_max_s'] * ms:.2f} ms", 'the loop: misses, p99',
                         f"{ratio['miss_ratio']:.2f} x, {ratio['latency_p99']:.2f} x"
                         if ratio else '', '<= 2 x (misses or <= 0.1 %)'])
        if 'watchdog_trips' in realtime:
            rows.append([f'watchdog trips, {layout}', f"{realtime['watchdog_trips']}", '', '',
                         '0'])
        cpu = realtime.get('cpu_per_sample_s', math.nan)
        lockstep_row = results.get('lockstep', {}).get('layouts', {}).get(
            layout.replace(', SCHED_FIFO', ''), {})
        references = [(what, lockstep_row.get(f'{key} cpu per sample s', math.nan)) for what, key
                      in (('lockstep full graph', 'full graph'),
                          ('with the recorder', RECORDED))]
        references = [(what, value) for what, value in references if math.isfinite(value)]
        if math.isfinite(cpu):
            rows.append([f'CPU per sample of the control processes, {layout}',
                         f'realtime {cpu * 1e6:.0f} us',
                         '; '.join(f'{what} {value * 1e6:.0f} us' for what, value in references),
                         '; '.join(f'{cpu / value:.2f} x' for _, value in references), '<= 2 x'])
        threads = realtime.get('threads') or {}
        if threads:
            parts = []
            for process, kinds in sorted(threads.items()):
                total = sum(k['cpu_us'] for k in kinds.values())
                wakeups = sum(k['wakeups'] for k in kinds.values())
                detail = ', '.join(f"{kind} {k['cpu_us']:.0f}" for kind, k in sorted(
                    kinds.items(), key=lambda item: -item[1]['cpu_us']) if k['cpu_us'] >= 1)
                parts.append(f'{process} {total:.0f} us, {wakeups:.1f} wake-ups ({detail})')
            rows.append([f'CPU per sample by process and thread, {layout}', '; '.join(parts),
                         '', '', ''])
        off = realtime.get('without_recorder')
        if off:
            rows.append([f"the same without the recorder, {layout}, {off['duration_s']:g} s",
                         f"misses {off['miss_ratio']:.3%}, p99 "
                         f"{off['latency_p99_s_median_window'] * ms:.3f} ms, CPU per sample "
                         f"{off['cpu_per_sample_s'] * 1e6:.0f} us", 'with the recorder',
                         f"CPU {realtime['cpu_per_sample_s'] / off['cpu_per_sample_s']:.2f} x"
                         if off['cpu_per_sample_s'] else '', ''])
        for label, pinned in (realtime.get('pinned') or {}).items():
            ratios = [f'{pinned[key] / realtime[key]:.2f} x' if realtime[key] else 'inf x'
                      for key in ('miss_ratio', 'cpu_per_sample_s')]
            rows.append([f"pinned: {label}, {layout}, {pinned['duration_s']:g} s",
                         f"misses {pinned['miss_ratio']:.3%}, p99 "
                         f"{pinned['latency_p99_s_median_window'] * ms:.3f} ms, CPU per sample "
                         f"{pinned['cpu_per_sample_s'] * 1e6:.0f} us, watchdog trips "
                         f"{pinned['watchdog_trips']}", 'not pinned (above): misses, CPU',
                         ', '.join(ratios), ''])
        hops = {k: v for k, v in (realtime.get('hops') or {}).items() if 'p50_s' in v}
        if hops:
            rows.append([f'per hop, from the bag (log times), {layout}', '; '.join(
                f"{name} p50 {hop['p50_s'] * ms:.3f} ms, p99 {hop['p99_s'] * ms:.3f} ms"
                for name, hop in hops.items()), '', '', ''])
        bag = realtime.get('bag', {})
        if 'counts' in bag:
            rows.append([f'recorder in the real-time run, {layout}',
                         f"joint_states lost: {bag['joint_states_lost']} of "
                         f"{bag['drive_samples_published']:.0f}", '', '', '0'])
    misses = results.get('misses')
    if misses:
        for row in misses['rows']:
            rows.append([f"twin with {row['miss_ratio']:.1%} misses",
                         f"residual ω_L {row['residual_omega_L']:.4f} rad/s after the step, "
                         f"{row['residual_after_load']:.4f} after the load step; peak "
                         f"ω_L/T_L gain {row['peak_omega_L_T_L']:.3f} rad/(s N m) at "
                         f"{row['peak_hz']:.1f} Hz", 'no misses',
                         f"residual after the load {row['residual_after_load_vs_no_miss']:.3f} "
                         f"x, peak {row['peak_omega_L_T_L_vs_no_miss']:.3f} x", ''])
        for layout, measured in misses.get('measured', {}).items():
            row = measured['costs_at_most']
            rows.append([f'cost of the measured misses, real time {layout}',
                         f"{measured['miss_ratio']:.3%} misses: at most the "
                         f"{row['miss_ratio']:.1%} row", 'no misses',
                         f"residual after the load {row['residual_after_load_vs_no_miss']:.3f} "
                         f"x, peak {row['peak_omega_L_T_L_vs_no_miss']:.3f} x", ''])
        rows.append(['peak ω_L/T_L gain, exact sampled loop without misses',
                     f"{misses['sampled_loop_peak']:.3f} rad/(s N m)", '', '', ''])
    core = results.get('core')
    if core:
        rows.append(['core simulate, scalar', f"{core['simulate_scalar_rate']:,.0f} samples/s",
                     f"plain Python loop {core['plain_loop_rate']:,.0f} samples/s",
                     f"{core['scalar_vs_plain']:.2f} x", ''])
        rows.append([f"core Monte Carlo {core['mc_variants']} x "
                     f"{core['mc_samples_per_variant']} samples",
                     f"{core['mc_variant_sample_rate']:,.0f} variant-samples/s", 'plain loop',
                     f"{core['mc_vs_plain']:.1f} x", '>= 50 x'])
    recorder = results.get('recorder')
    if recorder:
        for step in recorder['steps']:
            if 'error' in step:
                rows.append([f"recorder {step['rate_per_topic']}/s per topic",
                             f"failed: {step['error']}", '', '', ''])
                continue
            rows.append([f"recorder, {step['topics']} topics x "
                         f"{step['achieved_rate_per_topic']:,.0f}/s",
                         f"{step['messages_per_s']:,.0f} msg/s, lost {step['lost']} of "
                         f"{step['sent']}, CPU {step['recorder_cpu_share']:.0%} of a core", '',
                         '', '0 lost at 1 kHz'])
    study = results.get('study')
    if study:
        size = f"{study['designs']} designs x {study['variants']} plants x 2 runs"
        rows.append([f'study, in-process batched core, {size}',
                     f"{study['in_process_rate']:,.0f} variant-samples/s", '', '', ''])
        for workers, row in study['ray'].items():
            reference = ('in-process' if workers == '1' else '1 worker x 2')
            ratio = (study['ray_1_vs_in_process'] if workers == '1'
                     else study['scaling_efficiency'])
            rows.append([f"study on local Ray, {workers} worker(s), {row['tasks']} tasks",
                         f"{row['rate']:,.0f} variant-samples/s", reference, f'{ratio:.2f} x',
                         'scaling efficiency' if workers == '2' else ''])
            rows.append([f'Ray overhead per empty task, {workers} worker(s)',
                         f"{row['overhead_per_task_s'] * 1e3:.2f} ms (ray.init "
                         f"{row['init_s']:.1f} s)", '', '', ''])
    return report.table(BENCH_COLUMNS, rows)


def main(argv=None) -> int:
    """Console script entry point."""
    args = parse_args(argv)
    os.environ.update(child_env())
    results = {'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                           'load_average_before': os.getloadavg()},
               'sizes': args.sizes, 'smoke': args.smoke}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix='srrc-bench-') as work:
        listener = None
        try:
            if {'lockstep', 'realtime', 'foxglove'} & set(args.only):
                listener = DiagnosticsListener()
            for name in BENCHMARKS:
                if name not in args.only:
                    continue
                print(f'srrc-bench: {name} ...', file=sys.stderr, flush=True)
                try:
                    if name == 'lockstep':
                        results[name] = bench_lockstep(args, work, listener)
                    elif name == 'realtime':
                        results[name] = bench_realtime(args, work, listener)
                    elif name == 'core':
                        results[name] = bench_core(args)
                    elif name == 'misses':
                        results[name] = bench_misses(args, results.get('realtime'))
                    elif name == 'study':
                        results[name] = bench_study(args)
                    elif name == 'foxglove':
                        results[name] = bench_foxglove(args, work, listener)
                    elif name == 'identify':  # srrc_ros.bench.identify (its own tables)
                        results[name] = bench_identify(args)
                    else:
                        results[name] = bench_recorder(args, work)
                except RuntimeError as error:
                    results[name] = {'error': str(error)}
                    print(f'srrc-bench: {name} failed: {error}', file=sys.stderr)
        finally:
            if listener is not None:
                listener.close()
    results['machine']['load_average_after'] = os.getloadavg()
    results['seconds'] = time.monotonic() - started
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2, default=str) + '\n')
    print(table({k: v for k, v in results.items() if isinstance(v, dict) and 'error' not in v}))
    print(f'\nwritten to {args.out}')
    return 1 if any(isinstance(v, dict) and 'error' in v for v in results.values()) else 0


if __name__ == '__main__':
    raise SystemExit(main())
