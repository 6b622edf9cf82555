"""srrc-analyze: metrics and plots of recorded runs, without ROS running.

``srrc-analyze BAG... [--json] [--plots DIR]``

Per bag (a "run"): step metrics of ω_L and ω_M for each reference step (rise time, overshoot,
settling time, steady-state error), disturbance dip and recovery of ω_L for each load-torque
step, residual vibration of ω_L and of the shaft torque T_s ≈ K_s·(θ_M − θ_L) after settling,
high-frequency content of T_M (RMS above ``--hf-cutoff``), time in saturation of T_M, and,
when the run carried an M-sequence, the frequency responses ω_L/ω_ref and ω_L/T_L (or
ω_L/T_M' — eq. 10 — when the excitation entered the torque reference) with the analytic eq. 10
overlaid from the rig and control parameters stored in the bag.

Topics (DESIGN.md section 4): joint_states (position / velocity / effort = [motor, load]),
speed_reference velocity[0], torque_reference effort[0], motor_torque_command effort[0],
disturbance_estimate effort[0], load_torque_command effort[0]. Times are the header stamps
(sample instants; sim time from 0 in lockstep runs), falling back to log times when every
joint_states stamp is zero; each topic is aligned to joint_states by stamp, repeated stamps
(re-sent samples) counted once. ``analyze_run`` takes the same arrays from a recorded run
(``load_run``) or from the core simulation (``run_from_simulation``), so both give the same
numbers for the same configuration.
"""

import argparse
import json
import math
import os
import sys

import numpy as np

from srrc_ros.bag.reader import read_bag
from srrc_ros.core import metrics
from srrc_ros.core.config import flatten
from srrc_ros.core.rig import sample_time

TOPICS = ('joint_states', 'speed_reference', 'torque_reference', 'motor_torque_command',
          'disturbance_estimate', 'load_torque_command')
MSEQUENCE_MIN_SWITCHES = 20


def hold(t_src, x_src, t):
    """Zero-order hold of samples ``x_src(t_src)`` at times ``t`` (NaN before the first)."""
    if len(t_src) == 0:
        return np.full(len(t), np.nan)
    idx = np.searchsorted(t_src, t, side='right') - 1
    out = np.asarray(x_src, dtype=float)[np.clip(idx, 0, None)]
    return np.where(idx >= 0, out, np.nan)


def unique_samples(js, use_stamps=True):
    """Indices of one message per sample, ordered by time, and the sample times.

    The drive re-sends a sample nobody answered, and nodes answer a re-sent sample again, so
    a topic may carry a stamp more than once (with the same values): the first message of
    each stamp is kept. Times are the header stamps in integer ns, or the log times in ns when
    ``use_stamps`` is false.

    :returns: ``(indices, times_ns)``, both sorted by time.
    """
    times = js['stamp_ns'] if use_stamps else np.round(js['log_time'] * 1e9).astype(np.int64)
    times_sorted, first = np.unique(times, return_index=True)
    return first, times_sorted


