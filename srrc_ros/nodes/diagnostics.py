"""
Diagnostics of the nodes: loop statistics, drops by reason and faults on ``diagnostics``.

Each node reports one DiagnosticStatus per window (``diagnostics.period``); the levels and
thresholds are the ``diagnostics.*`` parameters (srrc_ros/nodes/parameters.py).
"""

import gc
import math
import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType

from srrc_ros import graph
from srrc_ros.nodes.parameters import current, DIAGNOSTIC_PARAMS
from srrc_ros.wire import encode_diagnostic_array

OK, WARN, ERROR = (ord(level) for level in (DiagnosticStatus.OK, DiagnosticStatus.WARN,
                                            DiagnosticStatus.ERROR))


class LoopDiagnostics:
    """
    Per-node loop statistics published on /diagnostics at a wall-clock period.

    ``sample(wall_ns)`` marks the arrival of a sample (period, jitter); ``latency(seconds)``
    adds a stamp-to-output latency; ``count(name)`` counts events such as 'missed' or
    'dropped: not finite'; ``saturated(flag)`` tracks time in the torque limit. Each report
    also carries the CPU time of the whole process (all its threads: executor, DDS, timers)
    over the window, in all (``process_cpu_s``) and per sample (``cpu_per_sample_s``), with
    the ``pid``, and the process's garbage collections by generation (``gc_collections``):
    nodes sharing a process report the same process (docs/architecture.md §5).
    Levels: ERROR for faults or p99 latency / miss ratio above the error thresholds, WARN
    above the warning thresholds, OK otherwise.

    A report runs on the executor thread that also runs the loop, so it is kept short: the
    period statistics are running sums, and the message goes out as CDR bytes
    (``srrc_ros.wire.encode_diagnostic_array``). Statistics over the window's list of periods
    and an rclpy message took 0.5-0.9 ms per report, four reports a second in one process,
    each holding up the samples behind it (README, Benchmarks).
    """

    def __init__(self, node, expected_period) -> None:
        self.node = node
        self.expected_period = expected_period
        self.publisher = node.create_publisher(DiagnosticArray, graph.DIAGNOSTICS,
                                               graph.DIAGNOSTICS_QOS.depth)
        self.limits = current(node, DIAGNOSTIC_PARAMS, 'diagnostics.')
        self.faults = {}
        self.values = {}
        self.backend_values = {}  # the drive backend's latest status, merged on publish
        self.totals = {}
        self.window_cpu_s = time.process_time()
        self.window_gc = gc_counts()
        self.reset_window()
        node.create_timer(self.limits['period'], self.publish,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))

    def reset_window(self) -> None:
        """Start a new reporting window."""
        self.periods = 0  # count, sum, sum of squares and largest of the window's periods
        self.period_sum = self.period_squares = self.period_max = 0.0
        self.latencies = []
        self.last_wall_ns = None
        self.samples = 0
        self.saturated_samples = 0
        self.window_counts = {}

    def sample(self, wall_ns=None) -> None:
        """Mark one processed sample at wall time ``wall_ns`` (now by default)."""
        wall_ns = time.monotonic_ns() if wall_ns is None else wall_ns
        if self.last_wall_ns is not None:
            period = (wall_ns - self.last_wall_ns) * 1e-9
            self.periods += 1
            self.period_sum += period
            self.period_squares += period * period
            self.period_max = max(self.period_max, period)
        self.last_wall_ns = wall_ns
        self.samples += 1

    def latency(self, seconds) -> None:
        """Add one latency measurement [s]."""
        self.latencies.append(seconds)

    def count(self, name, n=1) -> None:
        """Count an event in this window and in the run total."""
        self.window_counts[name] = self.window_counts.get(name, 0) + n
        self.totals[name] = self.totals.get(name, 0) + n

    def saturated(self, flag) -> None:
        """Count a sample spent in the torque limit."""
        self.saturated_samples += bool(flag)

    def publish(self) -> None:
        """Publish the window's status and start a new window."""
        level, problems = OK, []
        values = {**self.backend_values, **self.values}
        values['samples'] = self.samples
        cpu = time.process_time()
        values['process_cpu_s'] = cpu - self.window_cpu_s
        values['pid'] = os.getpid()
        if self.samples:
            values['cpu_per_sample_s'] = values['process_cpu_s'] / self.samples
        self.window_cpu_s = cpu
        counts = gc_counts()
        values['gc_collections'] = '/'.join(str(n - n0) for n, n0 in zip(counts,
                                                                          self.window_gc))
        self.window_gc = counts
        if self.periods:
            mean = self.period_sum / self.periods
            values['period_mean_s'] = mean
            values['period_jitter_s'] = math.sqrt(max(0.0, self.period_squares / self.periods
                                                      - mean * mean))
            values['period_max_s'] = self.period_max
        if self.latencies:
            latencies = sorted(self.latencies)
            p99 = latencies[min(len(latencies) - 1, int(0.99 * len(latencies)))]
            values['latency_p50_s'] = latencies[len(latencies) // 2]
            values['latency_p99_s'] = p99
            values['latency_max_s'] = latencies[-1]
            if p99 > self.limits['latency_error']:
                level, problems = ERROR, problems + [f'p99 latency {p99 * 1e3:.2f} ms']
            elif p99 > self.limits['latency_warn']:
                level, problems = max(level, WARN), problems + [f'p99 latency {p99 * 1e3:.2f} ms']
        missed = self.window_counts.get('missed', 0)
        if self.samples:
            ratio = missed / self.samples
            values['miss_ratio'] = ratio
            if ratio > self.limits['miss_error']:
                level, problems = ERROR, problems + [f'{missed} deadline misses']
            elif ratio > self.limits['miss_warn']:
                level, problems = max(level, WARN), problems + [f'{missed} deadline misses']
            fraction = self.saturated_samples / self.samples
            values['saturation_fraction'] = fraction
            if fraction > self.limits['saturation_warn']:
                level, problems = max(level, WARN), problems + [f'saturated {fraction:.0%}']
        for name, n in self.totals.items():
            values[f'total {name}'] = n
        for name, n in self.window_counts.items():
            values[name] = n
        if self.faults:
            level = ERROR
            problems = list(self.faults.values()) + problems
        status = (level, f'{self.node.get_fully_qualified_name()}: loop',
                  '; '.join(problems) if problems else 'OK', self.node.get_name(),
                  [(str(k), format_value(v)) for k, v in values.items()])
        self.publisher.publish(encode_diagnostic_array(
            self.node.get_clock().now().nanoseconds, [status]))
        self.reset_window()

    def set_fault(self, key, message) -> None:
        """Raise (or with ``message=None`` clear) a fault; faults make the level ERROR."""
        if message is None:
            self.faults.pop(key, None)
        else:
            self.faults[key] = message


def gc_counts() -> tuple:
    """Collections so far of each garbage-collector generation of this process."""
    return tuple(generation['collections'] for generation in gc.get_stats())


def format_value(value) -> str:
    """Diagnostic value as text (floats with 6 significant digits)."""
    return f'{value:.6g}' if isinstance(value, float) else str(value)
