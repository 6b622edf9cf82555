"""
srrc-demo: reproduce the paper on the simulated rig and write a report (``make demo``).

Runs, each through the ROS graph in lockstep with every node in its own process and recorded
to a bag: the paper's three Table I controllers (command step then load step, Fig. 9), an
M-sequence run per controller for the frequency responses from omega_ref and from T_L to
omega_L, and the Fig. 7 simulation for R0 = 0.2, 1 and 5. Then it analyses the bags, runs a
Monte Carlo study of +/-20 % parameter errors on the batched core simulation, draws Fig. 5
and Fig. 6, and writes ``<out>/report.md`` with the figures, tables and a claim-by-claim
verdict on whether the simulated rig reproduces the paper's qualitative results.
"""

import argparse
from dataclasses import dataclass, field, replace
import json
import math
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
import yaml

from srrc_ros.core import metrics
from srrc_ros.core.config import load_experiment
from srrc_ros.core.frequency import sampled_loop_response
from srrc_ros.core.simulation import monte_carlo_rigs, simulate
from srrc_ros.tools.analyze import load_run
from srrc_ros.tools.common import config_path, confine_dds

TABLE1 = {'dob': '1-axis DOB', 'fast_rrc': 'fast RRC', 'slow_rrc': 'slow RRC'}
FIG7_R0 = ('0.2', '1', '5')


@dataclass
class Run:
    """One graph run: a name, its parameter file, and what the analysis needs to know."""

    name: str
    label: str
    source: str
    edits: dict = field(default_factory=dict)
    kind: str = 'step'  # 'step' or 'fr_ref' / 'fr_load' (M-sequence frequency responses)


def plan_runs(quick):
    """The runs of the demo; ``quick`` shortens them (for the test suite)."""
    runs = []
    for key, label in TABLE1.items():
        step = {'duration': 0.3, 'disturbance.start': 0.15} if quick else {}
        runs.append(Run(f'table1_{key}', label, f'table1_{key}.yaml', step))
        fr = {'duration': 1.2 if quick else 8.0, 'reference.type': 'msequence',
              'reference.amplitude': 1.0, 'reference.bits': 9 if quick else 10,
              'reference.bit_period': 0.001, 'disturbance.type': 'none'}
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
        runs.append(Run(f'fig7_r0_{r0}', f'R0 = {r0}', f'fig7_r0_{r0}.yaml', edits))
    return runs


def write_params(run, directory):
    """Write the run's parameter file (the config file with the run's edits)."""
    document = yaml.safe_load(config_path(run.source).read_text())
    sections = {'duration': '/**/drive', 'reference': '/**/speed_controller',
                'disturbance': '/**/disturbance_injector'}
    for key, value in run.edits.items():
        head, _, leaf = key.partition('.')
        params = document[sections[head]]['ros__parameters']
        if leaf:
            params.setdefault(head, {})[leaf] = value
        else:
            params[head] = value
    path = Path(directory) / f'{run.name}.yaml'
    path.write_text(f'# {run.name}: config/{run.source} with {run.edits}\n'
                    + yaml.safe_dump(document, sort_keys=False))
    return path


