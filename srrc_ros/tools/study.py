"""
srrc-study: robust design maps over (K, omega_q/omega_a), swept on Ray.

Every design (K, omega_q/omega_a) of the grid runs the batched core Monte Carlo
(core.simulation.simulate over core.simulation.monte_carlo_rigs plants) with the delay and
limits of the parameter file's experiment, twice per plant: the file's command step and load
step, and a load overload beyond the motor torque limit. Per plant it measures overshoot,
residual vibration, load-step dip, peak |omega_L/T_L| of the sampled loop
(core.frequency.sampled_loop_response with the file's delay_samples) and the overload recovery
time; per design it keeps the worst case and the median over the plants. The grid runs as Ray
tasks, one chunk of designs per task; each finished design is appended to ``results.jsonl``,
so a rerun with the same ``--out`` skips what is done. Then: heatmaps with eq. 15 and the
Table I designs marked, the most robust design that meets the constraints as a parameter file,
and ``summary.md``. Architecture: docs/architecture.md (tools -> core).
"""

import argparse
import dataclasses
import hashlib
import importlib
import json
import math
import os
from pathlib import Path
import signal
import socket
import sys
import threading
import time
from types import ModuleType
from typing import Any

import numpy as np

from srrc_ros.analysis import plots, report
from srrc_ros.analysis.metrics import settle_delay_s
from srrc_ros.core import metrics
from srrc_ros.core.config import Experiment, load_experiment
from srrc_ros.core.design import anti_resonance, inertia_ratio, optimal_observer_time_constant
from srrc_ros.core.frequency import sampled_loop_response
from srrc_ros.core.rig import ConfigError
from srrc_ros.core.simulation import monte_carlo_rigs, simulate
from srrc_ros.tools.common import node_parameters, parameters_text, read_parameters

PROG = 'srrc-study'
# Table I of the paper: (K, omega_q / omega_a).
TABLE_I = {'slow RRC': (2.368, 1.7), 'fast RRC': (3.025, 3.0), 'DOB': (0.0, 2.0)}
# Per-plant metrics, all "larger is worse"; a failed measurement (NaN) counts as +inf.
METRICS = {
    'overshoot_pct': 'overshoot of omega_L after the command step [%]',
    'residual_omega_L': 'residual vibration of omega_L before the load step, RMS [rad/s]',
    'dip_omega_L': '|dip| of omega_L after the load step [rad/s]',
    'peak_omega_L_T_L': 'peak |omega_L/T_L| of the sampled loop [rad/s per N m]',
    'recovery_time_s': 'recovery after the overload ends, to within the band [s]',
}
BAND = 0.02  # settled / recovered: |omega_L - omega_ref| <= 2 % of the command step
FREQUENCIES = 1000  # log-spaced points for the |omega_L/T_L| peak, omega_a/20 .. 0.95 Nyquist
RECOVERY_WINDOW = 1.0  # s of run after the overload ends, at least (default duration)
SMOKE = {'K': '2.368,3.025', 'omega_q_ratio': '1.7,3.0', 'variants': 4}
DEFAULT_K = '0:6:13'
DEFAULT_RATIO = '0.5:4:15'
RESULTS = 'results.jsonl'
SETTINGS = 'study.json'


class UsageError(Exception):
    """A bad command-line input: one line for the user, exit 2."""


# -- grid ------------------------------------------------------------------------------------

def parse_values(name, text, minimum, strict) -> list:
    """
    ``'1,2,3'`` (LIST) or ``'start:stop:count'`` (RANGE, both ends included) -> sorted floats.

    Values must be finite and ``>= minimum`` (``> minimum`` with ``strict``). Raises
    UsageError naming the option and the bad input.
    """
    text = str(text).strip()
    try:
        if ':' in text:
            parts = text.split(':')
            if len(parts) != 3:
                raise ValueError('a RANGE is start:stop:count')
            start, stop = float(parts[0]), float(parts[1])
            count = int(parts[2])
            if count < 1:
                raise ValueError(f'count must be >= 1, got {count}')
            if count > 1 and stop < start:
                raise ValueError('stop must not be below start')
            values = np.linspace(start, stop, count).tolist()
        else:
            values = [float(item) for item in text.split(',')]
    except ValueError as error:
        detail = str(error) if 'RANGE' in str(error) or 'must' in str(error) else 'not a number'
        raise UsageError(f'{name} {text!r}: {detail} (LIST 1,2,3 or RANGE start:stop:count)'
                         ) from None
    for value in values:
        if not math.isfinite(value) or value < minimum or (strict and value == minimum):
            bound = f'> {minimum:g}' if strict else f'>= {minimum:g}'
            raise UsageError(f'{name} {text!r}: every value must be finite and {bound}, '
                             f'got {value:g}')
    return sorted({round_key(v) for v in values})