def load_run(path):
    """Read one bag into arrays aligned to the joint_states samples.

    Times are the header stamps (the sample instants: sim time from 0 in lockstep, the drive's
    clock in realtime), measured from the first sample; bags whose joint_states stamps are all
    zero fall back to log times. Repeated stamps are dropped (see :func:`unique_samples`).
    Every other topic is aligned to joint_states by stamp: the message stamped like the sample
    (the command answering it), else the newest earlier one (zero-order hold, e.g. an
    operator's speed_reference); ``run['missing'][topic]`` counts the samples without a
    message of their own stamp.

    :returns: dict with ``t`` [s from the first sample], ``omega_M``, ``omega_L`` [rad/s],
        ``theta_M``, ``theta_L`` [rad], ``T_M_applied``, ``T_L_applied`` [N·m] (joint_states
        effort: the torques applied in the period that ended at the sample), ``omega_ref``,
        ``T_M_ref`` (T_M'), ``T_M_cmd``, ``T_d_hat``, ``T_L_cmd``, the ``bag``, ``path``,
        ``name`` and ``params`` (flat, see :func:`bag_parameters`).
    """
    bag = read_bag(path)
    js = bag.joint_states('joint_states')
    if not js or len(js['stamp']) == 0:
        raise ValueError(f'{path}: no joint_states recorded')
    use_stamps = bool(np.any(js['stamp_ns'] != 0))
    keep, t_ns = unique_samples(js, use_stamps)
    run = {'bag': bag, 'path': bag.path, 'name': bag.name, 'params': bag_parameters(bag),
           't0': sample_time(int(t_ns[0])), 't': sample_time(t_ns - t_ns[0]),
           'time_base': 'stamp' if use_stamps else 'log_time', 'missing': {}}
    names = js['name'] or ['motor', 'load']
    i_m = names.index('motor') if 'motor' in names else 0
    i_l = names.index('load') if 'load' in names else 1
    for key, field, i in (('theta_M', 'position', i_m), ('theta_L', 'position', i_l),
                          ('omega_M', 'velocity', i_m), ('omega_L', 'velocity', i_l),
                          ('T_M_applied', 'effort', i_m), ('T_L_applied', 'effort', i_l)):
        arr = js[field][keep]
        run[key] = arr[:, i] if arr.shape[1] > i else np.full(len(t_ns), np.nan)
    for key, topic, field in (('omega_ref', 'speed_reference', 'velocity'),
                              ('T_M_ref', 'torque_reference', 'effort'),
                              ('T_M_cmd', 'motor_torque_command', 'effort'),
                              ('T_d_hat', 'disturbance_estimate', 'effort'),
                              ('T_L_cmd', 'load_torque_command', 'effort')):
        other = bag.joint_states(topic)
        if other and len(other['stamp']) and other[field].shape[1] > 0:
            idx, o_ns = unique_samples(other, use_stamps)
            run[key] = hold(o_ns, other[field][idx, 0], t_ns)
            run['missing'][topic] = int(np.count_nonzero(~np.isin(t_ns, o_ns)))
        else:
            run[key] = np.full(len(t_ns), np.nan)
    return run


def run_from_simulation(sim, experiment, name='simulation'):
    """The run dict of :func:`load_run` from ``core.simulation.simulate(experiment)``.

    The same arrays the lockstep graph publishes (joint_states effort = the torques applied in
    the period that ended at the sample, so the simulation's ``T_M_applied`` shifted by one);
    ``params`` as the nodes would store them.
    """
    def shifted(x):
        return np.concatenate([[0.0], np.asarray(x, dtype=float)[:-1]])

    params = flatten({'rig': experiment.rig.to_dict(), 'control': experiment.control.to_dict(),
                      'reference': experiment.reference.to_dict(),
                      'disturbance': experiment.disturbance.to_dict()})
    return {'bag': None, 'path': name, 'name': name, 'params': params, 't0': 0.0,
            't': np.asarray(sim.t, dtype=float), 'time_base': 'simulation', 'missing': {},
            'theta_M': sim.theta_M, 'theta_L': sim.theta_L, 'omega_M': sim.omega_M,
            'omega_L': sim.omega_L, 'T_M_applied': shifted(sim.T_M_applied),
            'T_L_applied': shifted(sim.T_L_applied), 'omega_ref': sim.omega_ref,
            'T_M_ref': sim.T_M_ref, 'T_M_cmd': sim.T_M, 'T_d_hat': sim.T_d_hat,
            'T_L_cmd': sim.T_L}


def bag_parameters(bag):
    """All parameters stored in a bag, flat ``{name: value}``; the first node (sorted) wins."""
    params = {}
    for node in sorted(bag.params):
        for name, value in bag.params[node].items():
            params.setdefault(name, value)
    return params


