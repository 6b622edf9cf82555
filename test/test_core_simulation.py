"""Closed-loop simulation: M-sequence frequency responses, batches, steady state."""

import dataclasses

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy import signal

from srrc_ros.core.config import ControlSettings, Experiment, load_experiment
from srrc_ros.core.frequency import loop_response, sampled_loop_response
from srrc_ros.core.profiles import Profile
from srrc_ros.core.rig import RigParams
from srrc_ros.core.simulation import monte_carlo_rigs, simulate

TABLE1_FILE = 'config/table1_slow_rrc.yaml'
RIG = RigParams(J_M0=4.016e-3, J_L=2.921e-3, K_s=39.21)  # linear: no limits
BITS = 10
PERIOD = 2 ** BITS - 1  # samples per M-sequence period (bit = one sample)


def msequence_response(input_signal, output):
    """
    H1 = S_xy/S_xx of periodic M-sequence data (scipy.signal.csd / welch).

    One rectangular segment per sequence period, no overlap, after one period of transient:
    every DFT bin is a line of the periodic excitation, so there is no leakage.
    """
    options = dict(fs=1.0 / RIG.T_s, nperseg=PERIOD, noverlap=0, window='boxcar',
                   detrend=False)
    x, y = input_signal[PERIOD:], output[PERIOD:]
    f, s_xy = signal.csd(x, y, **options)
    _, s_xx = signal.welch(x, **options)
    _, coherence = signal.coherence(x, y, **options)
    return 2 * np.pi * f[1:], s_xy[1:] / s_xx[1:], coherence[1:]


def msequence_experiment(where, **changes):
    excitation = Profile(type='msequence', amplitude=0.5, bits=BITS, bit_period=RIG.T_s)
    return Experiment(rig=RIG, control=ControlSettings(K=2.368, b=0.5),
                      duration=4 * PERIOD * RIG.T_s,
                      **{where: excitation}, **changes)


@pytest.fixture(scope='module')
def reference_run():
    experiment = msequence_experiment('reference')
    return experiment, simulate(experiment)


def band(omega, low, high):
    """Mask of frequencies between ``low`` and ``high`` times the Nyquist frequency."""
    nyquist = np.pi / RIG.T_s
    return (omega >= low * nyquist) & (omega <= high * nyquist)


def test_msequence_reference_response_matches_sampled_loop(reference_run):
    # Exact sampled-data model (ZOH plant, the discrete PI and observer) vs the simulation.
    # The residual is the plant's sub-stepped symplectic Euler (second order in T_s/substeps):
    # measured 0.5 % at 0.5 Nyquist, 2 % at the Nyquist frequency.
    experiment, run = reference_run
    design = experiment.control.design(RIG)
    omega, measured, coherence = msequence_response(run.omega_ref, run.omega_L)
    assert np.all(coherence > 0.999)
    exact = sampled_loop_response(omega, RIG, RIG, design)['omega_L/omega_ref']
    error = np.abs(measured / exact - 1)
    assert np.max(error[band(omega, 0.0, 0.5)]) < 1e-2
    assert np.max(error) < 4e-2
    assert np.max(error[band(omega, 0.0, 0.05)]) < 1e-3
    # Motor feedback: omega_M/omega_ref is also right (the solve is not tuned to one output).
    _, measured_M, _ = msequence_response(run.omega_ref, run.omega_M)
    exact_M = sampled_loop_response(omega, RIG, RIG, design)['omega_M/omega_ref']
    assert np.max(np.abs(measured_M / exact_M - 1)[band(omega, 0.0, 0.5)]) < 1e-2


def test_msequence_reference_response_matches_continuous_loop(reference_run):
    # The continuous loop of eq. 10 with the ZOH as a T_s/2 delay: the discrete PI and the
    # observer (T_q = 5.2 T_s here) account for the rest, growing with frequency. Measured:
    # 4.8 % up to 0.02 Nyquist (10 Hz, the closed-loop peak), 7.5 % to 0.04, 15.6 % to 0.1,
    # 17.6 % over 0.05-0.5 Nyquist. Without the delay it is far off up there.
    experiment, run = reference_run
    design = experiment.control.design(RIG)
    omega, measured, _ = msequence_response(run.omega_ref, run.omega_L)
    analytic = loop_response(omega, RIG, RIG, design, delay=RIG.T_s / 2)['omega_L/omega_ref']
    error = np.abs(measured / analytic - 1)
    assert np.max(error[band(omega, 0.0, 0.02)]) < 0.06
    assert np.max(error[band(omega, 0.0, 0.1)]) < 0.2
    assert np.max(error[band(omega, 0.05, 0.5)]) < 0.2
    no_delay = loop_response(omega, RIG, RIG, design)['omega_L/omega_ref']
    assert np.max(np.abs(measured / no_delay - 1)[band(omega, 0.05, 0.5)]) > 0.5


def test_msequence_disturbance_response_and_computation_delay():
    # T_L -> omega_L, and a run with one sample of computation delay (both on motor feedback
    # with a plant 20 % heavier than the nominal load: the solve uses the true plant).
    plant_error = {'J_L': 1.2}
    true_rig = RIG.scaled(**plant_error)
    for where, delay, key, output in (('disturbance', 0, 'omega_L/T_L', 'omega_L'),
                                      ('reference', 1, 'omega_L/omega_ref', 'omega_L')):
        experiment = msequence_experiment(where, delay_samples=delay, plant_error=plant_error)
        run = simulate(experiment)
        excitation = run.T_L if where == 'disturbance' else run.omega_ref
        omega, measured, _ = msequence_response(excitation, getattr(run, output))
        design = experiment.control.design(RIG)
        exact = sampled_loop_response(omega, true_rig, RIG, design, delay_samples=delay)[key]
        assert np.max(np.abs(measured / exact - 1)[band(omega, 0.0, 0.5)]) < 1e-2, key
        nominal = sampled_loop_response(omega, RIG, RIG, design, delay_samples=delay)[key]
        assert np.max(np.abs(measured / nominal - 1)[band(omega, 0.0, 0.5)]) > 0.05
    assert_array_equal(run.T_M_applied[1:], run.T_M[:-1])  # the delay is one sample
    assert run.T_M_applied[0] == 0.0


