"""srrc-identify: J_M0, J_L and K_s of a rig from a recorded excitation run.

``srrc-identify BAG [--json] [--out FILE] [--plot DIR]``

The bag is a run of config/identify.yaml layered after the rig's nominal file (a low-gain
speed loop at a working speed plus a periodic M-sequence torque added by the speed
controller, docs/architecture.md §10). Read: joint_states (speeds, applied torque),
motor_torque_command (the input of the fit) and the speed controller's stored
``excitation.*`` and ``rig.*`` parameters (period and start of the excitation, the nominal
rig). The identification itself is core.identification (period-averaged spectra and a fit of
the sampled two-inertia model with 95 % intervals). Prints the estimates against the nominal
rig, or with ``--json`` every number (J_M0, J_L, K_s, C_s, B_M, B_L, J_total, omega_a,
omega_r as ``{value, low, high}``, the sample delay, the speed model, residual and SNR).
``--out FILE`` writes a parameter file whose ``rig:`` section holds the identified values:
given after the nominal file as a later ``--params`` it overrides the rig. ``--plot DIR``
draws the measured FRF against the fitted model and the residuals. A bag that cannot give a
good fit exits 1 with one line saying why.
"""

import argparse
import json
import math
import os
from pathlib import Path
import sys
from typing import Optional

import numpy as np

from srrc_ros import graph
from srrc_ros.analysis.loading import load_run
from srrc_ros.analysis.plots import grid, pyplot, save
from srrc_ros.analysis.report import table
from srrc_ros.core.config import unflatten
from srrc_ros.core.design import anti_resonance, resonance
from srrc_ros.core.identification import (
    band_limit,
    check_rig,
    excitation_window,
    Identification,
    IdentificationError,
    identify,
)
from srrc_ros.core.profiles import Profile
from srrc_ros.core.rig import ConfigError, RigParams
from srrc_ros.tools.common import write_parameters

NAMES = ('J_M0', 'J_L', 'K_s', 'C_s', 'B_M', 'B_L', 'J_total', 'omega_a', 'omega_r')
UNITS = {'J_M0': 'kg m^2', 'J_L': 'kg m^2', 'K_s': 'N m/rad', 'C_s': 'N m s/rad',
         'B_M': 'N m s/rad', 'B_L': 'N m s/rad', 'J_total': 'kg m^2', 'omega_a': 'rad/s',
         'omega_r': 'rad/s'}


def section(params: dict, prefix: str) -> dict:
    """The nested values of the flat bag parameters under ``prefix`` ('rig', 'excitation')."""
    flat = {k[len(prefix) + 1:]: v for k, v in params.items() if k.startswith(prefix + '.')}
    return unflatten(flat)


def identify_run(run) -> tuple:
    """
    Identify the rig of a loaded Run (analysis.loading): ``(Identification, nominal rig)``.

    Raises IdentificationError with the reason for a bag that cannot give a good fit.
    """
    rig_values = section(run.params, 'rig')
    if not rig_values:
        raise IdentificationError(f'{run.path}: no rig.* parameters stored: not a bag '
                                  'recorded by srrc-rig')
    nominal = check_rig(rig_values)
    values = section(run.params, 'excitation')
    if not values:
        raise IdentificationError(
            f'{run.path}: no excitation.* parameters stored: record the run with '
            'config/identify.yaml layered after the nominal file')
    try:
        values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()}
        excitation = Profile.from_dict(values, 'excitation')
    except ConfigError as error:
        raise IdentificationError(f'{run.path}: {error}') from None
    period, first, end = excitation_window(excitation, nominal.T_s)
    T_M = np.asarray(run.T_M, dtype=float)[:end]
    if not np.any(np.isfinite(T_M)):
        raise IdentificationError(
            f'{run.path}: no {graph.MOTOR_TORQUE_COMMAND} recorded (the input of the fit)')
    omega_M = np.asarray(run.omega_M, dtype=float)[:end]
    if not np.any(np.isfinite(omega_M)):
        raise IdentificationError(f'{run.path}: no motor speed in {graph.JOINT_STATES}')
    outputs = {'omega_M': omega_M}
    omega_L = np.asarray(run.omega_L, dtype=float)[:end]
    if np.all(np.isfinite(omega_L[first:])):
        outputs['omega_L'] = omega_L
    samples = np.asarray(run.t)
    if samples.size > 1 and abs(float(np.median(np.diff(samples))) - nominal.T_s) > (
            1e-3 * nominal.T_s):
        raise IdentificationError(
            f'{run.path}: samples are {float(np.median(np.diff(samples))):g} s apart, not '
            f'rig.T_s = {nominal.T_s:g} s')
    result = identify(T_M, outputs, nominal.T_s, period, first, nominal,
                      T_M_applied=np.asarray(run.T_M_applied, dtype=float)[:end],
                      f_max=band_limit(excitation))
    return result, nominal


def nominal_values(nominal: RigParams) -> dict:
    """The nominal rig's values of :data:`NAMES`."""
    values = {name: getattr(nominal, name) for name in ('J_M0', 'J_L', 'K_s', 'C_s', 'B_M',
                                                         'B_L')}
    values.update(J_total=nominal.J_M0 + nominal.J_L,
                  omega_a=anti_resonance(nominal.J_L, nominal.K_s),
                  omega_r=resonance(nominal.J_M0, nominal.J_L, nominal.K_s))
    return values