def record(run, params, bag, index, total):
    """Run the node suite on ``params`` and record it to ``bag``; raises on failure."""
    print(f'[{index}/{total}] {run.name}: ROS graph, lockstep, one process per node -> {bag}',
          flush=True)
    started = time.monotonic()
    result = subprocess.run(
        [sys.executable, '-m', 'srrc_ros.tools.rig', '--params', str(params), '--bag', str(bag),
         '--quiet'], env=confine_dds(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    if result.returncode != 0:
        raise RuntimeError(f'{run.name}: srrc-rig failed:\n{result.stdout[-3000:]}')
    print(f'    done in {time.monotonic() - started:.1f} s', flush=True)


def step_metrics(experiment, t, omega_ref, omega_L, T_M, shaft):
    """
    Headline metrics of a command-step-then-load-step run, from the configured event times.

    Windows scale with the rig: residual vibration is measured from ``10/omega_a`` after a
    step to the next event; high-frequency torque is the content of T_M above omega_r0.
    """
    design = experiment.control.design(experiment.rig)
    ref, dist = experiment.reference, experiment.disturbance
    t_ref, t_load = ref.start, dist.start if dist.type != 'none' else t[-1]
    settle = min(10.0 / design.omega_a, 0.5 * (t_load - t_ref))
    target = ref.offset + ref.amplitude
    command = metrics.step_metrics(t, omega_L, ref.offset, target, t_ref, t_end=t_load)
    out = {
        'overshoot_pct': command['overshoot_pct'],
        'rise_time_s': command['rise_time_s'],
        'settling_time_s': command['settling_time_s'],
        'steady_state_error': command['steady_state_error'],
        'residual_omega_L': metrics.residual_vibration(
            t, omega_L, t_ref + settle, max(0.0, t_load - t_ref - settle)),
        'residual_shaft_torque': metrics.residual_vibration(
            t, shaft, t_ref + settle, max(0.0, t_load - t_ref - settle)),
        'T_M_hf_rms': metrics.high_frequency_rms(
            t, T_M, min(design.omega_r0 / (2 * math.pi), 0.45 / experiment.rig.T_s)),
        'saturated_s': metrics.time_in_saturation(t, T_M, experiment.rig.T_M_max),
    }
    if dist.type != 'none' and t_load < t[-1]:
        dip = metrics.disturbance_dip(t, omega_L, t_load, baseline=target,
                                      band_abs=0.02 * abs(ref.amplitude or 1.0))
        out.update(dip=dip['dip'], recovery_time_s=dip['recovery_time_s'],
                   residual_after_load=metrics.residual_vibration(
                       t, omega_L, t_load + settle, max(0.0, t[-1] - t_load - settle)))
    return out


def measured_response(run_arrays, kind, T_s):
    """Frequency response estimated from an M-sequence run: (omega [rad/s], |H|, coherence)."""
    x = run_arrays['omega_ref'] if kind == 'fr_ref' else run_arrays['T_L_cmd']
    f, H, coherence = metrics.frequency_response(run_arrays['t'], x, run_arrays['omega_L'],
                                                 nperseg=512, fs=1.0 / T_s)
    return 2 * math.pi * f[1:], np.abs(H[1:]), coherence[1:]


def monte_carlo(experiment, variants, spread=0.2, seed=1):
    """Batched core simulation of ``variants`` plants within +/-spread; metrics per variant."""
    rigs, factors = monte_carlo_rigs(experiment.true_rig, variants, spread, seed)
    result = simulate(experiment, plant_rigs=rigs)
    rows = []
    for i in range(variants):
        one = result.variant(i)
        rows.append(step_metrics(experiment, one.t, one.omega_ref, one.omega_L, one.T_M,
                                 one.shaft_torque))
    return rows, factors


def figure():
    """Matplotlib's pyplot with the Agg backend."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_time_responses(results, names, path, title):
    """Fig. 7/9 style: omega_L, omega_M, T_M over time, one column per run."""
    plt = figure()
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
            ax.grid(alpha=0.3)
            if column == 0:
                ax.set_ylabel(label)
        axes[2][column].set_xlabel('t [s]')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_frequency_responses(responses, path):
    """Measured |omega_L/omega_ref| and |omega_L/T_L| (points) against the sampled model."""
    plt = figure()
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
        ax.grid(which='both', alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_monte_carlo(studies, path):
    """Distributions of the Monte Carlo metrics per controller (box plots)."""
    plt = figure()
    keys = ('overshoot_pct', 'settling_time_s', 'residual_omega_L', 'dip', 'T_M_hf_rms')
    fig, axes = plt.subplots(1, len(keys), figsize=(3.3 * len(keys), 3.8))
    for ax, key in zip(axes, keys):
        data = [[row[key] for row in rows if math.isfinite(row.get(key, math.nan))]
                for rows in studies.values()]
        ax.boxplot(data, tick_labels=list(studies), showfliers=True)
        ax.set_title(key)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def peak(data, low, high):
    """Largest measured magnitude and its frequency within [low, high] rad/s."""
    mask = (data['omega'] >= low) & (data['omega'] <= high) & (data['coherence'] > 0.5)
    if not np.any(mask):
        return math.nan, math.nan
    index = np.argmax(np.where(mask, data['measured'], -np.inf))
    return float(data['measured'][index]), float(data['omega'][index])


def judge(results, responses, omega_a):
    """The paper's qualitative claims, each with the numbers that decide it."""
    m = {key: results[f'table1_{key}']['metrics'] for key in TABLE1}
    claims = []
    ratio = m['dob']['residual_omega_L'] / m['slow_rrc']['residual_omega_L']
    claims.append((
        'The 1-axis DOB (K = 0) induces big load vibration (Fig. 9a).',
        ratio > 3.0,
        f"residual ω_L vibration after the command step: DOB {m['dob']['residual_omega_L']:.3g}"
        f" rad/s vs slow RRC {m['slow_rrc']['residual_omega_L']:.3g} rad/s ({ratio:.1f}x; "
        f"reproduced if > 3x); ω_L overshoot {m['dob']['overshoot_pct']:.0f} % vs "
        f"{m['slow_rrc']['overshoot_pct']:.0f} %."))
    fast_peak, fast_at = peak(responses[('fast RRC', 'fr_load')], 1.2 * omega_a, 4 * omega_a)
    slow_peak, slow_at = peak(responses[('slow RRC', 'fr_load')], 1.2 * omega_a, 4 * omega_a)
    hf = m['fast_rrc']['T_M_hf_rms'] / m['slow_rrc']['T_M_hf_rms']
    claims.append((
        'Fast RRC with ω_q = 3 ω_a leaves a high-frequency peak in T_L → ω_L (near 200 rad/s)'
        ' and high-frequency torque ripple (Fig. 9b).',
        fast_peak > math.sqrt(2) * slow_peak and hf > 1.0,
        f'largest |ω_L/T_L| between {1.2 * omega_a:.0f} and {4 * omega_a:.0f} rad/s: fast '
        f'{fast_peak:.3g} at {fast_at:.0f} rad/s vs slow {slow_peak:.3g} at {slow_at:.0f} rad/s'
        f' (reproduced if > 3 dB higher); T_M content above ω_r0: fast/slow = {hf:.2f} '
        '(reproduced if > 1). The Table I rig here is the ideal two-inertia model: no sensor '
        "noise, gear (the paper's rig has a 1/2 gear), friction or backlash, so high-frequency "
        "effects can only come from the loop's own dynamics; in the model fast RRC has only a "
        'shoulder near 220 rad/s (see the |ω_L/T_L| figure).'))
    slow_ref_peak, slow_ref_at = peak(responses[('slow RRC', 'fr_ref')], 0.1 * omega_a,
                                      10 * omega_a)
    load_peaks = {label: peak(responses[(label, 'fr_load')], 0.1 * omega_a, 10 * omega_a)
                  for label in TABLE1.values()}
    residuals = {key: m[key]['residual_omega_L'] for key in TABLE1}
    claims.append((
        'Slow RRC gives stable responses without a sharp peak (Fig. 9c).',
        slow_ref_peak < math.sqrt(2) and m['slow_rrc']['overshoot_pct'] < 10.0
        and residuals['slow_rrc'] == min(residuals.values())
        and load_peaks['slow RRC'][0] == min(p for p, _ in load_peaks.values()),
        f'peak |ω_L/ω_ref| = {slow_ref_peak:.2f} at {slow_ref_at:.0f} rad/s (reproduced if '
        f"< 3 dB); overshoot {m['slow_rrc']['overshoot_pct']:.1f} % (< 10 %); residual "
        'vibration the smallest of the three ('
        + ', '.join(f'{TABLE1[k]} {v:.3g}' for k, v in residuals.items()) + ' rad/s); highest '
        '|ω_L/T_L| the lowest of the three ('
        + ', '.join(f'{label} {p:.3g} at {w:.0f} rad/s' for label, (p, w) in load_peaks.items())
        + ').'))
    fig7 = {r0: results[f'fig7_r0_{r0}']['metrics'] for r0 in FIG7_R0}
    def works(v):
        return (abs(v['steady_state_error']) < 0.02 and v['residual_omega_L'] < 0.05
                and v.get('residual_after_load', math.inf) < 0.05
                and math.isfinite(v.get('recovery_time_s', math.nan)))

    failing = [r0 for r0, v in fig7.items() if not works(v)]
    why = ''.join(f' R0 = {r0} fails; the same run in the core simulation with one '
                  f'non-ideality removed at a time gives residual vibration after the load '
                  f'step of ' + ', '.join(f'{k} {v:.3g}' for k, v in
                                          sensitivity(results[f'fig7_r0_{r0}']).items()) + '.'
                  for r0 in failing)
    claims.append((
        'With K = 5 the design works across R0 = 0.2, 1 and 5 (Fig. 7), despite 10-20 % '
        'parameter errors, backlash and the torque limiter.',
        not failing,
        '; '.join(f"R0 = {r0}: overshoot {v['overshoot_pct']:.1f} %, residual vibration after "
                  f"the command step {v['residual_omega_L']:.3g} and after the load step "
                  f"{v.get('residual_after_load', math.nan):.3g}, steady-state error "
                  f"{v['steady_state_error']:.3g}, load-step dip {v.get('dip', math.nan):.3g}, "
                  f"recovered in {v.get('recovery_time_s', math.nan):.2f} s"
                  for r0, v in fig7.items())
        + ' (works = settles within 2 % of the step, residual vibration after both steps below '
        '5 % of the step, and recovers from the load step; the overshoot is reported, not '
        'judged, as the paper gives no number for it).' + why))
    return claims


def sensitivity(run):
    """Residual vibration after the load step with each non-ideality of the run removed."""
    experiment = run['experiment']
    variants = {
        'as run': experiment,
        'without plant errors': replace(experiment, plant_error={}),
        'without backlash': replace(experiment, rig=replace(experiment.rig, backlash=0.0)),
        'without limiter': replace(experiment, rig=replace(experiment.rig, T_M_max=math.inf)),
    }
    out = {}
    for label, variant in variants.items():
        result = simulate(variant)
        out[label] = step_metrics(variant, result.t, result.omega_ref, result.omega_L,
                                  result.T_M, result.shaft_torque)['residual_after_load']
    return out


def format_number(value):
    """A table cell."""
    if isinstance(value, float):
        return '–' if not math.isfinite(value) else f'{value:.4g}'
    return str(value)


def metrics_table(rows, columns):
    """A Markdown table of ``rows`` ({name: metrics}) with ``columns`` (key, header)."""
    lines = ['| run | ' + ' | '.join(h for _, h in columns) + ' |',
             '|---|' + '---|' * len(columns)]
    for name, values in rows.items():
        lines.append(f'| {name} | ' + ' | '.join(format_number(values.get(k, math.nan))
                                                 for k, _ in columns) + ' |')
    return '\n'.join(lines)


COLUMNS = [('overshoot_pct', 'overshoot [%]'), ('rise_time_s', 'rise [s]'),
           ('settling_time_s', 'settling (2 %) [s]'), ('steady_state_error', 'ss error'),
           ('residual_omega_L', 'residual ω_L'), ('residual_shaft_torque', 'residual T_s'),
           ('dip', 'load dip'), ('recovery_time_s', 'recovery [s]'),
           ('T_M_hf_rms', 'T_M above ω_r0 (rms)'), ('saturated_s', 'saturated [s]')]


def distribution_table(studies):
    """Median and 5-95 % range of each Monte Carlo metric per controller."""
    keys = [k for k, _ in COLUMNS if k not in ('saturated_s',)]
    lines = ['| controller | ' + ' | '.join(dict(COLUMNS)[k] for k in keys) + ' |',
             '|---|' + '---|' * len(keys)]
    for name, rows in studies.items():
        cells = []
        for key in keys:
            values = np.array([r.get(key, math.nan) for r in rows], dtype=float)
            values = values[np.isfinite(values)]
            cells.append('–' if not values.size else
                         f'{np.median(values):.3g} [{np.percentile(values, 5):.3g}, '
                         f'{np.percentile(values, 95):.3g}]')
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def write_report(out, results, responses, studies, variants, claims, designs):
    """Write report.md beside the figures."""
    table1 = {results[f'table1_{k}']['label']: results[f'table1_{k}']['metrics']
              for k in TABLE1}
    fig7 = {results[f'fig7_r0_{r}']['label']: results[f'fig7_r0_{r}']['metrics']
            for r in FIG7_R0}
    design_rows = '\n'.join(
        f"| {label} | {d['K']:.4g} | {d['omega_q'] / d['omega_a']:.3g} | {d['K_p']:.4g} | "
        f"{d['K_i']:.4g} | {d['b']:.2g} | {d['alpha']:.4g} |" for label, d in designs.items())
    verdicts = '\n'.join(f"{i}. **{'Reproduced' if ok else 'Not reproduced'}** — {claim} "
                         f'{evidence}' for i, (claim, ok, evidence) in enumerate(claims, 1))
    text = f"""# srrc_ros: the paper on the simulated rig

Every run went through the ROS 2 graph (drive, speed_controller, disturbance_observer,
disturbance_injector, recorder; lockstep, one process per node) and was recorded to a bag in
`{results[next(iter(results))]['bag'].parent}`; the numbers below are computed from the bags.
The Monte Carlo study uses the batched core simulation, which the graph reproduces bit for
bit.

## Verdict, claim by claim

{verdicts}

## Controllers

| controller | K | ω_q/ω_a | K_p | K_i | b | α |
|---|---|---|---|---|---|---|
{design_rows}

The Table I gains are used as printed. Eq. 17/18 would give K_p = (J_M0+J_L)·ω_a = 0.804 and
K_i = 37.2 for the rig; Table I's K_i are smaller (K_i/K_p ≈ 33 for all three controllers).

## Table I rig: command step (10 rad/s at t = 0), then a 2 N m load step (Fig. 9)

{metrics_table(table1, COLUMNS)}

![Table I time responses](fig9_time.png)

## Frequency responses (M-sequence runs) against the sampled model

Dots: cross-spectral estimates from the bags (coherence > 0.5 used for peaks); lines: the
exact frequency response of the sampled loop (core.frequency.sampled_loop_response).

![frequency responses](frequency_responses.png)

## Fig. 7: K = 5 on the normalized rig for R0 = 0.2, 1, 5

{metrics_table(fig7, COLUMNS)}

![Fig. 7 time responses](fig7_time.png)

## Monte Carlo: {variants} plants per controller with ±20 % errors in J_M0, J_L, K_s

Median [5 %, 95 %] of each metric.

{distribution_table(studies)}

![Monte Carlo](monte_carlo.png)

## Design charts

![Fig. 5](fig5.png) ![Fig. 6](fig6.png)

Units: speeds rad/s, torques N m, times s (Fig. 7: normalized units).
"""
    (out / 'report.md').write_text(text)


def main(argv=None):
    """Console script entry point."""
    parser = argparse.ArgumentParser(prog='srrc-demo', description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=Path('report'), help='report directory')
    parser.add_argument('--bags', type=Path, default=Path('bags'), help='bag directory')
    parser.add_argument('--quick', action='store_true', help='short runs (for tests)')
    parser.add_argument('--variants', type=int, help='Monte Carlo plants per controller')
    args = parser.parse_args(argv)
    started = time.monotonic()
    out, bags = args.out.resolve(), args.bags.resolve()
    (out / 'params').mkdir(parents=True, exist_ok=True)
    bags.mkdir(parents=True, exist_ok=True)
    runs = plan_runs(args.quick)
    results, responses, designs = {}, {}, {}
    for index, run in enumerate(runs, 1):
        params = write_params(run, out / 'params')
        bag = bags / run.name
        if bag.exists():
            for item in sorted(bag.iterdir()):
                item.unlink()
            bag.rmdir()
        record(run, params, bag, index, len(runs))
        experiment = load_experiment(params)
        arrays = load_run(bag)  # aligned on joint_states (srrc-analyze's reader)
        entry = {'label': run.label, 'bag': bag, 'params': params, 'arrays': arrays,
                 'experiment': experiment}
        design = experiment.control.design(experiment.rig)
        if run.kind == 'step':
            shaft = experiment.rig.K_s * (arrays['theta_M'] - arrays['theta_L'])
            entry['metrics'] = step_metrics(experiment, arrays['t'], arrays['omega_ref'],
                                            arrays['omega_L'], arrays['T_M_cmd'], shaft)
            if run.name.startswith('table1'):
                designs[run.label] = design.to_dict()
        else:
            omega, magnitude, coherence = measured_response(arrays, run.kind,
                                                            experiment.rig.T_s)
            model = sampled_loop_response(omega, experiment.true_rig, experiment.rig, design,
                                          experiment.control.feedback,
                                          experiment.delay_samples)
            key = 'omega_L/omega_ref' if run.kind == 'fr_ref' else 'omega_L/T_L'
            responses[(run.label, run.kind)] = {'omega': omega, 'measured': magnitude,
                                                'coherence': coherence,
                                                'model': np.abs(model[key])}
        results[run.name] = entry
    variants = args.variants or (10 if args.quick else 200)
    print(f'Monte Carlo: {variants} variants x {len(TABLE1)} controllers (batched core)',
          flush=True)
    studies = {TABLE1[k]: monte_carlo(results[f'table1_{k}']['experiment'], variants)[0]
               for k in TABLE1}
    print('figures and report', flush=True)
    from srrc_ros.tools.design import plot_fig5, plot_fig6
    plot_time_responses(results, [f'table1_{k}' for k in TABLE1], out / 'fig9_time.png',
                        'Table I rig: command step, then load step')
    plot_time_responses(results, [f'fig7_r0_{r}' for r in FIG7_R0], out / 'fig7_time.png',
                        'Fig. 7: K = 5, normalized rig')
    plot_frequency_responses(responses, out / 'frequency_responses.png')
    plot_monte_carlo(studies, out / 'monte_carlo.png')
    plot_fig5(out / 'fig5.png')
    plot_fig6(out / 'fig6.png')
    omega_a = results['table1_slow_rrc']['experiment'].control.design(
        results['table1_slow_rrc']['experiment'].rig).omega_a
    claims = judge(results, responses, omega_a)
    write_report(out, results, responses, studies, variants, claims, designs)
    summary = {name: r['metrics'] for name, r in results.items() if 'metrics' in r}
    (out / 'metrics.json').write_text(json.dumps(
        {'runs': summary, 'claims': [{'claim': c, 'reproduced': ok, 'evidence': e}
                                     for c, ok, e in claims]},
        indent=2, default=lambda v: None if isinstance(v, float) and not math.isfinite(v)
        else str(v)))
    print('\n' + metrics_table({results[n]['label'] + f' ({n})': m for n, m in summary.items()},
                               COLUMNS[:8]))
    for i, (claim, ok, _) in enumerate(claims, 1):
        print(f"{i}. {'REPRODUCED' if ok else 'NOT REPRODUCED'}: {claim}")
    print(f'\nreport: {out / "report.md"} (bags in {bags}), {time.monotonic() - started:.0f} s')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