def round_key(value) -> float:
    """A grid value rounded to 12 significant digits (the key of a design in the results)."""
    return float(f'{float(value):.12g}')


def eq15_ratio(rig, K) -> float:
    """omega_q/omega_a of eq. 15 (core.design.optimal_observer_time_constant) for gain K."""
    omega_a = anti_resonance(rig.J_L, rig.K_s)
    R0 = inertia_ratio(rig.J_M0, rig.J_L)
    return 1.0 / (optimal_observer_time_constant(omega_a, K * R0, R0) * omega_a)


# -- one design ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Setup:
    """
    Everything a task needs besides its designs (shipped to the workers once).

    ``experiment`` the file's Experiment with the study's ``duration`` [s]; ``plants`` the
    Monte Carlo RigParams; ``overload_start`` / ``overload_duration`` [s] and
    ``overload_level`` (units of the nominal T_M_max) of the load overload.
    """

    experiment: object
    plants: tuple
    overload_start: float
    overload_duration: float
    overload_level: float


def make_setup(experiment, variants, spread, seed, duration, overload_level,
               overload_duration) -> Setup:
    """Build the Setup; raises UsageError for an experiment the study cannot evaluate."""
    ref, dist = experiment.reference, experiment.disturbance
    if ref.type != 'step' or dist.type != 'step' or ref.amplitude == 0.0:
        raise UsageError(f'--params: the study needs a step reference and a step load '
                         f'disturbance (got {ref.type!r} and {dist.type!r})')
    if dist.start <= ref.start:
        raise UsageError('--params: the load step must start after the command step')
    start = dist.start
    least = start + overload_duration + 0.1
    if duration is None:
        duration = max(experiment.duration, start + overload_duration + RECOVERY_WINDOW)
    elif duration < least:
        raise UsageError(f'--duration {duration:g}: must be at least {least:g} s (load step at '
                         f'{start:g} s, overload {overload_duration:g} s, 0.1 s to recover)')
    plants, _ = monte_carlo_rigs(experiment.true_rig, variants, spread, seed)
    return Setup(dataclasses.replace(experiment, duration=float(duration)), tuple(plants),
                 start, overload_duration, overload_level)


def point_experiment(setup, K, ratio) -> Experiment:
    """The experiment with control.K = K and omega_q = ratio omega_a (T_q from the ratio)."""
    control = dataclasses.replace(setup.experiment.control, K=K, omega_q_ratio=ratio,
                                  T_q=math.nan)
    return dataclasses.replace(setup.experiment, control=control)


def frequency_grid(experiment) -> 'np.ndarray':
    """Frequencies [rad/s] of the peak search: omega_a/20 up to 95 % of Nyquist."""
    rig = experiment.rig
    omega_a = anti_resonance(rig.J_L, rig.K_s)
    return np.geomspace(omega_a / 20.0, 0.95 * math.pi / rig.T_s, FREQUENCIES)