def _param(params, *names, default=math.nan):
    for name in names:
        value = params.get(name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    return default


def rig_parameters(params):
    """Rig and control parameters from a flat parameter dict (NaN where absent).

    ``T_q`` left 'auto' is derived as the nodes derive it (``core.design``) when the stored
    rig and control parameters allow it.
    """
    if not isinstance(params, dict):   # a Bag
        params = bag_parameters(params)
    p = {
        'J_M0': _param(params, 'rig.J_M0'), 'J_L': _param(params, 'rig.J_L'),
        'K_s': _param(params, 'rig.K_s'), 'T_M_max': _param(params, 'rig.T_M_max'),
        'T_s': _param(params, 'rig.T_s'), 'K': _param(params, 'control.K'),
        'T_q': _param(params, 'control.T_q'),
        'omega_q_ratio': _param(params, 'control.omega_q_ratio'),
    }
    if not math.isfinite(p['T_q']):
        p['T_q'] = _designed_T_q(params, p)
    return p


def _designed_T_q(params, p):
    try:
        from srrc_ros.core.config import ControlSettings
        from srrc_ros.core.rig import RigParams
        rig_fields = {k[4:]: v for k, v in params.items()
                      if k.startswith('rig.') and isinstance(v, (int, float))}
        control = {k[8:]: v for k, v in params.items() if k.startswith('control.')}
        settings = ControlSettings.from_dict(control)
        return float(settings.design(RigParams.from_dict(rig_fields)).T_q)
    except (ImportError, ValueError, TypeError, KeyError, AttributeError):
        if all(math.isfinite(p[k]) for k in ('omega_q_ratio', 'K_s', 'J_L')):
            return 1.0 / (p['omega_q_ratio'] * math.sqrt(p['K_s'] / p['J_L']))
        return math.nan


def _finite(x):
    x = np.asarray(x, dtype=float)
    return x.size > 0 and bool(np.all(np.isfinite(x)))


def is_msequence(x, params=None, prefix='reference'):
    """Whether a signal looks like an M-sequence (two levels, many switches) or says it is."""
    if params is not None:
        if not isinstance(params, dict):   # a Bag
            params = bag_parameters(params)
        for name in (f'{prefix}.type', 'excitation.type'):
            if str(params.get(name, '')).lower() in ('msequence', 'm-sequence', 'mls', 'prbs'):
                return True
    x = np.asarray(x, dtype=float)
    if not _finite(x):
        return False
    span = np.ptp(x)
    levels, switches = metrics.count_levels(x, tol=1e-9 * max(span, 1.0))
    return span > 0 and levels <= 4 and switches >= MSEQUENCE_MIN_SWITCHES


def analytic_fr(f_hz, p):
    """Analytic eq. 10 ``ω_L / T_M'`` at ``f_hz`` from stored parameters, or None."""
    try:
        from srrc_ros.core.design import speed_response
    except ImportError:
        return None
    needed = ('J_M0', 'J_L', 'K_s', 'K', 'T_q')
    if not all(math.isfinite(p[k]) for k in needed):
        return None
    _, g_l = speed_response(2 * np.pi * np.asarray(f_hz), p['J_M0'], p['J_L'], p['K_s'],
                            p['K'], p['T_q'])
    return g_l


def find_events(t, x, before=0.0, rel_jump=0.05, min_separation_s=0.05):
    """Steps of a piecewise-constant excitation, including one at the first sample.

    The value before the run is ``before`` (the rig starts at rest: the initial speed for the
    reference, no load torque), so a profile that starts at t = 0 is a step at ``t[0]``.
    A jump counts when it is at least ``rel_jump`` of the signal's span.

    :returns: list of ``(t_step, x_before, x_after)``.
    """
    x = np.nan_to_num(np.asarray(x, dtype=float))
    span = np.ptp(np.concatenate([[before], x])) if x.size else 0.0
    min_jump = max(1e-6, rel_jump * span)
    steps = []
    if x.size and abs(x[0] - before) >= min_jump:
        steps.append((float(t[0]), float(before), float(x[0])))
    for step in metrics.find_steps(t, x, min_jump, 0.0):
        if steps and step[0] - steps[-1][0] < min_separation_s:
            continue
        steps.append(step)
    return steps


def analyze_run(run, hf_cutoff_hz=100.0, band=0.02):
    """Compute the metrics of one run (:func:`load_run` or :func:`run_from_simulation`).

    Events are the reference steps (in ``omega_ref``) and the load steps (in the load torque
    command); each step's settling / recovery window ends at the next event (or the end of
    the run). T_M is the motor torque command (after the limiter; the joint_states effort,
    which lags it by one period, when no command was recorded).

    :returns: a JSON-able dict.
    """
    t = np.asarray(run['t'], dtype=float)
    params = run.get('params') or {}
    p = rig_parameters(params)
    out = {'bag': run.get('path'), 'duration_s': float(t[-1]), 'samples': int(t.size),
           'sample_period_s': metrics.sample_period(t), 'params': p,
           'time_base': run.get('time_base'), 'missing': dict(run.get('missing', {})),
           'reference_steps': [], 'load_steps': []}
    shaft = p['K_s'] * (run['theta_M'] - run['theta_L']) if math.isfinite(p['K_s']) else None
    t_m = run['T_M_cmd'] if _finite(run['T_M_cmd']) else run['T_M_applied']
    t_l = run['T_L_cmd'] if _finite(run['T_L_cmd']) else run['T_L_applied']
    ref_mseq = is_msequence(run['omega_ref'], params, 'reference')
    load_mseq = is_msequence(t_l, params, 'disturbance')
    rest = float(run['omega_L'][0]) if np.isfinite(run['omega_L'][0]) else 0.0
    ref_steps = [] if ref_mseq or not np.any(np.isfinite(run['omega_ref'])) else find_events(
        t, run['omega_ref'], before=rest)
    load_steps = [] if load_mseq or not np.any(np.isfinite(t_l)) else find_events(
        t, t_l, before=0.0)
    events = sorted({s[0] for s in ref_steps} | {s[0] for s in load_steps})

    def next_event(after):
        later = [e for e in events if e > after]
        return later[0] if later else float(t[-1])

    def baseline(y, t_step, default):
        before = (t < t_step) & (t >= t_step - 0.05)
        return float(np.mean(y[before])) if np.any(before) else default

    for t_step, r0, r1 in ref_steps:
        end = next_event(t_step)
        entry = {'t_step_s': t_step, 't_end_s': end, 'from': r0, 'to': r1}
        for key in ('omega_L', 'omega_M'):
            y = run[key]
            y0 = baseline(y, t_step, float(y[0]) if t_step <= t[0] else r0)
            entry[key] = metrics.step_metrics(t, y, y0, r1, t_step, band, t_end=end)
        settle = entry['omega_L']['settling_time_s']
        t_settled = t_step + (settle if math.isfinite(settle) else 0.5 * (end - t_step))
        window = max(0.0, end - t_settled)
        entry['residual_vibration_omega_L'] = metrics.residual_vibration(
            t, run['omega_L'], t_settled, window)
        entry['residual_vibration_shaft_torque'] = (metrics.residual_vibration(
            t, shaft, t_settled, window) if shaft is not None else math.nan)
        out['reference_steps'].append(entry)
    for t_step, d0, d1 in load_steps:
        end = next_event(t_step)
        entry = {'t_step_s': t_step, 't_end_s': end, 'from': d0, 'to': d1}
        entry['omega_L'] = metrics.disturbance_dip(t, run['omega_L'], t_step, t_end=end)
        rec = entry['omega_L']['recovery_time_s']
        t_settled = t_step + (rec if math.isfinite(rec) else 0.5 * (end - t_step))
        entry['residual_vibration_omega_L'] = metrics.residual_vibration(
            t, run['omega_L'], t_settled, max(0.0, end - t_settled))
        out['load_steps'].append(entry)
    fs = 1.0 / out['sample_period_s']
    out['T_M_hf_rms'] = (metrics.high_frequency_rms(t, t_m, min(hf_cutoff_hz, 0.45 * fs))
                         if _finite(t_m) and t.size > 30 else math.nan)
    out['T_M_hf_cutoff_hz'] = min(hf_cutoff_hz, 0.45 * fs)
    out['time_in_saturation_s'] = (metrics.time_in_saturation(t, t_m, p['T_M_max'])
                                   if _finite(t_m) else math.nan)
    out['frequency_responses'] = {}
    for key, x, enabled in (('omega_L/omega_ref', run['omega_ref'], ref_mseq),
                            ('omega_L/T_L', t_l, load_mseq),
                            ('omega_L/T_M_ref', run['T_M_ref'], ref_mseq or load_mseq)):
        if not enabled or not _finite(x) or np.ptp(x) == 0:
            continue
        f, h, coh = metrics.frequency_response(t, x, run['omega_L'],
                                               nperseg=min(t.size, 2048))
        fr = {'f_hz': f.tolist(), 'mag': np.abs(h).tolist(),
              'phase_rad': np.angle(h).tolist(), 'coherence': coh.tolist()}
        if key == 'omega_L/T_M_ref':
            g = analytic_fr(f[1:], p)
            if g is not None:
                fr['analytic_eq10_mag'] = [math.nan] + np.abs(g).tolist()
        out['frequency_responses'][key] = fr
    return out


def analyze_bag(path, **kwargs):
    """Read a bag and return its metrics dict (see :func:`analyze_run`)."""
    run = load_run(path)
    result = analyze_run(run, **kwargs)
    result['_run'] = run
    return result


def summary_row(name, result):
    """Flatten a run's headline metrics into one table row (dict)."""
    row = {'run': name}
    if result['reference_steps']:
        s = result['reference_steps'][0]
        row.update({'rise [s]': s['omega_L']['rise_time_s'],
                    'overshoot [%]': s['omega_L']['overshoot_pct'],
                    'settling [s]': s['omega_L']['settling_time_s'],
                    'ss error [rad/s]': s['omega_L']['steady_state_error'],
                    'resid ω_L [rad/s]': s['residual_vibration_omega_L'],
                    'resid T_s [Nm]': s['residual_vibration_shaft_torque']})
    if result['load_steps']:
        s = result['load_steps'][0]
        row.update({'dip [rad/s]': s['omega_L']['dip'],
                    'recovery [s]': s['omega_L']['recovery_time_s']})
    row.update({'T_M HF rms [Nm]': result['T_M_hf_rms'],
                'saturated [s]': result['time_in_saturation_s']})
    return row


def markdown_table(results):
    """Return the runs side by side as a Markdown table."""
    rows = [summary_row(name, r) for name, r in results.items()]
    columns = []
    for row in rows:
        columns += [c for c in row if c not in columns]

    def cell(v):
        if isinstance(v, float):
            return 'nan' if math.isnan(v) else f'{v:.4g}'
        return '' if v is None else str(v)

    lines = ['| ' + ' | '.join(columns) + ' |', '|' + '---|' * len(columns)]
    for row in rows:
        lines.append('| ' + ' | '.join(cell(row.get(c)) for c in columns) + ' |')
    return '\n'.join(lines)


def plot_runs(results, out_dir):
    """Write Fig. 7/9-style plots of all runs into ``out_dir``; returns the file paths.

    ``time.png``: stacked ω_L, ω_M, T_M over time, one line per run; ``bode.png`` (when any run
    has a frequency response): magnitude in dB with eq. 10 dashed.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 8))
    for name, r in results.items():
        run = r['_run']
        axes[0].plot(run['t'], run['omega_L'], label=name)
        axes[1].plot(run['t'], run['omega_M'], label=name)
        t_m = run['T_M_applied'] if _finite(run['T_M_applied']) else run['T_M_cmd']
        axes[2].plot(run['t'], t_m, label=name)
    if results:
        first = next(iter(results.values()))['_run']
        if _finite(first['omega_ref']):
            axes[0].plot(first['t'], first['omega_ref'], 'k:', lw=0.8, label='ω_ref')
    for ax, label in zip(axes, ('ω_L [rad/s]', 'ω_M [rad/s]', 'T_M [N·m]')):
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize='small')
    axes[2].set_xlabel('t [s]')
    fig.tight_layout()
    paths.append(os.path.join(out_dir, 'time.png'))
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    if any(r['frequency_responses'] for r in results.values()):
        fig, ax = plt.subplots(figsize=(8, 5))
        for name, r in results.items():
            for key, fr in r['frequency_responses'].items():
                f = np.asarray(fr['f_hz'])[1:]
                ax.semilogx(f, 20 * np.log10(np.asarray(fr['mag'])[1:]), label=f'{name} {key}')
                if 'analytic_eq10_mag' in fr:
                    ax.semilogx(f, 20 * np.log10(np.asarray(fr['analytic_eq10_mag'])[1:]),
                                '--', label=f'{name} eq. 10')
        ax.set_xlabel('f [Hz]')
        ax.set_ylabel('|G| [dB]')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize='small')
        fig.tight_layout()
        paths.append(os.path.join(out_dir, 'bode.png'))
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    return paths


def _jsonable(value):
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items() if not k.startswith('_')}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    return value


def main(argv=None):
    """Entry point of ``srrc-analyze``."""
    parser = argparse.ArgumentParser(prog='srrc-analyze', description=__doc__.split('\n')[0])
    parser.add_argument('bags', nargs='+', help='bag directories or .mcap files')
    parser.add_argument('--json', action='store_true', help='print metrics as JSON')
    parser.add_argument('--plots', metavar='DIR', help='write plots into DIR')
    parser.add_argument('--hf-cutoff', type=float, default=100.0,
                        help='cutoff of the T_M high-frequency RMS, Hz')
    args = parser.parse_args(argv)
    results = {}
    for path in args.bags:
        name = os.path.basename(os.path.normpath(path))
        while name in results:
            name += "'"
        results[name] = analyze_bag(path, hf_cutoff_hz=args.hf_cutoff)
    if args.json:
        print(json.dumps(_jsonable(results), indent=1))
    else:
        print(markdown_table(results))
    if args.plots:
        for path in plot_runs(results, args.plots):
            print(f'wrote {path}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(main())
