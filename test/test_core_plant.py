"""The two-inertia plant: eq. 3 by simulation, energy, friction, backlash, limits, encoder."""

import math

import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

from srrc_ros.core.design import plant_response, resonance
from srrc_ros.core.plant import coulomb, TwoInertiaPlant
from srrc_ros.core.rig import RigParams

TABLE1 = dict(J_M0=4.016e-3, J_L=2.921e-3, K_s=39.21)


def energy(plant):
    """Kinetic plus elastic energy [J] of a plant without backlash."""
    twist = plant.theta_M - plant.theta_L
    return (0.5 * TABLE1['J_M0'] * plant.omega_M ** 2 + 0.5 * TABLE1['J_L'] * plant.omega_L ** 2
            + 0.5 * TABLE1['K_s'] * twist ** 2)


def test_linear_plant_matches_eq3():
    """
    Sine torques (one batched variant per frequency) vs eq. 3 with the zero-order hold.

    Band 20-1500 rad/s (<= 0.05 of the 31 416 rad/s sampling frequency), leaving out
    +/-6 % around omega_r0 (undamped peak) and omega_a (zero of omega_M); tolerance 1 % on
    the complex response. The regressors of the fit include the free oscillation at omega_r0
    and the rigid-body speed offset that the start of an undamped sine leaves.
    """
    T_s = 2e-4
    rig = RigParams(**TABLE1, T_s=T_s, substeps=5)
    omega_r0 = resonance(rig.J_M0, rig.J_L, rig.K_s)
    omega_a = math.sqrt(rig.K_s / rig.J_L)
    omega = np.logspace(math.log10(20.0), math.log10(1500.0), 40)
    keep = (np.abs(omega / omega_r0 - 1) > 0.06) & (np.abs(omega / omega_a - 1) > 0.06)
    omega = omega[keep]
    plant = TwoInertiaPlant([rig] * omega.size)
    n = 7500  # 1.5 s
    t = np.arange(n) * T_s
    speeds = np.empty((n, omega.size))
    amplitude = 0.1
    for k in range(n):
        speeds[k] = plant.measure()[2]
        plant.step(amplitude * np.sin(omega * t[k]), 0.0)
    measured = []
    for i, w in enumerate(omega):
        basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones(n),
                                 np.sin(omega_r0 * t), np.cos(omega_r0 * t)])
        (a, b, *_), *_ = np.linalg.lstsq(basis, speeds[:, i], rcond=None)
        measured.append((a + 1j * b) / amplitude)  # a sin + b cos = Im{(a + jb) e^{jwt}}
    # The held input is the sine delayed by T_s/2 and scaled by sinc(w T_s/2).
    half = omega * T_s / 2
    expected = plant_response(omega, rig.J_M0, rig.J_L, rig.K_s) * np.exp(-1j * half) * (
        np.sin(half) / half)
    error = np.abs(np.array(measured) / expected - 1)
    assert np.max(error) < 1e-2, np.max(error)
    # Without the ZOH correction the comparison fails at the top of the band.
    assert np.max(np.abs(np.array(measured) / plant_response(
        omega, rig.J_M0, rig.J_L, rig.K_s) - 1)) > 0.05


