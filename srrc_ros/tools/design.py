"""
srrc-design: the paper's design procedure (III.E) for the rig in a parameter file.

``srrc-design --params FILE [--K K] [--json] [--plot DIR]`` reads the ``rig`` and ``control``
sections of a ROS 2 parameter file (srrc_ros.core.config.load_experiment), runs
srrc_ros.core.design.design (``--K`` overrides ``control.K``) and prints a table, or one JSON
object (SI units: rad/s, s, N m) with ``--json``. ``--plot DIR`` writes ``fig5_peak_vs_K.png``,
``fig6_omega_q_vs_K.png`` and ``bode_omega_L_T_M_ref.png``. An invalid file exits with status
2 and one line naming the bad value.
"""

import argparse
import dataclasses
import json
import math
import os
import sys

import numpy as np

from srrc_ros.core.config import load_experiment
from srrc_ros.core.design import (
    anti_resonance,
    fixed_point_peak,
    optimal_observer_time_constant,
    speed_response,
)
from srrc_ros.core.rig import ConfigError

# Design field -> JSON key (the keys srrc-design promises; the rest keep their field names).
JSON_KEYS = {'T_q': 'Tq', 'K_p': 'Kp', 'K_i': 'Ki'}
# Inertia ratios drawn in Fig. 5 and Fig. 6.
FIGURE_R0 = (0.2, 0.5, 1.0, 2.0, 5.0)
FIGURE_K = np.linspace(1.05, 20.0, 400)

# (label, JSON key, unit) rows of the text table.
TABLE_ROWS = (
    ('anti-resonance omega_a', 'omega_a', 'rad/s'),
    ('resonance omega_r0', 'omega_r0', 'rad/s'),
    ('inertia ratio R0', 'R0', ''),
    ('resonance ratio H0', 'H0', ''),
    ('resonance ratio gain K', 'K', ''),
    ('target inertia ratio R = K R0', 'R', ''),
    ('virtual resonance omega_r', 'omega_r', 'rad/s'),
    ('DC gain factor alpha', 'alpha', ''),
    ('observer time constant T_q', 'Tq', 's'),
    ('observer speed omega_q = 1/T_q', 'omega_q', 'rad/s'),
    ('omega_q / omega_a', 'omega_q_over_omega_a', ''),
    ('fixed point omega_0 (eq. 13)', 'omega_0', 'rad/s'),
    ("|omega_L/T_M'| at omega_0 (eq. 14)", 'peak_at_omega_0', 'rad/s/(N m)'),
    ('Umida/Iwata T_q (eq. 16)', 'Tq_umida', 's'),
    ('speed response time T_omega', 'T_omega', 's'),
    ('proportional gain K_p (eq. 17)', 'Kp', 'N m s/rad'),
    ('integral gain K_i (eq. 18)', 'Ki', 'N m/rad'),
    ('2-DOF weight b', 'b', ''),
)


def design_summary(design):
    """Return the JSON object of a Design: SI units, keys as in ``srrc-design --json``."""
    summary = {JSON_KEYS.get(k, k): v for k, v in design.to_dict().items()}
    summary['omega_q_over_omega_a'] = design.omega_q / design.omega_a
    return summary


def json_safe(summary):
    """Replace non-finite numbers (the eq. 14 peak is inf at K = 1) by None for strict JSON."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in summary.items()}


def format_table(summary, path):
    """Return the readable text table of a design summary."""
    lines = [f'slow resonance ratio control design for {path}']
    width = max(len(label) for label, _, _ in TABLE_ROWS)
    for label, key, unit in TABLE_ROWS:
        lines.append(f'  {label:<{width}}  {summary[key]:>12.6g} {unit}'.rstrip())
    return '\n'.join(lines)


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _normalized(R0):
    """omega_a of the paper's normalized plant with inertia ratio R0 (J_M0 + J_L = 1, K_s = 1)."""
    J_L = R0 / (1.0 + R0)
    return anti_resonance(J_L, 1.0)


def plot_fig5(path):
    """
    Write the paper's Fig. 5: |omega_L/T_M'| at omega_0 (eq. 14) vs K for several R0.

    Normalized units (J_M0 + J_L = 1, K_s = 1), logarithmic axes; the T_q of eq. 15 puts the
    peak at omega_0, so this is the height of the resonance peak of the design.
    """
    return plot_versus_K(
        path, lambda R0: [fixed_point_peak(_normalized(R0), K * R0, R0) for K in FIGURE_K],
        "|omega_L/T_M'(j omega_0)|  (normalized, eq. 14)",
        'Fig. 5: peak amplitude at omega_0 vs K', log_y=True)


