"""srrc-tune: identify a rig, design slow resonance ratio control for it, verify the design.

``srrc-tune --params NOMINAL [--params MORE...] [--bag-dir DIR]``

One command for the whole workflow (docs/architecture.md §10), through the suite's own nodes
and bags, so it runs the same on the sim backend and on odrive_can (e.g. the emulator of
config/odrive_virtual.yaml):

1. identification run: srrc-rig with NOMINAL + config/identify.yaml -> ``DIR/identify``;
2. identification (srrc-identify's core.identification) -> ``DIR/identified.yaml``;
3. design by the procedure III.E for the identified rig (core.identification.tuned_design:
   K from step (4) with the smallest allowed T_q = ``--min-tq-samples`` x T_s, T_q by
   eq. 15, the PI by eq. 17, 18) -> ``DIR/tuned.yaml``;
4. verification run: srrc-rig with NOMINAL + identified.yaml + tuned.yaml + verify.yaml
   (a speed step at 0, a load step from 0.5 s to 0.85 s, then an M-sequence on T_M' for the FRF) ->
   ``DIR/verify``;
5. ``DIR/report.md`` (+ ``DIR/tune.png``): identified against nominal, the predicted FRF
   omega_M/T_M', omega_L/T_M' (eq. 9, 10, and the sampled loop with the identified delay)
   against the measured one, and the step metrics.

On a simulated rig (backend sim or odrive_can_emulated) the true plant is the ``rig``
section times ``plant_error``; since the verification run's ``rig`` is the identified one,
verify.yaml rescales ``plant_error`` so the simulated plant stays the one that was
identified. Errors are one line on stderr with exit 1; no process is left running.
"""

import argparse
import math
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Optional

import numpy as np

from srrc_ros.analysis.loading import load_run
from srrc_ros.analysis.plots import grid, pyplot, save
from srrc_ros.analysis.report import table
from srrc_ros.core.config import node_parameters, read_parameter_files
from srrc_ros.core.design import speed_response
from srrc_ros.core.frequency import sampled_loop_response
from srrc_ros.core.identification import (
    excitation_window,
    IdentificationError,
    load_response_peak,
    periodic_spectra,
    tuned_design,
    verification_metrics,
)
from srrc_ros.core.profiles import Profile
from srrc_ros.core.rig import ConfigError, RigParams
from srrc_ros.tools.common import config_path, confine_dds, write_parameters
from srrc_ros.tools.identify import estimates_table, identified_document, identify_run, summary

SIMULATED_BACKENDS = ('sim', 'odrive_can_emulated')  # backends whose plant has plant_error
LOAD_STEP_AT = 0.5  # [s] load step of the verification run
LOAD_OFF_AT = 0.85  # [s] the load torque is removed again before the FRF excitation
RIG_STOP_S = 20.0  # [s] srrc-rig's own stop (5 s per node by default) before SIGKILL
FRF_AT = 1.0  # [s] start of the verification run's M-sequence on T_M'
FRF_EXCITATION = {'type': 'msequence', 'start': FRF_AT, 'amplitude': 0.6, 'bits': 7,
                  'bit_period': 0.004}


class TuneError(RuntimeError):
    """A failed step of the workflow; the message is the one line printed."""


def parse_args(argv) -> argparse.Namespace:
    """Command-line interface."""
    parser = argparse.ArgumentParser(prog='srrc-tune', description=__doc__.split('\n')[0])
    parser.add_argument('--params', required=True, type=Path, action='append',
                        help='nominal ROS 2 parameter file(s) of the rig; repeat to layer')
    parser.add_argument('--bag-dir', type=Path, default=Path('tune'),
                        help='new directory for the bags, parameter files and report (tune)')
    parser.add_argument('--identify-params', type=Path, default=None,
                        help='the identification overlay (default config/identify.yaml)')
    parser.add_argument('--min-tq-samples', type=float, default=4.0,
                        help='smallest allowed observer time constant T_q in samples '
                             '(default 4)')
    parser.add_argument('--step', type=float, default=10.0,
                        help='verification speed step [rad/s] (default 10)')
    parser.add_argument('--load-step', type=float, default=2.0,
                        help='verification load torque step [N m] (default 2)')
    parser.add_argument('--single-process', action='store_true',
                        help="srrc-rig's --single-process: the control nodes in one process "
                             '(faster start)')
    parser.add_argument('--frf-periods', type=int, default=4,
                        help='M-sequence periods averaged in the verification FRF (default 4)')
    return parser.parse_args(argv)


