"""
srrc-demo: reproduce the paper on the simulated rig and write a report (``make demo``).

Runs, each through the ROS graph in lockstep with every node in its own process and recorded
to a bag: the paper's three Table I controllers (command step then load step, Fig. 9), an
M-sequence run per controller for the frequency responses from omega_ref and from T_L to
omega_L, and the Fig. 7 simulation for R0 = 0.2, 1 and 5. Every run has the one sample of
computation delay a real-time drive has (``delay_samples: 1``, set explicitly here), so the
lockstep graph is the offline twin of the real-time loop. Then it analyses the bags, judges
Fig. 7 over every sign corner of 10 % and 20 % plant errors and a Monte Carlo study of
10-20 % errors (batched core simulation), runs a Monte Carlo study of +/-20 % errors for the
Table I controllers, compares five controllers (the three above, the optimal PID and LQ state
feedback; srrc_ros.analysis.comparison) on the paper's closing claim, draws Fig. 5 and Fig. 6,
and writes ``<out>/report.md`` with the
figures, tables and a claim table (numbers, criterion, verdict per claim) on whether the
simulated rig reproduces the paper's qualitative results.
"""

import argparse
import concurrent.futures
from dataclasses import dataclass, field, replace
import itertools
import json
import math
import os
from pathlib import Path
import queue
import shutil
import subprocess
import sys
import time

import numpy as np

from srrc_ros.analysis import comparison as five
from srrc_ros.analysis import plots, report
from srrc_ros.analysis.loading import load_run
from srrc_ros.analysis.metrics import run_headline_metrics, simulated_headline_metrics
from srrc_ros.analysis.report import cell, claim_table, DASH, metrics_table
from srrc_ros.core import metrics
from srrc_ros.core.config import load_experiment
from srrc_ros.core.design import design as run_design
from srrc_ros.core.frequency import sampled_loop_response
from srrc_ros.core.simulation import monte_carlo_rigs, simulate
from srrc_ros.tools.common import (
    config_path,
    confine_dds,
    node_parameters,
    read_parameters,
    write_parameters,
)

TABLE1 = {'dob': '1-axis DOB', 'fast_rrc': 'fast RRC', 'slow_rrc': 'slow RRC'}
FIG7_R0 = ('0.2', '1', '5')
DOMAIN_STRIDE = 101  # ROS domains of concurrent runs: this one, then +101, +202 (mod 233)
MAX_DOMAIN_ID = 232  # the largest domain id Fast DDS accepts
DELAY_SAMPLES = 1  # the real-time drive's computation delay: command k is applied at tick k+1
ERROR_KEYS = ('J_M0', 'J_L', 'K_s')
ERROR_LEVELS = (0.1, 0.2)  # "10~20 % errors" (the paper, Fig. 7)
# Thresholds of the claims (judge): the verdicts and the criterion texts both read these.
DOB_RESIDUAL_RATIO_MIN = 3.0  # claim 1: residual ω_L, DOB / slow RRC, more than this
PEAK_RATIO_MAX = math.sqrt(2)  # claims 2, 3: a peak 3 dB (√2 x) above the other's
HF_RATIO_MIN = 1.0  # claim 2: T_M content above ω_r0, fast / slow RRC, more than this
OVERSHOOT_MAX_PCT = 10.0  # claim 3: slow RRC's ω_L overshoot below this [%]


@dataclass
class Run:
    """One graph run: a name, its parameter file, and what the analysis needs to know."""

    name: str
    label: str
    source: str
    edits: dict = field(default_factory=dict)
    kind: str = 'step'  # 'step' or 'fr_ref' / 'fr_load' (M-sequence frequency responses)


def plan_runs(quick) -> list:
    """The runs of the demo; ``quick`` shortens them (for the test suite)."""
    runs = []
    delay = {'delay_samples': DELAY_SAMPLES}
    for key, label in TABLE1.items():
        step = {'duration': 0.3, 'disturbance.start': 0.15} if quick else {}
        runs.append(Run(f'table1_{key}', label, f'table1_{key}.yaml', dict(delay, **step)))
        fr = {'duration': 1.2 if quick else 8.0, 'reference.type': 'msequence',
              'reference.amplitude': 1.0, 'reference.bits': 9 if quick else 10,
              'reference.bit_period': 0.001, 'disturbance.type': 'none', **delay}
        runs.append(Run(f'table1_{key}_fr_ref', label, f'table1_{key}.yaml', fr, 'fr_ref'))
        fr_load = dict(fr, **{'reference.type': 'none', 'disturbance.type': 'msequence',
                              'disturbance.start': 0.0, 'disturbance.amplitude': 0.2,
                              'disturbance.bits': fr['reference.bits'],
                              'disturbance.bit_period': 0.001})
        runs.append(Run(f'table1_{key}_fr_load', label, f'table1_{key}.yaml', fr_load,
                        'fr_load'))
    for r0 in FIG7_R0:
        edits = {'duration': 10.0, 'reference.start': 1.0, 'disturbance.start': 6.0} if (
            quick) else {}
        runs.append(Run(f'fig7_r0_{r0}', f'R0 = {r0}', f'fig7_r0_{r0}.yaml',
                        dict(delay, **edits)))
    return runs