def variant_metrics(setup, K, ratio) -> tuple:
    """
    Per-plant metrics of one design -> ``({metric: (variants,) array}, settled, recovered)``.

    One batched simulate of 2 x variants columns: the file's load step on every plant, then
    the overload on the same plants. ``settled``: back within the band after the load step
    and staying there; ``recovered``: the same after the overload ends (bool arrays).
    """
    experiment = point_experiment(setup, K, ratio)
    rig = experiment.rig
    design = experiment.control.design(rig)
    plants = list(setup.plants)
    v = len(plants)
    n = experiment.num_samples
    t = np.arange(n) * rig.T_s
    ref, dist = experiment.reference, experiment.disturbance
    load = np.empty((n, 2 * v))
    load[:, :v] = experiment.disturbance(t)[:, None]
    during = ((t >= setup.overload_start - 0.5 * rig.T_s)
              & (t < setup.overload_start + setup.overload_duration - 0.5 * rig.T_s))
    sign = 1.0 if dist.amplitude >= 0.0 else -1.0
    load[:, v:] = np.where(during, sign * setup.overload_level * rig.T_M_max, 0.0)[:, None]
    with np.errstate(all='ignore'):
        result = simulate(experiment, plants + plants, disturbance=load)
        t = result.t
        target = ref.offset + ref.amplitude
        band = BAND * abs(ref.amplitude)
        t_ref, t_load = ref.start, dist.start
        settle = settle_delay_s(design.omega_a, t_ref, t_load)
        end = setup.overload_start + setup.overload_duration
        omega = frequency_grid(experiment)
        out = {name: np.empty(v) for name in METRICS}
        settled = np.empty(v, dtype=bool)
        recovered = np.empty(v, dtype=bool)
        for i, plant in enumerate(plants):
            y = result.omega_L[:, i]
            step = metrics.step_metrics(t, y, ref.offset, target, t_ref, t_end=t_load)
            dip = metrics.disturbance_dip(t, y, t_load, baseline=target, band_abs=band)
            out['overshoot_pct'][i] = step['overshoot_pct']
            out['residual_omega_L'][i] = metrics.residual_vibration(
                t, y, t_ref + settle, t_load - t_ref - settle)
            out['dip_omega_L'][i] = abs(dip['dip'])
            settled[i] = math.isfinite(dip['recovery_time_s']) and np.all(np.isfinite(y))
            response = sampled_loop_response(omega, plant, rig, design,
                                             experiment.control.feedback,
                                             experiment.delay_samples)
            out['peak_omega_L_T_L'][i] = float(np.max(np.abs(response['omega_L/T_L'])))
            y_over = result.omega_L[:, v + i]
            recovery = metrics.settling_time(t, y_over, target, band, t_step=end)
            out['recovery_time_s'][i] = recovery
            recovered[i] = math.isfinite(recovery) and bool(np.all(np.isfinite(y_over)))
    return out, settled, recovered


def summarize(values) -> tuple:
    """``(worst, median)`` of per-plant values; NaN counts as +inf (a failed measurement)."""
    values = np.where(np.isnan(values), math.inf, np.asarray(values, dtype=float))
    return float(np.max(values)), float(np.median(values))


def evaluate_point(setup, K, ratio) -> dict:
    """One design -> its JSON record (worst case and median of every metric)."""
    started = time.perf_counter()
    per_variant, settled, recovered = variant_metrics(setup, K, ratio)
    rig = setup.experiment.rig
    T_q = point_experiment(setup, K, ratio).control.design(rig).T_q
    record = {'K': K, 'omega_q_ratio': ratio, 'T_q': T_q, 'T_q_samples': T_q / rig.T_s,
              'variants': len(setup.plants), 'worst': {}, 'median': {},
              'unsettled': int(np.sum(~settled)), 'unrecovered': int(np.sum(~recovered))}
    for name, values in per_variant.items():
        record['worst'][name], record['median'][name] = summarize(values)
    record['seconds'] = time.perf_counter() - started
    record['worker'] = f'{socket.gethostname()}:{os.getpid()}'
    return record


def evaluate_chunk(setup, points) -> list:
    """A Ray task (or the in-process run): the records of ``points`` [(K, ratio), ...]."""
    return [evaluate_point(setup, K, ratio) for K, ratio in points]


def comparable(record) -> dict:
    """A record without the fields that depend on where and when it ran."""
    return {k: v for k, v in record.items() if k not in ('seconds', 'worker')}


# -- results file ----------------------------------------------------------------------------

def settings_of(args, params_text, setup) -> dict:
    """The settings a results file belongs to (a resume must match them)."""
    return {'params_sha256': hashlib.sha256(params_text.encode()).hexdigest(),
            'params': str(args.params), 'spread': args.spread, 'variants': args.variants,
            'seed': args.seed, 'duration': setup.experiment.duration,
            'overload_level': setup.overload_level,
            'overload_duration': setup.overload_duration, 'band': BAND,
            'frequencies': FREQUENCIES}