def test_energy_of_frictionless_undamped_plant_is_bounded():
    rig = RigParams(**TABLE1)
    plant = TwoInertiaPlant(rig)
    plant.reset(theta_M=0.01, omega_L=2.0)
    start = energy(plant)
    periods = 100
    steps = int(periods * 2 * math.pi / resonance(rig.J_M0, rig.J_L, rig.K_s) / rig.T_s)
    values = np.empty(steps)
    for k in range(steps):
        plant.step(0.0, 0.0)
        values[k] = energy(plant)
    # Symplectic Euler: the energy oscillates by O(omega h) (measured 1.0 %), never drifts.
    assert np.max(np.abs(values / start - 1)) < 0.02
    first, last = values[:steps // 10], values[-steps // 10:]
    assert abs(np.mean(last) / np.mean(first) - 1) < 1e-3


def test_coulomb_friction_holds_exactly_at_rest():
    rig = RigParams(**TABLE1, F_M=0.5, F_L=0.3)
    plant = TwoInertiaPlant(rig)
    for _ in range(2000):
        plant.step(0.45, -0.25)  # below both breakaway torques
    assert plant.omega_M == 0.0 and plant.omega_L == 0.0
    assert plant.theta_M == 0.0 and plant.theta_L == 0.0
    plant.step(0.6, 0.0)  # above F_M: it moves
    assert plant.omega_M > 0.0


def test_coulomb_friction_coasts_to_an_exact_stop():
    # Equal deceleration F/J on both sides: no twist, stop time omega_0 J_M0 / F_M.
    F_M = 0.2
    F_L = F_M * TABLE1['J_L'] / TABLE1['J_M0']
    rig = RigParams(**TABLE1, F_M=F_M, F_L=F_L)
    plant = TwoInertiaPlant(rig)
    plant.reset(omega_M=-3.0, omega_L=-3.0)
    speeds = []
    for _ in range(200):
        plant.step(0.0, 0.0)
        speeds.append(plant.omega_M)
    speeds = np.array(speeds)
    assert np.all(speeds <= 0.0)  # never reverses
    assert speeds[-1] == 0.0 and plant.omega_L == 0.0
    stop_time = (np.argmax(speeds == 0.0) + 1) * rig.T_s
    assert abs(stop_time - 3.0 * rig.J_M0 / F_M) <= rig.T_s
    assert_array_equal(coulomb(np.array([2.0, -2.0, 0.5, -0.5, 0.0]), 1.0),
                       [1.0, -1.0, 0.0, 0.0, 0.0])


def test_backlash_dead_zone():
    rig = RigParams(**TABLE1, C_s=0.05, backlash=0.01)
    plant = TwoInertiaPlant(rig)
    for twist, speed in ((0.0, 0.0), (0.005, 1.0), (-0.0099, -3.0)):
        plant.reset(theta_M=twist, omega_M=speed)
        assert plant.shaft_torque() == 0.0
    plant.reset(theta_M=0.03, omega_M=1.0)
    assert_allclose(plant.shaft_torque(), rig.K_s * 0.02 + rig.C_s * 1.0)
    plant.reset(theta_M=-0.03)
    assert_allclose(plant.shaft_torque(), -rig.K_s * 0.02)
    # Driving the motor across the gap: the load does not move until the gap closes.
    plant.reset()
    while plant.theta_M < 0.01 - 1e-9:
        assert plant.theta_L == 0.0 and plant.omega_L == 0.0
        plant.step(0.05, 0.0)
    for _ in range(20):
        plant.step(0.05, 0.0)
    assert plant.omega_L > 0.0


def test_torque_limiters_clip():
    rig = RigParams(**TABLE1, T_M_max=3.84, T_L_max=2.0)
    plant = TwoInertiaPlant(rig)
    assert plant.step(10.0, -10.0) == (3.84, -2.0)
    reference = TwoInertiaPlant(RigParams(**TABLE1))
    reference.step(3.84, -2.0)
    assert_allclose([plant.omega_M, plant.omega_L], [reference.omega_M, reference.omega_L],
                    rtol=1e-15)
    applied = plant.step(np.array(-5.0), np.array(1.5))
    assert_allclose(applied, (-3.84, 1.5))


def test_encoder_quantization():
    cpr = 4096
    rig = RigParams(**TABLE1, encoder_cpr=cpr)
    quantum = 2 * math.pi / cpr
    plant = TwoInertiaPlant(rig)
    plant.reset(theta_M=0.4 * quantum, theta_L=-2.6 * quantum)
    theta_M, theta_L, omega_M, omega_L = plant.measure()
    assert theta_M == 0.0 and theta_L == -3 * quantum
    assert omega_M == 0.0 and omega_L == 0.0
    # A steady slow rotation reads as steps of one count per sample-difference.
    plant.reset()
    readings = []
    for k in range(1, 400):
        plant.theta_M = np.asarray(k * 0.3 * quantum)
        readings.append(plant.measure()[::2])
    angles, speeds = np.array(readings).T
    assert_allclose(angles / quantum, np.round(angles / quantum), atol=1e-9)
    assert set(np.round(np.diff(angles) / quantum)) <= {0.0, 1.0}
    assert set(np.round(speeds * rig.T_s / quantum)) == {0.0, 1.0}
    assert_allclose(np.mean(speeds), 0.3 * quantum / rig.T_s, rtol=0.01)
    # An ideal encoder returns the true state.
    ideal = TwoInertiaPlant(RigParams(**TABLE1))
    ideal.reset(theta_M=0.123, omega_L=4.5)
    assert ideal.measure() == (0.123, 0.0, 0.0, 4.5)


def test_batched_plant_equals_scalar_plants():
    rigs = [RigParams(**TABLE1, F_M=0.05, backlash=0.002, C_s=0.01),
            RigParams(**dict(TABLE1, J_L=3.5e-3), T_M_max=1.0, B_L=0.01)]
    batch = TwoInertiaPlant(rigs)
    singles = [TwoInertiaPlant(r) for r in rigs]
    rng = np.random.default_rng(1)
    for _ in range(300):
        T_M = rng.normal(size=2)
        batch.step(T_M, 0.1)
        for i, plant in enumerate(singles):
            plant.step(T_M[i], 0.1)
    for name in ('theta_M', 'theta_L', 'omega_M', 'omega_L'):
        assert_array_equal(getattr(batch, name), [getattr(p, name) for p in singles])
    with pytest.raises(ValueError, match='T_s'):
        TwoInertiaPlant([RigParams(**TABLE1), RigParams(**TABLE1, T_s=2e-3)])


def test_linear_batch_period_map_equals_the_sub_steps():
    rigs = [RigParams(**dict(TABLE1, K_s=TABLE1['K_s'] * f), C_s=0.02 * f, B_M=0.01, B_L=0.003)
            for f in (0.7, 1.0, 1.6)]
    fast, general = TwoInertiaPlant(rigs), TwoInertiaPlant(rigs)
    assert fast.period_map is not None and fast.period_map.shape == (4, 6, 3)
    general.period_map = None  # force the general sub-step loop
    rng = np.random.default_rng(2)
    for _ in range(2000):
        T_M = rng.normal(size=3)
        fast.step(T_M, 0.3)
        general.step(T_M, 0.3)
    for name in ('theta_M', 'theta_L', 'omega_M', 'omega_L'):
        assert_allclose(getattr(fast, name), getattr(general, name), rtol=1e-10)
    assert not np.array_equal(fast.theta_L, TwoInertiaPlant(rigs).theta_L)  # it moved