def write_params(run, directory) -> Path:
    """Write the run's parameter file (the config file with the run's edits)."""
    document = read_parameters(config_path(run.source))
    sections = {'duration': '/**/drive', 'delay_samples': '/**/drive',
                'reference': '/**/speed_controller',
                'disturbance': '/**/disturbance_injector'}
    for key, value in run.edits.items():
        head, _, leaf = key.partition('.')
        params = node_parameters(document, sections[head])
        if leaf:
            params.setdefault(head, {})[leaf] = value
        else:
            params[head] = value
    return write_parameters(Path(directory) / f'{run.name}.yaml', document,
                            f'# {run.name}: config/{run.source} with {run.edits}\n')


def record(run, params, bag, label, domain) -> None:
    """Run the node suite on ``params`` in ROS domain ``domain``, recorded to ``bag``."""
    print(f'{label} {run.name}: ROS graph, lockstep, one process per node -> {bag}', flush=True)
    started = time.monotonic()
    env = confine_dds()
    env['ROS_DOMAIN_ID'] = str(domain)
    result = subprocess.run(
        [sys.executable, '-m', 'srrc_ros.tools.rig', '--params', str(params), '--bag', str(bag),
         '--quiet'], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if result.returncode != 0:
        raise RuntimeError(f'{run.name}: srrc-rig failed:\n{result.stdout[-3000:]}')
    print(f'{label} {run.name}: done in {time.monotonic() - started:.1f} s', flush=True)


def demo_domains(jobs) -> list:
    """
    One ROS domain per concurrent run: this process's, then others spread over 0..232.

    Concurrent lockstep graphs in one domain would hear each other; separate domains keep
    each run exactly what it is alone (the bags are the same as recorded one at a time).
    """
    base = int(os.environ.get('ROS_DOMAIN_ID') or 0)
    return [(base + DOMAIN_STRIDE * slot) % (MAX_DOMAIN_ID + 1) for slot in range(jobs)]


def record_runs(runs, out, bags, jobs) -> dict:
    """
    Write every run's parameter file and record the runs, ``jobs`` graphs at a time.

    Returns ``{run name: params path}``. The first failure cancels the runs not yet started
    and is raised once the running ones have ended (nothing is left running).
    """
    free = queue.SimpleQueue()
    for domain in demo_domains(jobs):
        free.put(domain)
    params = {}

    def one(index, run):
        bag = bags / run.name
        if bag.exists():
            shutil.rmtree(bag)
        domain = free.get()
        try:
            record(run, params[run.name], bag, f'[{index}/{len(runs)}]', domain)
        finally:
            free.put(domain)

    for run in runs:
        params[run.name] = write_params(run, out / 'params')
    with concurrent.futures.ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(one, i, run) for i, run in enumerate(runs, 1)]
        try:
            for future in concurrent.futures.as_completed(futures):
                future.result()
        except BaseException:
            for future in futures:
                future.cancel()
            raise
    return params


def msequence_period(experiment, kind) -> int:
    """Samples per period of the run's M-sequence (reference or load torque)."""
    profile = experiment.reference if kind == 'fr_ref' else experiment.disturbance
    return int(round((2 ** profile.bits - 1) * profile.bit_period / experiment.rig.T_s))


def measured_response(run_arrays, kind, experiment) -> tuple:
    """
    Frequency response from an M-sequence run: (omega [rad/s], |H|, coherence).

    With two or more whole periods of the sequence recorded, the periods after the first are
    averaged (metrics.periodic_response: exact at the harmonics, coherence reported as 1);
    shorter runs fall back to a Welch cross-spectrum.
    """
    x = run_arrays['omega_ref'] if kind == 'fr_ref' else run_arrays['T_L_cmd']
    T_s = experiment.rig.T_s
    period = msequence_period(experiment, kind)
    if x.size // period >= 2:
        k, H = metrics.periodic_response(x, run_arrays['omega_L'], period)
        return 2 * math.pi * k / (period * T_s), np.abs(H), np.ones(k.size)
    f, H, coherence = metrics.frequency_response(run_arrays['t'], x, run_arrays['omega_L'],
                                                 nperseg=512, fs=1.0 / T_s)
    return 2 * math.pi * f[1:], np.abs(H[1:]), coherence[1:]


def monte_carlo(experiment, variants, spread=0.2, seed=1) -> tuple:
    """Batched core simulation of ``variants`` plants within +/-spread; metrics per variant."""
    rigs, factors = monte_carlo_rigs(experiment.true_rig, variants, spread, seed)
    result = simulate(experiment, plant_rigs=rigs)
    rows = []
    for i in range(variants):
        one = result.variant(i)
        rows.append(simulated_headline_metrics(experiment, one))
    return rows, factors