def read_results(path) -> dict:
    """
    The records of a results file, keyed by (K, ratio); a torn last line is cut off.

    An interrupted writer can leave half a line; it is removed so appends stay valid.
    """
    records = {}
    if not path.exists():
        return records
    data = path.read_bytes()
    keep = data[:data.rfind(b'\n') + 1]
    if len(keep) != len(data):
        with open(path, 'r+b') as stream:
            stream.truncate(len(keep))
    for line in keep.decode().splitlines():
        if line.strip():
            record = json.loads(line)
            records[(record['K'], record['omega_q_ratio'])] = record
    return records


def prepare_out(out, settings) -> dict:
    """Create ``out`` or check that its study has the same settings; returns done records."""
    out.mkdir(parents=True, exist_ok=True)
    stored = out / SETTINGS
    if stored.exists():
        previous = json.loads(stored.read_text())
        differ = sorted(k for k in settings if previous.get(k) != settings[k] and k != 'params')
        if differ:
            raise UsageError(f'--out {out}: holds a study with other settings '
                             f'({", ".join(differ)}); use another --out')
    else:
        stored.write_text(json.dumps(settings, indent=2) + '\n')
    return read_results(out / RESULTS)


class Sink:
    """Appends records to results.jsonl as they arrive, one flushed line each."""

    def __init__(self, path) -> None:
        self.stream = open(path, 'a')

    def write(self, record) -> None:
        """Append one record."""
        self.stream.write(json.dumps(record) + '\n')
        self.stream.flush()
        os.fsync(self.stream.fileno())

    def close(self) -> None:
        """Close the file."""
        self.stream.close()


class Progress:
    """A one-line progress bar with ETA on stderr (redrawn in place on a terminal)."""

    def __init__(self, total, already, stream=sys.stderr) -> None:
        self.total, self.done, self.already = total, already, already
        self.stream = stream
        self.started = time.monotonic()
        self.tty = stream.isatty()
        self.show()

    def advance(self, count) -> None:
        """``count`` more designs are done."""
        self.done += count
        self.show()

    def show(self) -> None:
        """Draw the bar."""
        width = 30
        fraction = self.done / self.total if self.total else 1.0
        elapsed = time.monotonic() - self.started
        fresh = self.done - self.already
        remaining = (self.total - self.done) * elapsed / fresh if fresh else math.nan
        eta = f'{remaining:.0f} s' if math.isfinite(remaining) else '?'
        bar = '#' * int(round(fraction * width))
        line = (f'{PROG}: [{bar:<{width}}] {self.done}/{self.total} designs '
                f'{fraction:4.0%} elapsed {elapsed:.0f} s ETA {eta}')
        self.stream.write(('\r' + line) if self.tty else line + '\n')
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


# -- Ray -------------------------------------------------------------------------------------

def ray_environment() -> None:
    """
    Environment for this process (and so the local Ray processes it starts): no usage stats.

    ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` makes Ray keep a loopback address as this node's
    address (measured with ray 2.60.0: every gRPC server then listens on 127.0.0.1 only;
    without it they listen on all interfaces, the runtime-env agent on the machine's interface
    address although ``_node_ip_address='127.0.0.1'`` is passed, and a client given
    ``--address 127.0.0.1:PORT`` dials the interface address instead). A cluster on other
    machines is reached at the address given, unchanged.
    """
    os.environ['RAY_USAGE_STATS_ENABLED'] = '0'
    os.environ['RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER'] = '0'
    os.environ.setdefault('RAY_DISABLE_DOCKER_CPU_WARNING', '1')


def start_ray(address=None, workers=None) -> ModuleType:
    """
    ``ray.init`` a local instance on loopback, or connect to the cluster at ``address``.

    The local instance has ``workers`` CPUs (default all of this machine) and no dashboard.
    Returns the ray module; the caller must ``ray.shutdown()``.
    """
    ray_environment()
    if address is not None:
        # `ray start` (2.60) enables token authentication by default and keeps the token in
        # ~/.ray/auth_token, while a client defaults to none; read when ray is imported.
        os.environ.setdefault('RAY_AUTH_MODE', 'token')
    import ray

    options = {'log_to_driver': False, 'configure_logging': True, 'logging_level': 'WARNING',
               'runtime_env': {'env_vars': {'RAY_USAGE_STATS_ENABLED': '0'}}}
    if address is None:
        ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False,
                 _node_ip_address='127.0.0.1', **options)
    else:
        if address.split(':')[0] in ('127.0.0.1', 'localhost'):
            options['_node_ip_address'] = '127.0.0.1'
        ray.init(address=address, **options)
    return ray