def estimates_table(result: Identification, nominal: RigParams) -> str:
    """Markdown table: estimate, 95 % interval, nominal and the difference."""
    rows = []
    for name, reference in nominal_values(nominal).items():
        estimate = getattr(result, name)
        change = (f'{100 * (estimate.value / reference - 1):+.2f} %' if reference
                  else '–')
        rows.append([f'{name} [{UNITS[name]}]', f'{estimate.value:.5g}',
                     f'[{estimate.low:.5g}, {estimate.high:.5g}]', f'{reference:.5g}', change])
    return table(['quantity', 'identified', '95 % interval', 'nominal', 'change'], rows)


def summary(result: Identification) -> str:
    """One line: sample delay, speed model, fit quality."""
    spectra = result.spectra
    return (f'sample delay {result.delay_samples}, speed model {result.speed_model}, '
            f'{spectra.f.size} harmonics {spectra.f[0]:.3g}-{spectra.f[-1]:.3g} Hz over '
            f'{spectra.periods} periods, residual {100 * result.residual:.3g} %, '
            f'response/noise {result.snr:.3g}')


def identified_document(result: Identification, source: str) -> tuple:
    """The ``--out`` parameter document and its header comment."""
    header = (f'# Rig identified by srrc-identify from {source} ({summary(result)}).\n'
              '# Layer it after the nominal file: srrc-rig --params NOMINAL --params THIS\n')
    return {'/**': {'ros__parameters': {'rig': result.rig_section()}}}, header


def plot_identification(result: Identification, path) -> str:
    """Measured FRF against the fitted model per speed, and the residuals; returns the path."""
    plt = pyplot()
    spectra = result.spectra
    channels = list(spectra.Y)
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    for index, name in enumerate(channels):
        measured = spectra.Y[name] / spectra.U
        model = result.model[name]
        color = f'C{index}'
        axes[0].loglog(spectra.f, np.abs(measured), '.', color=color, ms=3,
                       label=f'{name}/T_M measured')
        axes[0].loglog(spectra.f, np.abs(model), '-', color=color, lw=1,
                       label=f'{name}/T_M model')
        axes[1].semilogx(spectra.f, np.degrees(np.angle(measured)), '.', color=color, ms=3)
        axes[1].semilogx(spectra.f, np.degrees(np.angle(model)), '-', color=color, lw=1)
        axes[2].loglog(spectra.f, np.abs(measured - model) / np.abs(model), '.', color=color,
                       ms=3, label=name)
    axes[0].set_ylabel('|H| [rad/s per N m]')
    axes[0].set_title(f'identified: J_M0={result.J_M0.value:.4g}, J_L={result.J_L.value:.4g}, '
                      f'K_s={result.K_s.value:.4g}; delay {result.delay_samples}')
    axes[0].legend(fontsize=8)
    axes[1].set_ylabel('phase [deg]')
    axes[2].set_ylabel('|measured - model| / |model|')
    axes[2].set_xlabel('frequency [Hz]')
    axes[2].legend(fontsize=8)
    for ax in axes:
        grid(ax, 'both')
    return save(fig, path)


def parse_args(argv) -> argparse.Namespace:
    """Command-line interface."""
    parser = argparse.ArgumentParser(prog='srrc-identify', description=__doc__.split('\n')[0])
    parser.add_argument('bag', help='bag directory or .mcap file of an identification run')
    parser.add_argument('--json', action='store_true', help='print the estimates as JSON')
    parser.add_argument('--out', type=Path, metavar='FILE',
                        help='write the identified rig: section as a parameter file')
    parser.add_argument('--plot', type=Path, metavar='DIR',
                        help='draw the measured and fitted FRF and residuals into DIR')
    return parser.parse_args(argv)


def main(argv: Optional[list] = None) -> int:
    """Entry point of ``srrc-identify``."""
    args = parse_args(argv)
    try:
        if not os.path.exists(args.bag):
            raise IdentificationError(f'{args.bag}: no such bag')
        try:
            run = load_run(args.bag)
        except (ValueError, OSError, KeyError) as error:
            raise IdentificationError(f'{args.bag}: cannot read the bag: '
                                      f'{str(error).splitlines()[0]}') from None
        result, nominal = identify_run(run)
    except IdentificationError as error:
        print(f'srrc-identify: {error}', file=sys.stderr)
        return 1
    if args.json:
        values = result.to_dict()
        values['nominal'] = {k: float(v) for k, v in nominal_values(nominal).items()}
        print(json.dumps(_finite(values), indent=1, allow_nan=False))
    else:
        print(estimates_table(result, nominal))
        print(summary(result))
    if args.out:
        document, header = identified_document(result, args.bag)
        write_parameters(args.out, document, header)
        print(f'wrote {args.out}', file=sys.stderr)
    if args.plot:
        args.plot.mkdir(parents=True, exist_ok=True)
        print(f'wrote {plot_identification(result, args.plot / "identification.png")}',
              file=sys.stderr)
    return 0


def _finite(value):
    """``value`` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(item) for item in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


if __name__ == '__main__':
    sys.exit(main())