def plot_time_responses(results, names, path, title) -> None:
    """Fig. 7/9 style: omega_L, omega_M, T_M over time, one column per run."""
    plt = plots.pyplot()
    fig, axes = plt.subplots(3, len(names), figsize=(4.2 * len(names), 7.5), sharex='col',
                             squeeze=False)
    for column, name in enumerate(names):
        run = results[name]
        arrays = run['arrays']
        for row, (key, label) in enumerate((('omega_L', 'ω_L [rad/s]'),
                                            ('omega_M', 'ω_M [rad/s]'),
                                            ('T_M_cmd', 'T_M [N m]'))):
            ax = axes[row][column]
            ax.plot(arrays['t'], arrays[key], lw=0.9)
            if key == 'omega_L':
                ax.plot(arrays['t'], arrays['omega_ref'], 'k:', lw=0.8)
                ax.set_title(run['label'])
            plots.grid(ax)
            if column == 0:
                ax.set_ylabel(label)
        axes[2][column].set_xlabel('t [s]')
    fig.suptitle(title)
    plots.save(fig, path)


def plot_frequency_responses(responses, path) -> None:
    """Measured |omega_L/omega_ref| and |omega_L/T_L| (points) against the sampled model."""
    plt = plots.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for (kind, title), ax in zip((('fr_ref', '|ω_L / ω_ref|'), ('fr_load', '|ω_L / T_L|')),
                                 axes):
        for (label, measured_kind), data in responses.items():
            if measured_kind != kind:
                continue
            line, = ax.loglog(data['omega'], data['measured'], '.', ms=3, alpha=0.6)
            ax.loglog(data['omega'], data['model'], '-', color=line.get_color(), label=label)
        ax.set_title(f'{title}: measured (dots) vs model (lines)')
        ax.set_xlabel('ω [rad/s]')
        plots.grid(ax, which='both')
        ax.legend()
    plots.save(fig, path)


def plot_monte_carlo(studies, path) -> None:
    """Distributions of the Monte Carlo metrics per controller (box plots)."""
    plt = plots.pyplot()
    keys = ('overshoot_pct', 'settling_time_s', 'residual_omega_L', 'dip', 'T_M_hf_rms')
    fig, axes = plt.subplots(1, len(keys), figsize=(3.3 * len(keys), 3.8))
    for ax, key in zip(axes, keys):
        data = [[row[key] for row in rows if math.isfinite(row.get(key, math.nan))]
                for rows in studies.values()]
        ax.boxplot(data, tick_labels=list(studies), showfliers=True)
        ax.set_title(key)
        plots.grid(ax)
    plots.save(fig, path)


def peak(data, low, high) -> tuple:
    """Largest measured magnitude (coherence > 0.5) and its frequency within [low, high] rad/s."""
    mask = (data['omega'] >= low) & (data['omega'] <= high) & (data['coherence'] > 0.5)
    if not np.any(mask):
        return math.nan, math.nan
    index = np.argmax(np.where(mask, data['measured'], -np.inf))
    return float(data['measured'][index]), float(data['omega'][index])


def model_grid(experiment) -> np.ndarray:
    """Frequencies [rad/s] for the sampled model: omega_a/20 up to 95 % of Nyquist."""
    omega_a = experiment.control.design(experiment.rig).omega_a
    return np.geomspace(omega_a / 20.0, 0.95 * math.pi / experiment.rig.T_s, 4000)


def model_load_response(experiment, delay_samples, omega) -> np.ndarray:
    """|omega_L/T_L| [rad/s per N m] of the sampled loop with ``delay_samples`` of delay."""
    design = experiment.control.design(experiment.rig)
    response = sampled_loop_response(omega, experiment.true_rig, experiment.rig, design,
                                     experiment.control.feedback, delay_samples)
    return np.abs(response['omega_L/T_L'])


def model_peak(omega, magnitude, low, high) -> tuple:
    """Largest ``magnitude`` and its frequency [rad/s] within [low, high] rad/s."""
    mask = (omega >= low) & (omega <= high)
    index = np.argmax(np.where(mask, magnitude, -np.inf))
    return float(magnitude[index]), float(omega[index])


def error_corners(levels=ERROR_LEVELS) -> np.ndarray:
    """Every sign corner of the errors in J_M0, J_L, K_s at each level: (8 len(levels), 3)."""
    return np.array([[1.0 + level * sign for sign in signs] for level in levels
                     for signs in itertools.product((-1.0, 1.0), repeat=len(ERROR_KEYS))])


def error_monte_carlo(n, low=ERROR_LEVELS[0], high=ERROR_LEVELS[-1], seed=7) -> np.ndarray:
    """``n`` plants whose J_M0, J_L, K_s errors have a random sign and a size in [low, high]."""
    rng = np.random.default_rng(seed)
    size = rng.uniform(low, high, (n, len(ERROR_KEYS)))
    return 1.0 + rng.choice((-1.0, 1.0), (n, len(ERROR_KEYS))) * size


# Fig. 7 "works": settles within 2 % of the unit step, residual vibration after both steps
# below 5 % of it, and it recovers from the load step.
FIG7_LIMITS = {'steady_state_error': 0.02, 'residual_omega_L': 0.05,
               'residual_after_load': 0.05}
FIG7_MC_PASS = 0.95