def chunks(points, size) -> list:
    """Split ``points`` into lists of at most ``size``."""
    return [points[i:i + size] for i in range(0, len(points), size)]


def chunk_size(points, workers, requested=None) -> int:
    """
    Designs per task: ``requested``, or about four tasks per worker (at most 16 designs).

    One design is tens of milliseconds to seconds of work and a Ray task costs about a
    millisecond (srrc-bench --only study measures it), so a few designs per task amortise
    the scheduling while leaving enough tasks to balance the workers and to resume from.
    """
    if requested:
        return requested
    return max(1, min(16, math.ceil(len(points) / (4 * max(1, workers)))))


def empty_task(payload=None) -> Any:
    """A Ray task that does nothing (srrc-bench measures Ray's overhead per task with it)."""
    return payload


def remote_function(ray, name) -> 'ray.remote_function.RemoteFunction':  # noqa: F821
    """``ray.remote`` of a function of this module, pickled by reference (also as __main__)."""
    return ray.remote(num_cpus=1, max_retries=2)(
        getattr(importlib.import_module('srrc_ros.tools.study'), name))


def submit(ray, setup, points, chunk, on_records) -> int:
    """
    Run ``points`` as Ray tasks on a started Ray; ``on_records(records)`` per finished task.

    Returns the number of tasks.
    """
    remote = remote_function(ray, 'evaluate_chunk')
    total_cpus = int(ray.cluster_resources().get('CPU', 1))
    shared = ray.put(setup)
    parts = chunks(points, chunk_size(points, total_cpus, chunk))
    pending = [remote.remote(shared, part) for part in parts]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            on_records(ray.get(ref))
    return len(parts)


def run_ray(setup, points, address, workers, chunk, on_records) -> None:
    """Start Ray, run ``points`` as tasks (see :func:`submit`), shut Ray down in any case."""
    ray = start_ray(address, workers)
    try:
        if threading.current_thread() is threading.main_thread():
            # ray.init installs a SIGTERM handler that exits at once; take it back so a
            # terminated study still shuts Ray down and leaves whole lines behind.
            signal.signal(signal.SIGTERM, _terminate)
        submit(ray, setup, points, chunk, on_records)
    finally:
        ray.shutdown()


# -- choice, plots, summary ------------------------------------------------------------------

def constraints_of(args, rig) -> list:
    """The stated constraints as ``[(text, predicate(record))]``."""
    return [
        ('every plant settles after the load step and recovers from the overload',
         lambda r: r['unsettled'] == 0 and r['unrecovered'] == 0),
        (f'worst-case overshoot <= {args.max_overshoot:g} %',
         lambda r: r['worst']['overshoot_pct'] <= args.max_overshoot),
        (f'worst-case overload recovery <= {args.max_recovery:g} s',
         lambda r: r['worst']['recovery_time_s'] <= args.max_recovery),
        (f'T_q >= {args.min_tq_samples:g} T_s (step (4) of III.E: T_q not too small)',
         lambda r: r['T_q'] >= args.min_tq_samples * rig.T_s * (1.0 - 1e-9)),
    ]


def choose(records, constraints, objective) -> dict | None:
    """The feasible record with the smallest worst-case ``objective`` (ties: peak), or None."""
    feasible = [r for r in records if all(test(r) for _, test in constraints)]
    if not feasible:
        return None
    return min(feasible, key=lambda r: (r['worst'][objective], r['worst']['peak_omega_L_T_L'],
                                        r['K'], r['omega_q_ratio']))


def chosen_parameters(params_path, record) -> str:
    """The input file with control.K and control.omega_q_ratio of ``record`` (YAML text)."""
    document = read_parameters(params_path)
    touched = False
    for section in document.values():
        parameters = section.get('ros__parameters', {}) if isinstance(section, dict) else {}
        control = parameters.get('control')
        if isinstance(control, dict):
            control['K'] = record['K']
            control['omega_q_ratio'] = record['omega_q_ratio']
            control.pop('T_q', None)  # a given T_q would override omega_q_ratio
            touched = True
    if not touched:
        node_parameters(document, '/**')['control'] = {
            'K': record['K'], 'omega_q_ratio': record['omega_q_ratio']}
    header = (f'# Written by {PROG} from {params_path}: the most robust design of the study\n'
              f"# (K = {record['K']:g}, omega_q = {record['omega_q_ratio']:g} omega_a); "
              f'see summary.md next to this file.\n')
    return parameters_text(document, header)


