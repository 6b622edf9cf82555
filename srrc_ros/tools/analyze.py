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
(sample instants; sim time in lockstep runs), falling back to log times when stamps are zero.
"""

import argparse
import json
import math
import os
import sys

import numpy as np

from srrc_ros.bag.reader import read_bag
from srrc_ros.core import metrics

TOPICS = ('joint_states', 'speed_reference', 'torque_reference', 'motor_torque_command',
          'disturbance_estimate', 'load_torque_command')
MSEQUENCE_MIN_SWITCHES = 20


def _times(js):
    stamp = js['stamp']
    if stamp.size and np.all(stamp > 0) and np.all(np.diff(stamp) >= 0):
        return stamp
    return js['log_time']


def hold(t_src, x_src, t):
    """Zero-order hold of samples ``x_src(t_src)`` at times ``t`` (NaN before the first)."""
    if len(t_src) == 0:
        return np.full(len(t), np.nan)
    idx = np.searchsorted(t_src, t, side='right') - 1
    out = np.asarray(x_src, dtype=float)[np.clip(idx, 0, None)]
    return np.where(idx >= 0, out, np.nan)


def load_run(path):
    """Read one bag into aligned arrays on the joint_states time base.

    :returns: dict with ``t`` [s from the first sample], ``omega_M``, ``omega_L`` [rad/s],
        ``theta_M``, ``theta_L`` [rad], ``T_M_applied``, ``T_L_applied`` [N·m] (joint_states
        effort), ``omega_ref``, ``T_M_ref`` (T_M'), ``T_M_cmd``, ``T_d_hat``, ``T_L_cmd``,
        the ``bag`` and ``params``.
    """
    bag = read_bag(path)
    js = bag.joint_states('joint_states')
    if not js or len(js['stamp']) == 0:
        raise ValueError(f'{path}: no joint_states recorded')
    t_abs = _times(js)
    run = {'bag': bag, 'name': bag.name, 't0': float(t_abs[0]), 't': t_abs - t_abs[0]}
    names = js['name'] or ['motor', 'load']
    i_m = names.index('motor') if 'motor' in names else 0
    i_l = names.index('load') if 'load' in names else 1
    for key, field, i in (('theta_M', 'position', i_m), ('theta_L', 'position', i_l),
                          ('omega_M', 'velocity', i_m), ('omega_L', 'velocity', i_l),
                          ('T_M_applied', 'effort', i_m), ('T_L_applied', 'effort', i_l)):
        arr = js[field]
        run[key] = arr[:, i] if arr.shape[1] > i else np.full(len(t_abs), np.nan)
    for key, topic, field in (('omega_ref', 'speed_reference', 'velocity'),
                              ('T_M_ref', 'torque_reference', 'effort'),
                              ('T_M_cmd', 'motor_torque_command', 'effort'),
                              ('T_d_hat', 'disturbance_estimate', 'effort'),
                              ('T_L_cmd', 'load_torque_command', 'effort')):
        other = bag.joint_states(topic)
        if other and len(other['stamp']) and other[field].shape[1] > 0:
            run[key] = hold(_times(other), other[field][:, 0], t_abs)
        else:
            run[key] = np.full(len(t_abs), np.nan)
    return run


def _param(bag, *names, default=math.nan):
    for name in names:
        value = bag.param(name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    return default


def rig_parameters(bag):
    """Rig and control parameters stored in the bag (NaN where absent)."""
    p = {
        'J_M0': _param(bag, 'rig.J_M0'), 'J_L': _param(bag, 'rig.J_L'),
        'K_s': _param(bag, 'rig.K_s'), 'T_M_max': _param(bag, 'rig.T_M_max'),
        'T_s': _param(bag, 'rig.T_s'), 'K': _param(bag, 'control.K'),
        'T_q': _param(bag, 'control.T_q'),
        'omega_q_ratio': _param(bag, 'control.omega_q_ratio'),
    }
    if not math.isfinite(p['T_q']) and math.isfinite(p['omega_q_ratio']):
        omega_a = math.sqrt(p['K_s'] / p['J_L'])
        p['T_q'] = 1.0 / (p['omega_q_ratio'] * omega_a)
    return p


def _finite(x):
    x = np.asarray(x, dtype=float)
    return x.size > 0 and bool(np.all(np.isfinite(x)))


def is_msequence(x, bag=None, prefix='reference'):
    """Whether a signal looks like an M-sequence (two levels, many switches) or says it is."""
    if bag is not None:
        for name in (f'{prefix}.type', 'excitation.type'):
            if str(bag.param(name, '')).lower() in ('msequence', 'm-sequence', 'mls', 'prbs'):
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


def analyze_run(run, hf_cutoff_hz=100.0, band=0.02):
    """Compute the metrics of one loaded run (see :func:`load_run`); returns a JSON-able dict."""
    bag = run['bag']
    t = run['t']
    p = rig_parameters(bag)
    out = {'bag': bag.path, 'duration_s': float(t[-1]), 'samples': int(t.size),
           'sample_period_s': metrics.sample_period(t), 'params': p,
           'reference_steps': [], 'load_steps': []}
    shaft = p['K_s'] * (run['theta_M'] - run['theta_L']) if math.isfinite(p['K_s']) else None
    t_m = run['T_M_applied'] if _finite(run['T_M_applied']) else run['T_M_cmd']
    events = []
    ref = np.nan_to_num(run['omega_ref'])
    t_l = np.nan_to_num(run['T_L_cmd'] if _finite(run['T_L_cmd']) else run['T_L_applied'])
    ref_mseq = is_msequence(run['omega_ref'], bag, 'reference')
    load_mseq = is_msequence(run['T_L_cmd'], bag, 'disturbance')
    ref_steps = [] if ref_mseq else metrics.find_steps(
        t, ref, max(1e-6, 0.05 * np.ptp(ref)), 0.05)
    load_steps = [] if load_mseq else metrics.find_steps(
        t, t_l, max(1e-6, 0.05 * np.ptp(t_l)), 0.05)
    events = sorted([s[0] for s in ref_steps] + [s[0] for s in load_steps] + [t[-1]])

    def next_event(after):
        return min(e for e in events if e > after) if any(e > after for e in events) else t[-1]

    for t_step, r0, r1 in ref_steps:
        end = next_event(t_step)
        entry = {'t_step_s': t_step, 'from': r0, 'to': r1}
        for key in ('omega_L', 'omega_M'):
            y = run[key]
            y0 = float(np.mean(y[(t < t_step) & (t >= t_step - 0.05)])) if np.any(
                t < t_step) else r0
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
        entry = {'t_step_s': t_step, 'from': d0, 'to': d1}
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
                            ('omega_L/T_L', run['T_L_cmd'], load_mseq),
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