def shortfall(values) -> float:
    """Largest metric/limit ratio of a Fig. 7 run (< 1: it works; inf: no recovery)."""
    if not math.isfinite(values.get('recovery_time_s', math.nan)):
        return math.inf
    ratios = [abs(values.get(key, math.nan)) / limit for key, limit in FIG7_LIMITS.items()]
    return max(r if math.isfinite(r) else math.inf for r in ratios)


def works(values) -> bool:
    """Whether a Fig. 7 run meets every limit of FIG7_LIMITS and recovers."""
    return shortfall(values) < 1.0


def plant_study(experiment, factors) -> list:
    """Step metrics of ``experiment`` on the plants ``nominal x factors`` (batched core)."""
    rigs = [experiment.rig.scaled(**dict(zip(ERROR_KEYS, map(float, row)))) for row in factors]
    result = simulate(experiment, plant_rigs=rigs)
    rows = []
    for i in range(len(rigs)):
        one = result.variant(i)
        rows.append(simulated_headline_metrics(experiment, one))
    return rows


def describe_plant(row) -> str:
    """Plant factors as 'J_M0 x1.1, J_L x0.85, K_s x1.2'."""
    return ', '.join(f'{key} x{value:.3g}' for key, value in zip(ERROR_KEYS, row))


def fig7_robustness(experiment, variants, seed=7) -> dict:
    """
    Fig. 7 over the sign corners of 10 % and 20 % errors and ``variants`` random 10-20 % plants.

    Returns a dict: ``corners`` / ``monte_carlo`` (metrics rows), their ``*_factors``,
    ``corners_working`` per level, ``monte_carlo_working`` (fraction), and the ``worst``
    plant of all (its factors, metrics and shortfall).
    """
    corners, random = error_corners(), error_monte_carlo(variants, seed=seed)
    rows = plant_study(experiment, np.vstack([corners, random]))
    corner_rows, random_rows = rows[:len(corners)], rows[len(corners):]
    per_level = len(corners) // len(ERROR_LEVELS)
    factors = np.vstack([corners, random])
    gaps = [shortfall(row) for row in rows]
    worst = int(np.argmax(gaps))
    return {
        'corners': corner_rows, 'corner_factors': corners,
        'monte_carlo': random_rows, 'monte_carlo_factors': random,
        'corners_working': {level: sum(works(r) for r in
                                       corner_rows[i * per_level:(i + 1) * per_level])
                            for i, level in enumerate(ERROR_LEVELS)},
        'corners_per_level': per_level,
        'monte_carlo_working': sum(works(r) for r in random_rows) / max(1, len(random_rows)),
        'worst': {'factors': factors[worst], 'metrics': rows[worst], 'shortfall': gaps[worst],
                  'kind': 'corner' if worst < len(corners) else 'Monte Carlo'},
    }


def sensitivity(experiment, factors) -> dict:
    """Residual vibration after the load step on one plant, each non-ideality removed in turn."""
    plant = dict(zip(ERROR_KEYS, map(float, factors)))
    base = replace(experiment, plant_error=plant)
    variants = {
        'as judged': base,
        'without plant errors': replace(base, plant_error={}),
        'without backlash': replace(base, rig=replace(base.rig, backlash=0.0)),
        'without limiter': replace(base, rig=replace(base.rig, T_M_max=math.inf)),
        'without the computation delay': replace(base, delay_samples=0),
    }
    out = {}
    for label, variant in variants.items():
        result = simulate(variant)
        out[label] = simulated_headline_metrics(variant, result)['residual_after_load']
    return out


@dataclass
class Claim:
    """One of the paper's claims: the numbers that decide it, the rule, the verdict."""

    claim: str
    numbers: dict
    criterion: str
    reproduced: bool
    note: str = ''

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {'claim': self.claim, 'numbers': self.numbers, 'criterion': self.criterion,
                'reproduced': bool(self.reproduced), 'note': self.note}


def decibels(ratio) -> str:
    """A magnitude ratio as text in whole dB (√2 -> '3 dB')."""
    return f'{20 * math.log10(ratio):.0f} dB'