def edges(centers) -> 'np.ndarray':
    """Cell edges around sorted grid ``centers`` (midpoints; +-0.5 for a single value)."""
    c = np.asarray(centers, dtype=float)
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    middle = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (middle[0] - c[0])], middle, [c[-1] + (c[-1] - middle[-1])]])


def plot_maps(path, records, Ks, ratios, statistic, rig, chosen) -> None:
    """Heatmaps of ``statistic`` ('worst' or 'median') with eq. 15 and Table I marked."""
    plt = plots.pyplot()
    panels = list(METRICS) + ['failed_fraction']
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    by_key = {(r['K'], r['omega_q_ratio']): r for r in records}
    K_fine = np.linspace(min(Ks), max(Ks), 200)
    curve = [eq15_ratio(rig, K) for K in K_fine]
    for ax, name in zip(axes.ravel(), panels):
        grid = np.full((len(ratios), len(Ks)), np.nan)
        for j, ratio in enumerate(ratios):
            for i, K in enumerate(Ks):
                r = by_key.get((K, ratio))
                if r is None:
                    continue
                if name == 'failed_fraction':
                    grid[j, i] = (r['unsettled'] + r['unrecovered']) / (2 * r['variants'])
                else:
                    grid[j, i] = r[statistic][name]
        shown = np.ma.masked_invalid(grid)
        cmap = plt.colormaps['viridis'].copy()
        cmap.set_bad('0.75')
        mesh = ax.pcolormesh(edges(Ks), edges(ratios), shown, cmap=cmap, shading='flat')
        fig.colorbar(mesh, ax=ax)
        ax.plot(K_fine, curve, 'w--', lw=1.2, label='eq. 15')
        for label, (K, ratio) in TABLE_I.items():
            ax.plot(K, ratio, 'o', mfc='none', mec='r', ms=9)
            ax.annotate(label, (K, ratio), color='r', fontsize=8, xytext=(4, 4),
                        textcoords='offset points')
        if chosen is not None:
            ax.plot(chosen['K'], chosen['omega_q_ratio'], '*', color='orange', ms=14,
                    mec='k', label='chosen')
        ax.set_xlim(edges(Ks)[0], edges(Ks)[-1])
        ax.set_ylim(edges(ratios)[0], edges(ratios)[-1])
        title = ('failed plants (unsettled + unrecovered) / runs' if name == 'failed_fraction'
                 else f'{statistic}: {name}')
        ax.set_title(title, fontsize=9)
        ax.set_xlabel('K')
        ax.set_ylabel('ω_q / ω_a')
    axes.ravel()[0].legend(fontsize=7, loc='upper right')
    fig.suptitle(f'{statistic} over the plants; grey: a plant failed (+inf) or not computed')
    plots.save(fig, path)


def number(value, digits=3) -> str:
    """A metric as text (inf for a failure)."""
    return 'inf' if value == math.inf else f'{value:.{digits}g}'


def summary_text(args, settings, records, reference, constraints, chosen, wall) -> str:
    """The Markdown summary of the study."""
    lines = [f'# {PROG}: robust design map', '',
             f"Parameter file `{args.params}`; {settings['variants']} plants with J_M0, J_L, "
             f"K_s within +-{settings['spread']:g} of the file's true plant (seed "
             f"{settings['seed']}); {settings['duration']:g} s at the file's T_s, "
             f"delay_samples and torque limit; load overload "
             f"{settings['overload_level']:g} T_M_max for {settings['overload_duration']:g} s "
             f'at the load step time. Band {BAND:.0%} of the command step. '
             f'{len(records)} designs, {wall:.0f} s wall.', '',
             'Metrics per plant (worst case = max over the plants, a failure counts as inf):', '']
    lines += [f'- `{name}`: {text}' for name, text in METRICS.items()]
    lines += ['', 'Constraints for the chosen design (flags of srrc-study):', '']
    lines += [f'- {text}' for text, _ in constraints]
    lines += ['', f'Objective: smallest worst-case `{args.objective}` (ties: peak |ω_L/T_L|).', '']
    if chosen is None:
        lines += ['**No design of the grid meets the constraints**; no parameter file written.']
    else:
        lines += [f"**Chosen: K = {chosen['K']:g}, ω_q = {chosen['omega_q_ratio']:g} ω_a** "
                  f"(T_q = {chosen['T_q'] * 1e3:.3g} ms), written to `chosen.yaml`."]
    header = (['design', 'K', 'ω_q/ω_a'] + [f'worst {m}' for m in METRICS]
              + ['unsettled', 'unrecovered', 'meets constraints'])
    designs = [('chosen', chosen)] if chosen else []
    designs += [(label, reference.get(key)) for label, key in TABLE_I.items()]
    rows = []
    for label, r in designs:
        if r is None:
            continue
        ok = all(test(r) for _, test in constraints)
        rows.append([label, f"{r['K']:g}", f"{r['omega_q_ratio']:g}"]
                    + [number(r['worst'][m]) for m in METRICS]
                    + [r['unsettled'], r['unrecovered'], 'yes' if ok else 'no'])
    lines += ['', report.table(header, rows)]
    lines += ['', 'Figures: `heatmap_worst.png`, `heatmap_median.png` (dashed: eq. 15; circles: '
              'Table I designs; star: chosen). Raw records: `results.jsonl`.', '']
    return '\n'.join(lines)