def assert_runs_agree(run, reference, exact):
    """Every series of two runs: bit for bit, or to rounding (the linear batch's period map)."""
    for field in dataclasses.fields(run):
        got, want = getattr(run, field.name), getattr(reference, field.name)
        if exact:
            assert_array_equal(got, want, err_msg=field.name)
        else:
            assert_allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(want).max(),
                            err_msg=field.name)


def test_batched_simulation_equals_scalar_runs():
    experiment = dataclasses.replace(load_experiment(TABLE1_FILE), duration=0.55)
    rigs, _ = monte_carlo_rigs(experiment.rig, 3, 0.2, seed=4)
    # A batch with a nonlinear variant runs the general sub-steps: bit-identical per variant.
    nonlinear = [dataclasses.replace(rigs[0], backlash=0.002, F_M=0.05),
                 dataclasses.replace(rigs[1], F_L=0.02)]
    batch = simulate(experiment, plant_rigs=nonlinear)
    assert batch.omega_L.shape == (experiment.num_samples, 2)
    for i, rig in enumerate(nonlinear):
        assert_runs_agree(batch.variant(i), simulate(experiment, plant_rigs=[rig]).variant(0),
                          exact=True)
    # A linear batch steps with the period map: the scalar runs to rounding.
    linear = simulate(experiment, plant_rigs=rigs)
    assert linear.omega_L.shape == (experiment.num_samples, 3)
    for i, rig in enumerate(rigs):
        scalar = simulate(experiment, plant_rigs=rig)  # one RigParams: the scalar plant
        assert scalar.omega_L.shape == (experiment.num_samples,)
        assert_runs_agree(linear.variant(i), scalar, exact=False)


def test_monte_carlo_factors():
    rigs, factors = monte_carlo_rigs(RIG, 200, 0.15, seed=7)
    assert factors.shape == (200, 3)
    assert np.all(np.abs(factors - 1) <= 0.15) and np.ptp(factors) > 0.25
    for rig, row in zip(rigs, factors):
        assert_allclose([rig.J_M0, rig.J_L, rig.K_s],
                        [RIG.J_M0 * row[0], RIG.J_L * row[1], RIG.K_s * row[2]], rtol=1e-15)
        assert rig.T_s == RIG.T_s
    again, same = monte_carlo_rigs(RIG, 200, 0.15, seed=7)
    assert_array_equal(same, factors) and again == rigs
    _, other = monte_carlo_rigs(RIG, 5, 0.1, seed=8, keys=('K_s',))
    assert other.shape == (5, 1)


def test_steady_state_tracks_reference_and_rejects_disturbance():
    # Table I: 10 rad/s step, 2 N m load step at 0.5 s, limiter 3.84 N m, plant errors; b = 1
    # so that the step saturates the drive (the paper's I-P, b = 0, peaks at 2.9 N m).
    table1 = load_experiment(TABLE1_FILE)
    experiment = dataclasses.replace(table1, duration=2.0,
                                     plant_error={'J_L': 1.1, 'K_s': 0.9},
                                     control=dataclasses.replace(table1.control, b=1.0))
    run = simulate(experiment)
    before = np.searchsorted(run.t, 0.499)
    assert np.max(np.abs(run.T_M)) <= 3.84
    assert np.count_nonzero(np.abs(run.T_M) == 3.84) > 3
    for k in (before, -1):
        assert_allclose([run.omega_L[k], run.omega_M[k]], 10.0, atol=1e-4)
    assert_allclose(run.T_d_hat[-1], 2.0, atol=1e-6)  # DC: the estimate is the load torque
    assert_allclose(run.shaft_torque[-1], 2.0, atol=1e-6)
    assert_allclose(run.T_M[-1], 2.0, atol=1e-6)  # at constant speed T_M balances T_L
    assert np.min(run.omega_L[before:]) < 10.0 - 0.1  # the load step did disturb it


def test_load_speed_feedback():
    # Without an observer (K = 1) a PI on the load speed of the undamped plant is unstable
    # for any gains: s^2 (J_M0 J_L s^2 + K_s J) + K_s (K_p s + K_i) has no s^3 term (Routh).
    # The 1-axis observer (K = 0) with a slow PI (T_omega = 10/omega_a) is stable and tracks.
    step = Profile(type='step', amplitude=1.0)
    unstable = Experiment(rig=RIG, control=ControlSettings(K=1.0, b=0.5, feedback='load'),
                          reference=step, duration=1.0)
    assert np.max(np.abs(simulate(unstable).omega_L)) > 1e3
    omega_a = np.sqrt(RIG.K_s / RIG.J_L)
    stable = Experiment(rig=RIG, control=ControlSettings(K=0.0, b=0.5, feedback='load',
                                                         T_omega=10 / omega_a),
                        reference=step, duration=2.5)
    run = simulate(stable)
    assert_allclose(run.omega_L[-100:], 1.0, atol=1e-4)