def judge(results, responses, models, fig7, omega_a) -> list:
    """The paper's qualitative claims, each with the numbers that decide it (see Claim)."""
    m = {key: results[f'table1_{key}']['metrics'] for key in TABLE1}
    claims = []
    dob, slow = m['dob']['residual_omega_L'], m['slow_rrc']['residual_omega_L']
    claims.append(Claim(
        'The 1-axis DOB (K = 0) induces big load vibration (Fig. 9a).',
        {'residual ω_L after the command step, DOB [rad/s]': dob,
         'residual ω_L after the command step, slow RRC [rad/s]': slow,
         'DOB / slow RRC': dob / slow,
         'ω_L overshoot, DOB [%]': m['dob']['overshoot_pct'],
         'ω_L overshoot, slow RRC [%]': m['slow_rrc']['overshoot_pct']},
        f'DOB / slow RRC > {DOB_RESIDUAL_RATIO_MIN:g}', dob / slow > DOB_RESIDUAL_RATIO_MIN))

    low, high = 1.2 * omega_a, 4.0 * omega_a
    fast_peak, fast_at = peak(responses[('fast RRC', 'fr_load')], low, high)
    slow_peak, slow_at = peak(responses[('slow RRC', 'fr_load')], low, high)
    hf = m['fast_rrc']['T_M_hf_rms'] / m['slow_rrc']['T_M_hf_rms']
    fast_models = models['fast RRC']
    with_delay = model_peak(fast_models['omega'], fast_models[DELAY_SAMPLES], low, high)
    ideal = model_peak(fast_models['omega'], fast_models[0], low, high)
    at_peak = float(np.interp(fast_at, fast_models['omega'], fast_models[DELAY_SAMPLES]))
    claims.append(Claim(
        'Fast RRC with ω_q = 3 ω_a leaves a harmful high-frequency peak in T_L → ω_L (near '
        '200 rad/s) and high-frequency torque ripple (Fig. 9b).',
        {'measured fast RRC peak |ω_L/T_L| [rad/s/(N m)] at ω [rad/s]': (fast_peak, fast_at),
         'measured slow RRC peak |ω_L/T_L| [rad/s/(N m)] at ω [rad/s]': (slow_peak, slow_at),
         'fast / slow (measured)': fast_peak / slow_peak,
         'measured / model (one-sample delay) at the fast peak': fast_peak / at_peak,
         'model fast RRC peak, one-sample delay [rad/s/(N m)] at ω [rad/s]': with_delay,
         'model fast RRC peak, no delay [rad/s/(N m)] at ω [rad/s]': ideal,
         'T_M content above ω_r0, fast / slow': hf},
        f'measured fast-RRC peak between {low:.0f} and {high:.0f} rad/s (1.2 ω_a to 4 ω_a) '
        f"more than {decibels(PEAK_RATIO_MAX)} (√2 x) above slow RRC's, and fast / slow T_M "
        f'content above ω_r0 > {HF_RATIO_MIN:g}',
        fast_peak > PEAK_RATIO_MAX * slow_peak and hf > HF_RATIO_MIN,
        'Measured from the M-sequence bags, one value per harmonic. The rig here is the ideal '
        'two-inertia model (no sensor noise, gear, friction or backlash), so the peak is '
        "the loop's own: compare the model with and without the drive's one-sample delay."))

    slow_ref_peak, slow_ref_at = peak(responses[('slow RRC', 'fr_ref')], 0.1 * omega_a,
                                      10 * omega_a)
    load_peaks = {label: peak(responses[(label, 'fr_load')], 0.1 * omega_a, 10 * omega_a)
                  for label in TABLE1.values()}
    residuals = {key: m[key]['residual_omega_L'] for key in TABLE1}
    numbers = {'measured slow RRC peak |ω_L/ω_ref| at ω [rad/s]': (slow_ref_peak, slow_ref_at),
               'slow RRC overshoot [%]': m['slow_rrc']['overshoot_pct']}
    numbers.update({f'residual ω_L, {TABLE1[k]} [rad/s]': v for k, v in residuals.items()})
    numbers.update({f'highest measured |ω_L/T_L|, {label} [rad/s/(N m)] at ω [rad/s]': p
                    for label, p in load_peaks.items()})
    claims.append(Claim(
        'Slow RRC gives stable responses without a sharp peak (Fig. 9c).', numbers,
        f'peak |ω_L/ω_ref| < {decibels(PEAK_RATIO_MAX)} (√2), overshoot < '
        f'{OVERSHOOT_MAX_PCT:g} %, and slow RRC has the smallest residual vibration and the '
        'lowest highest |ω_L/T_L| of the three',
        slow_ref_peak < PEAK_RATIO_MAX and m['slow_rrc']['overshoot_pct'] < OVERSHOOT_MAX_PCT
        and residuals['slow_rrc'] == min(residuals.values())
        and load_peaks['slow RRC'][0] == min(p for p, _ in load_peaks.values())))

    numbers, ok, notes = {}, True, []
    for r0, study in fig7.items():
        corners = ', '.join(f"{study['corners_working'][level]}/{study['corners_per_level']}"
                            f' at {level:.0%}' for level in ERROR_LEVELS)
        worst = study['worst']
        numbers[f'R0 = {r0}: configured plant works'] = (
            'yes' if works(results[f'fig7_r0_{r0}']['metrics']) else 'no')
        numbers[f'R0 = {r0}: sign corners working'] = corners
        numbers[f'R0 = {r0}: Monte Carlo plants working'] = (
            f"{study['monte_carlo_working']:.1%} of {len(study['monte_carlo'])}")
        numbers[f'R0 = {r0}: worst plant ({worst["kind"]})'] = describe_plant(worst['factors'])
        numbers[f'R0 = {r0}: worst residual after the load step'] = worst['metrics'].get(
            'residual_after_load', math.nan)
        numbers[f'R0 = {r0}: worst recovery [s]'] = worst['metrics'].get('recovery_time_s',
                                                                         math.nan)
        passed = (all(works(r) for r in study['corners'])
                  and study['monte_carlo_working'] >= FIG7_MC_PASS)
        ok = ok and passed
        if not passed:
            removed = sensitivity(results[f'fig7_r0_{r0}']['experiment'], worst['factors'])
            notes.append(f'R0 = {r0}, worst plant: residual after the load step '
                         + ', '.join(f'{k} {v:.3g}' for k, v in removed.items()) + '.')
    claims.append(Claim(
        'With K = 5 the design works across R0 = 0.2, 1 and 5 (Fig. 7), despite 10-20 % '
        'parameter errors, backlash and the torque limiter.', numbers,
        f"works = |steady-state error| < {FIG7_LIMITS['steady_state_error']:g}, residual "
        f"vibration after both steps < {FIG7_LIMITS['residual_omega_L']:g} (of a unit step) "
        'and recovery from the load step; reproduced if, at every R0, every sign corner of '
        f'{" and ".join(f"{v:.0%}" for v in ERROR_LEVELS)} errors in J_M0, J_L, K_s works and '
        f'at least {FIG7_MC_PASS:.0%} of the Monte Carlo plants do (overshoot reported, not '
        'judged: the paper gives no number for it)',
        ok, ' '.join(notes)))
    return claims