# -- command line ----------------------------------------------------------------------------

def parse_args(argv=None) -> argparse.Namespace:
    """Command-line interface."""
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.split('\n\n')[0].split(': ', 1)[1],
        epilog='Grid syntax: LIST is comma-separated values (1,2,3); RANGE is '
               'start:stop:count, count values from start to stop inclusive (0:6:13 = 0, '
               '0.5, ..., 6). Cluster: start Ray with `ray start --head` and `ray start '
               '--address HEAD:6379` on the other machines, then pass --address HEAD:6379.')
    parser.add_argument('--params', required=True, type=Path, help='parameter file (YAML)')
    parser.add_argument('--K', default=None, help=f'K values, LIST or RANGE (default {DEFAULT_K})')
    parser.add_argument('--omega-q-ratio', default=None,
                        help=f'omega_q/omega_a values, LIST or RANGE (default {DEFAULT_RATIO})')
    parser.add_argument('--spread', type=float, default=0.2,
                        help='plant spread: J_M0, J_L, K_s uniform in 1 +- spread (default 0.2)')
    parser.add_argument('--variants', type=int, default=None,
                        help='Monte Carlo plants per design (default 200)')
    parser.add_argument('--seed', type=int, default=0, help='Monte Carlo seed (default 0)')
    parser.add_argument('--duration', type=float, default=None,
                        help="run length [s] (default: the file's, extended to 1 s after "
                             'the overload)')
    parser.add_argument('--overload', type=float, default=2.0,
                        help='load overload in units of T_M_max (default 2.0)')
    parser.add_argument('--overload-duration', type=float, default=0.1,
                        help='overload length [s], from the load step time (default 0.1)')
    parser.add_argument('--out', type=Path, default=Path('study_out'),
                        help='output directory; rerun with the same one to resume')
    parser.add_argument('--address', default=None,
                        help='an existing Ray cluster (e.g. HEAD:6379); default: a local '
                             'instance on 127.0.0.1 with all cores')
    parser.add_argument('--workers', type=int, default=None,
                        help='CPUs of the local instance (default: all)')
    parser.add_argument('--chunk', type=int, default=None,
                        help='designs per Ray task (default: about 4 tasks per CPU)')
    parser.add_argument('--max-overshoot', type=float, default=10.0,
                        help='constraint: worst-case overshoot [%%] (default 10)')
    parser.add_argument('--max-recovery', type=float, default=0.5,
                        help='constraint: worst-case overload recovery [s] (default 0.5)')
    parser.add_argument('--min-tq-samples', type=float, default=2.0,
                        help='constraint: T_q >= this many samples (default 2)')
    parser.add_argument('--objective', choices=list(METRICS), default='residual_omega_L',
                        help='minimised worst-case metric (default residual_omega_L)')
    parser.add_argument('--smoke', action='store_true',
                        help=f"tiny grid for tests: K {SMOKE['K']}, ratio "
                             f"{SMOKE['omega_q_ratio']}, {SMOKE['variants']} plants")
    args = parser.parse_args(argv)
    defaults = SMOKE if args.smoke else {'K': DEFAULT_K, 'omega_q_ratio': DEFAULT_RATIO,
                                         'variants': 200}
    for key, value in defaults.items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    return args