def plot_fig6(path):
    """Write the paper's Fig. 6: optimal observer speed omega_q/omega_a (eq. 15) vs K."""
    return plot_versus_K(
        path, lambda R0: [1.0 / optimal_observer_time_constant(1.0, K * R0, R0)
                          for K in FIGURE_K],
        'omega_q / omega_a  (eq. 15)',
        'Fig. 6: optimal estimation speed of the disturbance observer', log_y=False)


def plot_versus_K(path, curve, ylabel, title, log_y):
    """One curve ``curve(R0)`` over FIGURE_K per R0, with the paper's K = 5 ~ 10 band."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    for R0 in FIGURE_R0:
        (ax.loglog if log_y else ax.semilogx)(FIGURE_K, curve(R0), label=f'R0 = {R0:g}')
    ax.axvspan(5.0, 10.0, color='0.9', label='K = 5 ~ 10 (III.C)')
    ax.set_xlabel('K = R/R0')
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_bode(path, rig, design):
    """
    Write |omega_L/T_M'| (eq. 10) of the design against Q = 1 (T_q = 0) and Q = 0 (T_q = inf).

    Physical units (dB re 1 rad/s per N m) for the nominal ``rig``; omega_a, omega_r0 and
    omega_0 are marked.
    """
    plt = _pyplot()
    omega = np.logspace(math.log10(design.omega_a / 20.0), math.log10(design.omega_a * 20.0),
                        2000)
    fig, ax = plt.subplots(figsize=(8, 5))
    for T_q, label, style in ((design.T_q, f'T_q = {design.T_q * 1e3:.3g} ms (design)', '-'),
                              (0.0, 'Q = 1 (T_q = 0, eq. 11)', '--'),
                              (math.inf, 'Q = 0 (T_q = inf, eq. 12)', ':')):
        _, G_L = speed_response(omega, rig.J_M0, rig.J_L, rig.K_s, design.K, T_q)
        ax.semilogx(omega, 20.0 * np.log10(np.abs(G_L)), style, label=label)
    for value, name, color in ((design.omega_a, 'omega_a', 'C3'),
                               (design.omega_r0, 'omega_r0', 'C4'),
                               (design.omega_0, 'omega_0', 'C5')):
        ax.axvline(value, color=color, lw=0.8, alpha=0.7, label=f'{name} = {value:.1f} rad/s')
    ax.plot([design.omega_0], [20.0 * math.log10(design.peak_at_omega_0)], 'ko',
            label='fixed point (eq. 14)')
    ax.set_xlabel('omega [rad/s]')
    ax.set_ylabel("|omega_L/T_M'| [dB re 1 rad/s/(N m)]")
    ax.set_title(f'eq. 10, K = {design.K:g}, R0 = {design.R0:.4g}')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize='small')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None):
    """Entry point of ``srrc-design``; returns the exit status."""
    parser = argparse.ArgumentParser(
        prog='srrc-design',
        description='Slow resonance ratio control design (Hori, Sawada, Chun, III.E).')
    parser.add_argument('--params', required=True, help='ROS 2 parameter file (rig, control)')
    parser.add_argument('--K', type=float, help='resonance ratio gain, overrides control.K')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--plot', metavar='DIR', help='write Fig. 5, Fig. 6 and Bode PNGs')
    args = parser.parse_args(argv)
    try:
        experiment = load_experiment(args.params)
        control = experiment.control
        if args.K is not None:
            control = dataclasses.replace(control, K=args.K)
        design = control.design(experiment.rig)
    except ConfigError as error:
        print('srrc-design: ' + ' '.join(str(error).split()), file=sys.stderr)  # one line
        return 2
    summary = design_summary(design)
    if args.json:
        print(json.dumps(json_safe(summary)))
    else:
        print(format_table(summary, args.params))
    if args.plot:
        os.makedirs(args.plot, exist_ok=True)
        paths = [plot_fig5(os.path.join(args.plot, 'fig5_peak_vs_K.png')),
                 plot_fig6(os.path.join(args.plot, 'fig6_omega_q_vs_K.png')),
                 plot_bode(os.path.join(args.plot, 'bode_omega_L_T_M_ref.png'),
                           experiment.rig, design)]
        if not args.json:
            print('wrote ' + ', '.join(paths))
    return 0


if __name__ == '__main__':
    sys.exit(main())