COLUMNS = [('overshoot_pct', 'overshoot [%]'), ('rise_time_s', 'rise [s]'),
           ('settling_time_s', 'settling (2 %) [s]'), ('steady_state_error', 'ss error'),
           ('residual_omega_L', 'residual ω_L'), ('residual_shaft_torque', 'residual T_s'),
           ('dip', 'load dip'), ('recovery_time_s', 'recovery [s]'),
           ('T_M_hf_rms', 'T_M above ω_r0 (rms)'), ('saturated_s', 'saturated [s]')]
DISTRIBUTION_COLUMNS = [c for c in COLUMNS if c[0] != 'saturated_s']  # Monte Carlo medians


def robustness_table(fig7) -> str:
    """Fig. 7 over the plant errors: what works, and the worst plant per R0."""
    header = (['R0'] + [f'corners at {v:.0%}' for v in ERROR_LEVELS]
              + ['Monte Carlo 10-20 %', 'worst plant', 'its ss error', 'its residual ω_L',
                 'its residual after the load step', 'its recovery [s]'])
    rows = []
    for r0, study in fig7.items():
        worst = study['worst']['metrics']
        rows.append(
            [r0] + [f"{study['corners_working'][v]}/{study['corners_per_level']}"
                    for v in ERROR_LEVELS]
            + [f"{study['monte_carlo_working']:.1%} of {len(study['monte_carlo'])}",
               f"{describe_plant(study['worst']['factors'])} ({study['worst']['kind']})"]
            + [cell(worst.get(k, math.nan), missing=DASH) for k in (
                'steady_state_error', 'residual_omega_L', 'residual_after_load',
                'recovery_time_s')])
    return report.table(header, rows)


def delay_table(models, responses, omega_a) -> str:
    """Highest |ω_L/T_L| between 1.2 ω_a and 4 ω_a: measured, and the model with/without delay."""
    low, high = 1.2 * omega_a, 4.0 * omega_a
    rows = []
    for label, model in models.items():
        cells = [peak(responses[(label, 'fr_load')], low, high),
                 model_peak(model['omega'], model[DELAY_SAMPLES], low, high),
                 model_peak(model['omega'], model[0], low, high)]
        rows.append([label] + [f'{report.value(c)} rad/s' for c in cells])
    return report.table(['controller', 'measured (bags, one-sample delay)',
                         'model, one-sample delay', 'model, no delay'], rows)


def plot_delay(models, responses, path) -> None:
    """|ω_L/T_L|: measured (dots) and the sampled model with (lines) and without (dashed) delay."""
    plt = plots.pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    for label, model in models.items():
        data = responses[(label, 'fr_load')]
        line, = ax.loglog(model['omega'], model[DELAY_SAMPLES], '-',
                          label=f'{label}: model, one-sample delay')
        ax.loglog(model['omega'], model[0], '--', color=line.get_color(), lw=0.9,
                  label=f'{label}: model, no delay')
        good = data['coherence'] > 0.5
        ax.loglog(data['omega'][good], data['measured'][good], '.', ms=3,
                  color=line.get_color(), alpha=0.6)
    ax.set_xlabel('ω [rad/s]')
    ax.set_ylabel('|ω_L / T_L| [rad/s per N m]')
    ax.set_title('Load torque to load speed: measured (dots, bags) vs sampled model')
    plots.grid(ax, which='both')
    ax.legend(fontsize='small')
    plots.save(fig, path)