def validate(args) -> None:
    """Check the numeric options; raises UsageError naming the first bad one."""
    args.K_values = parse_values('--K', args.K, 0.0, strict=False)
    args.ratio_values = parse_values('--omega-q-ratio', args.omega_q_ratio, 0.0, strict=True)
    checks = [('--spread', args.spread, 0.0 <= args.spread < 1.0, 'in [0, 1)'),
              ('--variants', args.variants, args.variants >= 1, '>= 1'),
              ('--overload', args.overload, args.overload > 0.0, '> 0'),
              ('--overload-duration', args.overload_duration,
               args.overload_duration > 0.0, '> 0'),
              ('--workers', args.workers, args.workers is None or args.workers >= 1, '>= 1'),
              ('--chunk', args.chunk, args.chunk is None or args.chunk >= 1, '>= 1'),
              ('--duration', args.duration,
               args.duration is None or args.duration > 0.0, '> 0')]
    for name, value, ok, rule in checks:
        if not ok or (isinstance(value, float) and not math.isfinite(value)):
            raise UsageError(f'{name} {value}: must be {rule}')
    if args.address is not None and args.workers is not None:
        raise UsageError('--workers applies to the local instance only, not with --address')


def study(args, progress_stream=sys.stderr) -> int:
    """Run the study described by parsed ``args``; returns the exit code."""
    started = time.monotonic()
    validate(args)
    params_text = args.params.read_text() if args.params.is_file() else None
    if params_text is None:
        raise UsageError(f'--params {args.params}: no such file')
    experiment = load_experiment(args.params)
    setup = make_setup(experiment, args.variants, args.spread, args.seed, args.duration,
                       args.overload, args.overload_duration)
    settings = settings_of(args, params_text, setup)
    done = prepare_out(args.out, settings)
    grid = [(K, ratio) for K in args.K_values for ratio in args.ratio_values]
    wanted = list(dict.fromkeys(grid + list(TABLE_I.values())))
    todo = [key for key in wanted if key not in done]
    if done:
        print(f'{PROG}: {len(wanted) - len(todo)} of {len(wanted)} designs already in '
              f'{args.out / RESULTS}, skipped', file=progress_stream, flush=True)
    if todo:
        sink = Sink(args.out / RESULTS)
        progress = Progress(len(wanted), len(wanted) - len(todo), progress_stream)

        def on_records(records):
            for record in records:
                sink.write(record)
                done[(record['K'], record['omega_q_ratio'])] = record
            progress.advance(len(records))

        try:
            run_ray(setup, todo, args.address, args.workers, args.chunk, on_records)
        finally:
            progress.close()
            sink.close()
    records = [done[key] for key in grid]
    reference = {key: done[key] for key in TABLE_I.values()}
    rig = experiment.rig
    constraints = constraints_of(args, rig)
    chosen = choose(records, constraints, args.objective)
    for statistic in ('worst', 'median'):
        plot_maps(args.out / f'heatmap_{statistic}.png', records, args.K_values,
                  args.ratio_values, statistic, rig, chosen)
    chosen_path = args.out / 'chosen.yaml'
    if chosen is not None:
        chosen_path.write_text(chosen_parameters(args.params, chosen))
    elif chosen_path.exists():
        chosen_path.unlink()
    (args.out / 'summary.md').write_text(summary_text(
        args, settings, records, reference, constraints, chosen, time.monotonic() - started))
    verdict = (f"chosen K = {chosen['K']:g}, omega_q = {chosen['omega_q_ratio']:g} omega_a "
               f'-> {chosen_path}' if chosen else 'no design meets the constraints')
    print(f'{PROG}: {len(records)} designs; {verdict}; summary {args.out / "summary.md"}')
    return 0


def _terminate(signum, frame):
    """SIGTERM -> KeyboardInterrupt, so Ray is shut down and the results file stays valid."""
    raise KeyboardInterrupt


def main(argv=None) -> int:
    """Console script entry point."""
    ray_environment()
    args = parse_args(argv)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        return study(args)
    except (UsageError, ConfigError) as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'\n{PROG}: interrupted; rerun with the same --out to resume', file=sys.stderr)
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


if __name__ == '__main__':
    raise SystemExit(main())