def progress(phase: int, text: str) -> None:
    """One progress line per phase."""
    print(f'[{phase}/5] {text}', flush=True)


def run_rig(params: list, bag: Path, single_process: bool = False) -> float:
    """
    srrc-rig (lockstep, quiet) on ``params`` recording ``bag``; returns the seconds taken.

    Interrupted (SIGINT, SIGTERM), srrc-rig gets SIGINT and stops its nodes itself; SIGKILL
    only if it has not exited after its own stop timeout.
    """
    started = time.monotonic()
    command = [sys.executable, '-m', 'srrc_ros.tools.rig', '--quiet', '--bag', str(bag)]
    command += ['--single-process'] if single_process else []
    for path in params:
        command += ['--params', str(path)]
    process = subprocess.Popen(command, env=confine_dds(), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    try:
        output, _ = process.communicate()
    except BaseException:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=RIG_STOP_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        raise
    if process.returncode != 0:
        lines = [line for line in output.splitlines() if line.strip()]
        last = next((line for line in reversed(lines) if 'srrc-rig' in line),
                    lines[-1] if lines else 'no output')
        raise TuneError(f'srrc-rig failed (exit {process.returncode}) for {bag}: {last}')
    return time.monotonic() - started


def interrupted(signum, frame) -> None:
    """SIGTERM handler: unwind like SIGINT, so the running srrc-rig is stopped."""
    raise KeyboardInterrupt


def check_nominal(paths: list) -> tuple:
    """``(sections, drive parameters, nominal RigParams)`` of the nominal files."""
    try:
        sections = read_parameter_files(paths)
        drive = node_parameters(sections, 'drive')
        if 'rig' not in drive:
            raise ConfigError(f"{', '.join(map(str, paths))}: no rig section under /**")
        return sections, drive, RigParams.from_dict(drive['rig'])
    except ConfigError as error:
        raise TuneError(str(error)) from None


def keep_true_plant(drive: dict, nominal: RigParams, identified: dict) -> dict:
    """
    The drive and rig overrides that keep a simulated true plant when ``rig`` is replaced.

    The sim and odrive_can_emulated backends simulate ``rig x plant_error``; with the
    ``identified`` rig section in force, ``plant_error`` must become true / identified. A
    value whose true plant has none (a damping) is set back to the nominal one. Returns a
    ``{'drive': {...}, 'rig': {...}}`` pair of overrides (empty for real hardware).
    """
    backend = drive.get('backend', 'sim')
    if backend not in SIMULATED_BACKENDS:
        return {'drive': {}, 'rig': {}}
    errors = dict(drive.get(backend, {}).get('plant_error', {}))
    rig_back = {}
    for name, value in identified.items():
        true = getattr(nominal, name) * float(errors.get(name, 1.0))
        if true > 0.0 and value > 0.0:
            errors[name] = true / value
        else:
            rig_back[name] = getattr(nominal, name)
    return {'drive': {backend: {'plant_error': errors}}, 'rig': rig_back}


def tuned_document(design, T_q_min: float) -> tuple:
    """The tuned.yaml document (control section) and its header."""
    control = {'type': 'rrc', 'K': float(design.K), 'T_q': float(design.T_q),
               'omega_q_ratio': 'auto', 'K_p': float(design.K_p), 'K_i': float(design.K_i),
               'T_omega': float(design.T_omega), 'b': float(design.b)}
    header = (f'# Slow resonance ratio control designed by srrc-tune for the identified rig '
              f'(III.E: K by step (4) with T_q >= {T_q_min:g} s, T_q by eq. 15, PI by '
              'eq. 17, 18).\n')
    return {'/**': {'ros__parameters': {'control': control}}}, header


def verify_document(args, duration: float, plant: dict) -> dict:
    """verify.yaml: step, load step and the FRF excitation; the kept simulated plant."""
    drive = {'duration': duration, **plant['drive']}
    document = {
        '/**/drive': {'ros__parameters': drive},
        '/**/speed_controller': {'ros__parameters': {
            'reference': {'type': 'step', 'start': 0.0, 'amplitude': args.step},
            'excitation': dict(FRF_EXCITATION)}},
        '/**/disturbance_injector': {'ros__parameters': {
            'disturbance': {'type': 'piecewise', 'times': [LOAD_STEP_AT, LOAD_OFF_AT],
                            'values': [args.load_step, 0.0]}}},
    }
    if plant['rig']:
        document['/**'] = {'ros__parameters': {'rig': plant['rig']}}
    return document


def measured_frf(run, rig: RigParams) -> tuple:
    """``(f [Hz], {channel: omega/T_M'})`` of the verification run's periodic part."""
    excitation = Profile.from_dict(FRF_EXCITATION, 'excitation')
    period, first, _ = excitation_window(excitation, rig.T_s)
    spectra = periodic_spectra(run.T_M_ref, {'omega_M': run.omega_M, 'omega_L': run.omega_L},
                               rig.T_s, period, first, f_max=0.2 / rig.T_s)
    return spectra.f, {name: Y / spectra.U for name, Y in spectra.Y.items()}


def predicted_frf(f, rig: RigParams, design, delay: int) -> dict:
    """Eq. 9, 10 (continuous) and the sampled loop (identified delay) at ``f`` [Hz]."""
    omega = 2.0 * math.pi * np.asarray(f)
    G_M, G_L = speed_response(omega, rig.J_M0, rig.J_L, rig.K_s, design.K, design.T_q)
    sampled = sampled_loop_response(omega, rig, rig, design, delay_samples=min(delay, 1))
    return {'eq9': G_M, 'eq10': G_L, 'sampled_M': sampled['omega_M/T_M_ref'],
            'sampled_L': sampled['omega_L/T_M_ref']}


def frf_rows(f, measured: dict, predicted: dict, omega_a: float) -> list:
    """Rows of the FRF table: the harmonics nearest 0.25 .. 3 omega_a (magnitudes)."""
    picks = sorted({int(np.argmin(np.abs(f - ratio * omega_a / (2.0 * math.pi))))
                    for ratio in (0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0)})
    rows = []
    for i in picks:
        rows.append([f'{f[i]:.3g}', f'{abs(measured["omega_M"][i]):.4g}',
                     f'{abs(predicted["eq9"][i]):.4g}', f'{abs(predicted["sampled_M"][i]):.4g}',
                     f'{abs(measured["omega_L"][i]):.4g}', f'{abs(predicted["eq10"][i]):.4g}',
                     f'{abs(predicted["sampled_L"][i]):.4g}'])
    return rows


def plot_tune(path, f, measured, predicted, run, args) -> str:
    """FRF measured vs eq. 9, 10 and the sampled loop; the verification step response."""
    plt = pyplot()
    fig, (frf, step) = plt.subplots(2, 1, figsize=(8, 8))
    for name, eq, sampled, color in (('omega_M', 'eq9', 'sampled_M', 'C0'),
                                     ('omega_L', 'eq10', 'sampled_L', 'C1')):
        frf.loglog(f, np.abs(measured[name]), '.', ms=3, color=color,
                   label=f"{name}/T_M' measured")
        frf.loglog(f, np.abs(predicted[eq]), '-', lw=1, color=color,
                   label=f'{eq} (continuous)')
        frf.loglog(f, np.abs(predicted[sampled]), '--', lw=1, color=color,
                   label='sampled loop, identified delay')
    frf.set_xlabel('frequency [Hz]')
    frf.set_ylabel('|H| [rad/s per N m]')
    frf.legend(fontsize=7)
    grid(frf, 'both')
    step.plot(run.t, run.omega_L, label='omega_L')
    step.plot(run.t, run.omega_M, lw=0.8, label='omega_M')
    step.axvline(LOAD_STEP_AT, color='C7', ls=':', label=f'load step {args.load_step:g} N m')
    step.axvline(FRF_AT, color='C3', ls=':', label='FRF excitation')
    step.set_xlabel('t [s]')
    step.set_ylabel('speed [rad/s]')
    step.legend(fontsize=7)
    grid(step)
    return save(fig, path)


def main(argv: Optional[list] = None) -> int:
    """Entry point of ``srrc-tune``."""
    args = parse_args(argv)
    previous = signal.signal(signal.SIGTERM, interrupted)
    try:
        return tune(args)
    except (TuneError, IdentificationError, ConfigError) as error:
        print(f'srrc-tune: {error}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('srrc-tune: interrupted; srrc-rig stopped', file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)


def tune(args) -> int:
    """The five phases (see module docstring); raises TuneError on failure."""
    for path in args.params:
        if not path.is_file():
            raise TuneError(f'--params {path}: no such file')
    if args.min_tq_samples <= 0 or not math.isfinite(args.min_tq_samples):
        raise TuneError(f'--min-tq-samples must be > 0, got {args.min_tq_samples:g}')
    if args.frf_periods < 2:
        raise TuneError(f'--frf-periods must be >= 2, got {args.frf_periods}')
    identify_params = args.identify_params or config_path('identify.yaml')
    if not Path(identify_params).is_file():
        raise TuneError(f'--identify-params {identify_params}: no such file')
    check_nominal(list(args.params) + [identify_params])
    sections, drive, nominal = check_nominal(list(args.params))
    out = args.bag_dir
    if out.exists() and any(out.iterdir()):
        raise TuneError(f'--bag-dir {out} exists and is not empty: choose a new directory')
    out.mkdir(parents=True, exist_ok=True)

    bag = out / 'identify'
    progress(1, f'identification run: srrc-rig {" ".join(map(str, args.params))} '
                f'{identify_params} -> {bag}')
    seconds = run_rig(list(args.params) + [identify_params], bag, args.single_process)
    print(f'    done in {seconds:.1f} s', flush=True)

    progress(2, f'identification of {bag}')
    result, _ = identify_run(load_run(bag))
    document, header = identified_document(result, bag)
    identified_path = write_parameters(out / 'identified.yaml', document, header)
    print(f'    {summary(result)} -> {identified_path}', flush=True)

    rig = result.rig(nominal)
    T_q_min = args.min_tq_samples * nominal.T_s
    b = float(node_parameters(sections, 'drive').get('control', {}).get('b', 0.0))
    try:
        design = tuned_design(rig, T_q_min, b=b)
    except ConfigError as error:
        raise TuneError(f'design: {error} (lower --min-tq-samples)') from None
    document, header = tuned_document(design, T_q_min)
    tuned_path = write_parameters(out / 'tuned.yaml', document, header)
    progress(3, f'design (III.E): K={design.K:.4g} T_q={design.T_q:.4g} s '
                f'K_p={design.K_p:.4g} K_i={design.K_i:.4g} -> {tuned_path}')

    excitation = Profile.from_dict(FRF_EXCITATION, 'excitation')
    period, _, _ = excitation_window(excitation, nominal.T_s)
    duration = round(FRF_AT + (args.frf_periods + 1) * period * nominal.T_s + nominal.T_s, 6)
    plant = keep_true_plant(drive, nominal, result.rig_section())
    verify_path = write_parameters(out / 'verify.yaml', verify_document(args, duration, plant),
                                   '# Verification run of srrc-tune: step, load step, FRF.\n')
    bag = out / 'verify'
    layers = list(args.params) + [identified_path, tuned_path, verify_path]
    progress(4, f'verification run: step {args.step:g} rad/s, load step {args.load_step:g} '
                f'N m at {LOAD_STEP_AT:g} s, FRF from {FRF_AT:g} s -> {bag}')
    print(f'    done in {run_rig(layers, bag, args.single_process):.1f} s', flush=True)

    run = load_run(bag)
    metrics = verification_metrics(run.t, run.omega_L, args.step, LOAD_STEP_AT, LOAD_OFF_AT)
    f, measured = measured_frf(run, rig)
    predicted = predicted_frf(f, rig, design, result.delay_samples)
    peak, peak_at = load_response_peak(rig, rig, design, min(result.delay_samples, 1))
    figure = plot_tune(out / 'tune.png', f, measured, predicted, run, args)
    report = report_text(args, result, nominal, design, metrics, f, measured, predicted,
                         (peak, peak_at), layers)
    report_path = out / 'report.md'
    report_path.write_text(report)
    progress(5, f'report -> {report_path} ({Path(figure).name}): overshoot '
                f'{metrics["overshoot_pct"]:.3g} %, load dip {metrics["dip"]:.3g} rad/s')
    return 0


def report_text(args, result, nominal, design, metrics, f, measured, predicted, peak,
                layers) -> str:
    """The Markdown report."""
    design_rows = [[name, f'{getattr(design, name):.5g}'] for name in (
        'K', 'T_q', 'omega_q', 'K_p', 'K_i', 'b', 'T_omega', 'omega_a', 'omega_r', 'R0', 'R')]
    metric_rows = [['overshoot of omega_L [%]', f'{metrics["overshoot_pct"]:.4g}'],
                   ['settling time (2 %) [s]', f'{metrics["settling_time_s"]:.4g}'],
                   ['residual vibration of omega_L [rad/s rms]',
                    f'{metrics["residual_vibration"]:.4g}'],
                   ['load step dip of omega_L [rad/s]', f'{metrics["dip"]:.4g}'],
                   ['load step recovery [s]', f'{metrics["recovery_time_s"]:.4g}'],
                   ['predicted peak of abs(omega_L/T_L) [rad/s per N m] (at rad/s)',
                    f'{peak[0]:.4g} (at {peak[1]:.4g})']]
    frf_header = ['f [Hz]', "ω_M/T_M' measured", 'eq. 9', 'sampled', "ω_L/T_M' measured",
                  'eq. 10', 'sampled']
    return '\n'.join([
        '# srrc-tune report', '',
        f'Nominal: {", ".join(map(str, args.params))}. Verification run: '
        f'{" + ".join(map(str, layers))}.', '',
        '## Identified rig against nominal', '',
        estimates_table(result, nominal), '', summary(result), '',
        '## Design (III.E)', '',
        f'K by step (4) with T_q >= {args.min_tq_samples:g} T_s, T_q by eq. 15, PI by eq. 17, '
        '18 for the identified J_M0 + J_L.', '',
        table(['quantity', 'value'], design_rows), '',
        "## FRF ω/T_M': predicted (eq. 9, 10; sampled loop) against measured", '',
        "Magnitudes [rad/s per N m] of the verification run (PI closed, T_M' recorded "
        'as torque_reference) at the harmonics nearest 0.25 .. 3 ω_a of the identified rig; '
        '"sampled" is core.frequency.sampled_loop_response with the identified delay.', '',
        table(frf_header, frf_rows(f, measured, predicted, design.omega_a)), '',
        *([('The rig measures speed as a difference of encoder counts (identified speed '
            'model): the predictions assume the speed at the sample, so the measured loop '
            'lags by about a further ω T_s / 2.'), ''] if result.speed_model == 'difference'
          else []),
        '## Verification step metrics', '',
        table(['metric', 'value'], metric_rows), '',
        '![FRF and step response](tune.png)', ''])


if __name__ == '__main__':
    sys.exit(main())