def write_report(out, results, responses, studies, variants, claims, designs, fig7,
                 fig7_variants, models, omega_a, comparison=None) -> None:
    """Write report.md beside the figures."""
    table1 = {results[f'table1_{k}']['label']: results[f'table1_{k}']['metrics']
              for k in TABLE1}
    fig7_rows = {results[f'fig7_r0_{r}']['label']: results[f'fig7_r0_{r}']['metrics']
                 for r in FIG7_R0}
    design_rows = report.table(
        ['controller', 'K', 'ω_q/ω_a', 'K_p', 'K_i', 'b', 'α'],
        [[label, f"{d['K']:.4g}", f"{d['omega_q'] / d['omega_a']:.3g}", f"{d['K_p']:.4g}",
          f"{d['K_i']:.4g}", f"{d['b']:.2g}", f"{d['alpha']:.4g}"]
         for label, d in designs.items()])
    experiment = results['table1_slow_rrc']['experiment']
    eq17 = run_design(experiment.rig, 0.0, T_q=1.0, b=0.0)
    ratios = sorted({round(d['K_i'] / d['K_p'], 1) for d in designs.values()})
    fig7_experiment = results[f'fig7_r0_{FIG7_R0[0]}']['experiment']
    text = f"""# srrc_ros: the paper on the simulated rig

Every run went through the ROS 2 graph (drive, speed_controller, disturbance_observer,
disturbance_injector, recorder; lockstep, one process per node) and was recorded to a bag in
`{results[next(iter(results))]['bag'].parent}`; the numbers below are computed from the bags.
Every run has `delay_samples: {DELAY_SAMPLES}`: the command computed from sample k is applied
from tick k+1, as in the real-time drive, so the lockstep graph is the real-time loop's
offline twin. The Fig. 7 error study and the Monte Carlo studies use the batched core
simulation, which the graph reproduces bit for bit.

## Verdict, claim by claim

{claim_table(claims)}

## Where the fast-RRC peak comes from

Highest |ω_L/T_L| between 1.2 ω_a and 4 ω_a [rad/s per N m at rad/s]:

{delay_table(models, responses, omega_a)}

![|ω_L/T_L| with and without the delay](load_response_delay.png)

## Controllers

{design_rows}

The Table I gains are used as printed. Eq. 17/18 would give K_p = (J_M0+J_L)·ω_a =
{eq17.K_p:.3g} and K_i = {eq17.K_i:.3g} for the rig; Table I's K_i/K_p is
{', '.join(f'{r:g}' for r in ratios)} [1/s].

## Table I rig: command step, then a load step (Fig. 9)

{metrics_table(table1, COLUMNS)}

![Table I time responses](fig9_time.png)

## Frequency responses (M-sequence runs) against the sampled model

Dots: the responses measured from the bags, one per harmonic of the M-sequence (its periods
after the first averaged, core.metrics.periodic_response); lines: the exact frequency
response of the sampled loop with the runs' one-sample delay
(core.frequency.sampled_loop_response).

![frequency responses](frequency_responses.png)

## Fig. 7: K = 5 on the normalized rig for R0 = 0.2, 1, 5

Graph runs with the configured plant errors
({', '.join(f'{k} x{v:g}' for k, v in fig7_experiment.plant_error.items())}):

{metrics_table(fig7_rows, COLUMNS)}

![Fig. 7 time responses](fig7_time.png)

Over the plant errors (batched core simulation, same configuration and delay): every sign
corner of {' and '.join(f'{v:.0%}' for v in ERROR_LEVELS)} errors in J_M0, J_L, K_s, and
{fig7_variants} plants with errors of random sign and size in
[{ERROR_LEVELS[0]:.0%}, {ERROR_LEVELS[-1]:.0%}]. The worst plant is the one furthest from the
limits of claim 4.

{robustness_table(fig7)}

## Monte Carlo: {variants} plants per Table I controller with ±20 % errors in J_M0, J_L, K_s

Median [5 %, 95 %] of each metric.

{report.distribution_table(studies, DISTRIBUTION_COLUMNS)}

![Monte Carlo](monte_carlo.png)

{five.section(comparison, 'five_controllers.png') if comparison else ''}
## Design charts

![Fig. 5](fig5.png) ![Fig. 6](fig6.png)

Units: speeds rad/s, torques N m, times s (Fig. 7: normalized units).
"""
    (out / 'report.md').write_text(text)


def json_default(value) -> object:
    """metrics.json: arrays as lists, non-finite floats as null."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)


def finite_or_none(value) -> object:
    """Replace non-finite floats by None, recursively."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_none(v) for v in value]
    if isinstance(value, np.ndarray):
        return finite_or_none(value.tolist())
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def main(argv=None) -> int:
    """Console script entry point."""
    parser = argparse.ArgumentParser(prog='srrc-demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('report'), help='report directory')
    parser.add_argument('--bags', type=Path, default=Path('bags'), help='bag directory')
    parser.add_argument('--quick', action='store_true', help='short runs (for tests)')
    parser.add_argument('--variants', type=int,
                        help='Monte Carlo plants per controller and per Fig. 7 R0')
    parser.add_argument('--jobs', type=int, default=2, choices=range(1, 9), metavar='N',
                        help='graph runs at a time, each in its own ROS domain (default 2)')
    args = parser.parse_args(argv)
    started = time.monotonic()
    out, bags = args.out.resolve(), args.bags.resolve()
    (out / 'params').mkdir(parents=True, exist_ok=True)
    bags.mkdir(parents=True, exist_ok=True)
    runs = plan_runs(args.quick)
    results, responses, designs, models = {}, {}, {}, {}
    recorded = record_runs(runs, out, bags, args.jobs)
    for run in runs:
        params, bag = recorded[run.name], bags / run.name
        experiment = load_experiment(params)
        if experiment.delay_samples != DELAY_SAMPLES:
            raise RuntimeError(f'{params}: delay_samples {experiment.delay_samples}, '
                               f'expected {DELAY_SAMPLES}')
        arrays = load_run(bag)  # aligned on joint_states (srrc-analyze's reader)
        entry = {'label': run.label, 'bag': bag, 'params': params, 'arrays': arrays,
                 'experiment': experiment}
        design = experiment.control.design(experiment.rig)
        if run.kind == 'step':
            entry['metrics'] = run_headline_metrics(experiment, arrays)
            if run.name.startswith('table1'):
                designs[run.label] = design.to_dict()
        else:
            omega, magnitude, coherence = measured_response(arrays, run.kind, experiment)
            model = sampled_loop_response(omega, experiment.true_rig, experiment.rig, design,
                                          experiment.control.feedback,
                                          experiment.delay_samples)
            key = 'omega_L/omega_ref' if run.kind == 'fr_ref' else 'omega_L/T_L'
            responses[(run.label, run.kind)] = {'omega': omega, 'measured': magnitude,
                                                'coherence': coherence,
                                                'model': np.abs(model[key])}
            if run.kind == 'fr_load':
                grid = model_grid(experiment)
                models[run.label] = {'omega': grid, **{
                    delay: model_load_response(experiment, delay, grid)
                    for delay in (0, DELAY_SAMPLES)}}
        results[run.name] = entry
    variants = args.variants or (10 if args.quick else 200)
    print(f'Monte Carlo: {variants} variants x {len(TABLE1)} controllers (batched core)',
          flush=True)
    studies = {TABLE1[k]: monte_carlo(results[f'table1_{k}']['experiment'], variants)[0]
               for k in TABLE1}
    fig7 = {}
    for r0 in FIG7_R0:
        print(f'Fig. 7, R0 = {r0}: {len(error_corners())} sign corners + {variants} plants '
              'with 10-20 % errors (batched core)', flush=True)
        fig7[r0] = fig7_robustness(results[f'fig7_r0_{r0}']['experiment'], variants)
    print(f'Five controllers (1-axis DOB, fast RRC, slow RRC, optimal PID, state feedback): '
          f'{variants} Monte Carlo plants each (batched core)', flush=True)
    comparison = five.compare(Path(config_path(five.FILES[five.JUDGED])).parent, variants,
                              args.quick)
    five.plot_comparison(comparison, out / 'five_controllers.png')
    print('figures and report', flush=True)
    plot_time_responses(results, [f'table1_{k}' for k in TABLE1], out / 'fig9_time.png',
                        'Table I rig: command step, then load step')
    plot_time_responses(results, [f'fig7_r0_{r}' for r in FIG7_R0], out / 'fig7_time.png',
                        'Fig. 7: K = 5, normalized rig')
    plot_frequency_responses(responses, out / 'frequency_responses.png')
    plot_delay(models, responses, out / 'load_response_delay.png')
    plot_monte_carlo(studies, out / 'monte_carlo.png')
    plots.plot_fig5(out / 'fig5.png')
    plots.plot_fig6(out / 'fig6.png')
    omega_a = results['table1_slow_rrc']['experiment'].control.design(
        results['table1_slow_rrc']['experiment'].rig).omega_a
    claims = judge(results, responses, models, fig7, omega_a)
    write_report(out, results, responses, studies, variants, claims, designs, fig7, variants,
                 models, omega_a, comparison)
    summary = {name: r['metrics'] for name, r in results.items() if 'metrics' in r}
    robustness = {r0: {'corners_working': {f'{k:g}': v for k, v in s['corners_working'].items()},
                       'corners_per_level': s['corners_per_level'],
                       'monte_carlo_working': s['monte_carlo_working'],
                       'monte_carlo_plants': len(s['monte_carlo']),
                       'worst': s['worst']} for r0, s in fig7.items()}
    (out / 'metrics.json').write_text(json.dumps(finite_or_none(
        {'delay_samples': DELAY_SAMPLES, 'runs': summary, 'fig7_robustness': robustness,
         'claims': [c.to_dict() for c in claims],
         'comparison': {'values': {label: r['values']
                                   for label, r in comparison['results'].items()},
                        'verdicts': comparison['verdicts']}}), indent=2, default=json_default))
    print('\n' + metrics_table({results[n]['label'] + f' ({n})': m for n, m in summary.items()},
                               COLUMNS[:8]))
    for i, claim in enumerate(claims, 1):
        print(f"{i}. {'REPRODUCED' if claim.reproduced else 'NOT REPRODUCED'}: {claim.claim}")
        for key, number in claim.numbers.items():
            print(f'     {key}: {report.value(number)}')
    held = [key for key, v in comparison['verdicts'].items() if v['holds']]
    print(f'slow RRC same or superior to the other four on {len(held)} of '
          f'{len(five.METRICS)} metrics: {", ".join(held)}')
    print(f'\nreport: {out / "report.md"} (bags in {bags}), {time.monotonic() - started:.0f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
