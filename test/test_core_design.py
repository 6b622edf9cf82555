"""Design formulas (eq. 4-18) against the paper's Table I and independent computations."""

import math

import numpy as np
from numpy.testing import assert_allclose
import pytest

from srrc_ros.core import design as d
from srrc_ros.core.frequency import loop_response, sampled_loop_response
from srrc_ros.core.rig import ConfigError, RigParams

TABLE1 = RigParams(J_M0=4.016e-3, J_L=2.921e-3, K_s=39.21)
T_QS = np.concatenate([[0.0], np.logspace(-5, 0, 23), [math.inf]])


def normalized_rig(R0):
    """The paper's normalized plant: J_M0 + J_L = 1, K_s = 1."""
    return RigParams(J_M0=1.0 / (1.0 + R0), J_L=R0 / (1.0 + R0), K_s=1.0)


def test_table1_printed_digits():
    out = d.design(TABLE1, 2.368)
    assert round(out.omega_a, 1) == 115.9
    assert round(out.omega_r0, 1) == 152.3
    assert round(out.R0, 4) == 0.7273
    assert round(out.H0, 3) == 1.314
    assert round(out.omega_q / out.omega_a, 1) == 1.7  # eq. 15, Table I slow RRC
    # The 1-axis observer column's K_p is eq. 17 with T_omega = 1/omega_a.
    assert round(d.design(TABLE1, 0.0).K_p, 3) == 0.804
    # Independent: eq. 4 is the root of the characteristic polynomial of eq. 3's denominator.
    poles = np.roots([TABLE1.J_M0 * TABLE1.J_L, 0.0, TABLE1.K_s * (TABLE1.J_M0 + TABLE1.J_L)])
    assert_allclose(np.max(np.abs(poles)), out.omega_r0, rtol=1e-12)
    assert_allclose(out.H0, out.omega_r0 / out.omega_a, rtol=1e-14)


def test_design_fields_consistent():
    out = d.design(TABLE1, 5.0, b=0.5)
    R0 = TABLE1.J_L / TABLE1.J_M0
    assert_allclose(out.R, 5.0 * R0)
    # eq. 6, 7: R = J_L / (J_M0 / K).
    assert_allclose(TABLE1.J_L / d.virtual_motor_inertia(TABLE1.J_M0, 5.0), out.R)
    assert_allclose(out.omega_r, d.resonance(TABLE1.J_M0 / 5.0, TABLE1.J_L, TABLE1.K_s))
    assert_allclose(out.omega_q * out.T_q, 1.0)
    J = TABLE1.J_M0 + TABLE1.J_L
    assert_allclose(out.alpha, (TABLE1.J_M0 + 5.0 * TABLE1.J_L) / J)
    assert_allclose(out.K_p, J * out.omega_a)
    assert_allclose(out.K_i, out.K_p * out.omega_a / 2.5)
    assert_allclose(out.Tq_umida, math.sqrt(1 + R0 / 2) / out.omega_a)
    # User values win over the design procedure; 'auto', None and NaN mean "design it".
    for auto in ('auto', None, math.nan, ' AUTO '):
        assert d.design(TABLE1, 5.0, T_q=auto).T_q == out.T_q
    assert d.design(TABLE1, 5.0, T_q=2e-3).T_q == 2e-3
    assert_allclose(d.design(TABLE1, 5.0, omega_q_ratio=3.0).omega_q, 3.0 * out.omega_a)
    custom = d.design(TABLE1, 5.0, K_p=0.5, K_i=10.0, T_omega=0.02, integral_ratio=4.0)
    assert (custom.K_p, custom.K_i, custom.T_omega) == (0.5, 10.0, 0.02)
    assert_allclose(d.design(TABLE1, 5.0, T_omega=0.02, integral_ratio=4.0).K_i,
                    J / 0.02 / (4.0 * 0.02))


@pytest.mark.parametrize('R0', [0.2, 0.7273, 1.0, 5.0])
@pytest.mark.parametrize('K', [0.0, 0.5, 2.368, 5.0, 10.0])
def test_fixed_point_eq14_for_every_Tq(R0, K):
    if K * R0 == R0:
        pytest.skip('R = R0 has no fixed point')
    for rig in (normalized_rig(R0), RigParams(J_M0=TABLE1.J_L / R0, J_L=TABLE1.J_L,
                                              K_s=TABLE1.K_s)):
        omega_a = d.anti_resonance(rig.J_L, rig.K_s)
        R = K * R0
        omega_0 = d.fixed_point_frequency(omega_a, R, R0)
        peak = d.fixed_point_peak(omega_a, R, R0, rig.J_M0 + rig.J_L)
        T_q = np.concatenate([T_QS, [d.optimal_observer_time_constant(omega_a, R, R0)]])
        magnitudes = [abs(d.speed_response([omega_0], rig.J_M0, rig.J_L, rig.K_s, K, tq)[1][0])
                      for tq in T_q]
        assert_allclose(magnitudes, peak, rtol=1e-9)
        # Anywhere else the curves do depend on T_q (the point is special).
        off = [abs(d.speed_response([1.3 * omega_0], rig.J_M0, rig.J_L, rig.K_s, K, tq)[1][0])
               for tq in (0.0, math.inf)]
        assert abs(off[0] - off[1]) > 1e-3 * peak


def test_fixed_point_normalized_form_of_eq14():
    # In normalized units eq. 14 reads (1 + R)/omega_0 * 2/(R - R0) exactly as printed.
    R0, K = 0.7273, 5.0
    rig = normalized_rig(R0)
    omega_a = d.anti_resonance(rig.J_L, rig.K_s)
    omega_0 = math.sqrt(1 + (K * R0 + R0) / 2) * omega_a
    printed = (1 + K * R0) / omega_0 * 2 / (K * R0 - R0)
    assert_allclose(d.fixed_point_peak(omega_a, K * R0, R0), printed, rtol=1e-14)
    _, G_L = d.speed_response([omega_0], rig.J_M0, rig.J_L, rig.K_s, K, 0.01)
    assert_allclose(abs(G_L[0]), printed, rtol=1e-9)


@pytest.mark.parametrize('R0', [0.2, 0.7273, 2.0, 5.0])
@pytest.mark.parametrize('K', [2.368, 5.0, 10.0])
def test_eq15_makes_omega_0_a_local_maximum(R0, K):
    rig = normalized_rig(R0)
    omega_a = d.anti_resonance(rig.J_L, rig.K_s)
    R = K * R0
    omega_0 = d.fixed_point_frequency(omega_a, R, R0)
    grid = omega_0 * (1.0 + np.linspace(-0.02, 0.02, 4001))
    centre = 2000
    T_q = d.optimal_observer_time_constant(omega_a, R, R0)
    magnitude = np.abs(d.speed_response(grid, rig.J_M0, rig.J_L, rig.K_s, K, T_q)[1])
    assert np.argmax(magnitude) in (centre - 1, centre, centre + 1)
    assert np.all(magnitude[centre] >= magnitude[[centre - 100, centre + 100]])
    # A T_q away from eq. 15 moves the maximum off omega_0 (the test can fail).
    for factor in (0.5, 2.0):
        other = np.abs(d.speed_response(grid, rig.J_M0, rig.J_L, rig.K_s, K, factor * T_q)[1])
        assert abs(np.argmax(other) - centre) > 50


def test_eq15_with_R_equal_R0_is_inverse_omega_r0():
    for rig in (TABLE1, normalized_rig(0.2), normalized_rig(5.0)):
        omega_a = d.anti_resonance(rig.J_L, rig.K_s)
        R0 = d.inertia_ratio(rig.J_M0, rig.J_L)
        assert_allclose(d.optimal_observer_time_constant(omega_a, R0, R0),
                        1.0 / d.resonance(rig.J_M0, rig.J_L, rig.K_s), rtol=1e-14)


@pytest.mark.parametrize('K', [0.0, 0.5, 1.0, 2.368, 5.0, 10.0])
def test_dc_gain_is_one_inertia(K):
    for rig in (TABLE1, normalized_rig(0.2)):
        J = rig.J_M0 + rig.J_L
        omega_a = d.anti_resonance(rig.J_L, rig.K_s)
        for T_q in T_QS[:-1]:  # every finite T_q: Q(0) = 1
            # omega -> 0: far below omega_a and 1/T_q (the error of omega G falls like omega).
            slowest = max(1.0 / omega_a, T_q if math.isfinite(T_q) else 0.0)
            omega = np.array([1e-6, 1e-7, 1e-8]) / slowest
            G_M, G_L = d.speed_response(omega, rig.J_M0, rig.J_L, rig.K_s, K, T_q)
            assert_allclose(1j * omega * G_L, 1.0 / J, rtol=1e-6)
            assert_allclose(1j * omega * G_M, 1.0 / J, rtol=1e-6)
        # Q = 0 (T_q = inf) never estimates: alpha alone gives eq. 12's DC gain (1+R)/(1+R0).
        R0 = rig.J_L / rig.J_M0
        _, G_L = d.speed_response([1e-8 * omega_a], rig.J_M0, rig.J_L, rig.K_s, K, math.inf)
        assert_allclose(1j * 1e-8 * omega_a * G_L, (1 + K * R0) / (1 + R0) / J, rtol=1e-6)


def test_limits_eq11_eq12():
    K = 5.0
    out = d.design(TABLE1, K)
    J = TABLE1.J_M0 + TABLE1.J_L
    omega = np.logspace(0, 4, 300)
    s = 1j * omega
    _, fast = d.speed_response(omega, TABLE1.J_M0, TABLE1.J_L, TABLE1.K_s, K, 0.0)
    _, slow = d.speed_response(omega, TABLE1.J_M0, TABLE1.J_L, TABLE1.K_s, K, math.inf)
    assert_allclose(fast, out.omega_r ** 2 / (J * s * (s * s + out.omega_r ** 2)), rtol=1e-12)
    assert_allclose(slow, (1 + out.R) * out.omega_a ** 2
                    / (J * s * (s * s + out.omega_r0 ** 2)), rtol=1e-12)


def test_plant_response_is_speed_response_without_observer():
    # K = 1 (alpha = 1, no feedback) leaves the bare plant: eq. 9 equals eq. 3.
    omega = np.logspace(0, 4, 300)
    G_M, _ = d.speed_response(omega, TABLE1.J_M0, TABLE1.J_L, TABLE1.K_s, 1.0, 3e-3)
    assert_allclose(G_M, d.plant_response(omega, TABLE1.J_M0, TABLE1.J_L, TABLE1.K_s),
                    rtol=1e-12)


@pytest.mark.parametrize('K', [0.0, 1.0, 2.368, 5.0, 10.0])
def test_eq9_eq10_against_linear_solve(K):
    omega = np.logspace(0, 4.5, 500)
    for rig in (TABLE1, normalized_rig(3.0)):
        for T_q in (1e-4, 5.17e-3, 0.05, 1.0):
            out = d.design(rig, K, T_q=T_q)
            G_M, G_L = d.speed_response(omega, rig.J_M0, rig.J_L, rig.K_s, K, T_q)
            solved = loop_response(omega, rig, rig, out)
            assert_allclose(solved['omega_L/T_M_ref'], G_L, rtol=1e-9)
            assert_allclose(solved['omega_M/T_M_ref'], G_M, rtol=1e-9)


def test_loop_response_closed_loop_against_algebra():
    omega = np.logspace(-1, 4, 400)
    out = d.design(TABLE1, 2.368, b=0.5)
    G_M, G_L = d.speed_response(omega, TABLE1.J_M0, TABLE1.J_L, TABLE1.K_s, out.K, out.T_q)
    s = 1j * omega
    forward = out.b * out.K_p + out.K_i / s
    feedback = out.K_p + out.K_i / s
    for signal, G_fb in (('motor', G_M), ('load', G_L)):
        solved = loop_response(omega, TABLE1, TABLE1, out, feedback=signal)
        assert_allclose(solved['omega_L/omega_ref'], G_L * forward / (1 + feedback * G_fb),
                        rtol=1e-9)
    # Integral action: unit DC gain from the reference, no DC gain from the load torque.
    low = loop_response([1e-6], TABLE1, TABLE1, out)
    assert_allclose(low['omega_L/omega_ref'], 1.0, rtol=1e-5)
    assert abs(low['omega_L/T_L'][0]) < 1e-5
    # A plant that differs from the nominal one changes the loop (the solve uses both).
    wrong = loop_response(omega, TABLE1.scaled(J_L=1.2), TABLE1, out)
    assert np.max(np.abs(wrong['omega_L/T_M_ref'] / G_L - 1)) > 0.05


def test_sampled_loop_tends_to_continuous_loop():
    # As T_s -> 0 the exact sampled loop approaches the continuous one with a T_s/2 delay.
    # The remaining difference (the discrete observer and PI) is first order in T_s.
    omega = np.logspace(0, 3, 60)
    errors = []
    for T_s in (1e-5, 1e-6):
        rig = RigParams(J_M0=TABLE1.J_M0, J_L=TABLE1.J_L, K_s=TABLE1.K_s, C_s=0.01, B_M=1e-3,
                        T_s=T_s)
        out = d.design(rig, 5.0, b=0.5)
        sampled = sampled_loop_response(omega, rig, rig, out)
        continuous = loop_response(omega, rig, rig, out, delay=T_s / 2)
        errors.append([np.max(np.abs(sampled[key] / continuous[key] - 1))
                       for key in ('omega_L/omega_ref', 'omega_L/T_L', 'omega_L/T_M_ref')])
    errors = np.array(errors)
    assert np.all(errors[0] < 1.5e-2)  # measured 0.5-1.0 % at T_s = 10 us
    assert np.all(errors[1] < 1.5e-3)
    assert np.all((errors[0] / errors[1] > 8) & (errors[0] / errors[1] < 12))


def test_largest_feasible_K():
    omega_a = d.anti_resonance(TABLE1.J_L, TABLE1.K_s)
    R0 = d.inertia_ratio(TABLE1.J_M0, TABLE1.J_L)
    candidates = np.linspace(1.0, 10.0, 91)
    T_q = np.array([d.optimal_observer_time_constant(omega_a, K * R0, R0) for K in candidates])
    assert np.all(np.diff(T_q) < 0)  # eq. 15 falls as K grows (Fig. 6)
    # The bound exactly at K = 5 accepts 5; just above it falls back to the next smaller K.
    assert d.largest_feasible_K(TABLE1, candidates, T_q[40]) == candidates[40]
    assert d.largest_feasible_K(TABLE1, candidates, T_q[40] * (1 + 1e-9)) == candidates[39]
    assert d.largest_feasible_K(TABLE1, candidates, 1e-6) == 10.0
    assert d.largest_feasible_K(TABLE1, reversed(list(candidates)), T_q[20]) == candidates[20]
    for bound in (3 * TABLE1.T_s, 4 * TABLE1.T_s):
        K = d.largest_feasible_K(TABLE1, candidates, bound)
        assert d.optimal_observer_time_constant(omega_a, K * R0, R0) >= bound
        assert d.optimal_observer_time_constant(omega_a, (K + 0.1) * R0, R0) < bound
    with pytest.raises(ConfigError, match='no K'):
        d.largest_feasible_K(TABLE1, candidates, 1.0)
    for bad in (0.0, -1e-3, math.nan):
        with pytest.raises(ConfigError, match='T_q_min'):
            d.largest_feasible_K(TABLE1, candidates, bad)


def test_fig5_fig6_trends():
    # III.C: the peak at omega_0 falls and the optimal omega_q rises as K grows.
    for R0 in (0.2, 0.5, 1.0, 2.0, 5.0):
        omega_a = d.anti_resonance(R0 / (1 + R0), 1.0)
        K = np.linspace(1.1, 20, 100)
        peak = [d.fixed_point_peak(omega_a, k * R0, R0) for k in K]
        omega_q = [1 / d.optimal_observer_time_constant(omega_a, k * R0, R0) for k in K]
        assert np.all(np.diff(peak) < 0) and np.all(np.diff(omega_q) > 0)
    assert d.fixed_point_peak(1.0, 0.5, 0.5) == math.inf


@pytest.mark.parametrize('kwargs, field', [
    ({'K': -1.0}, 'control.K'),
    ({'K': math.nan}, 'control.K'),
    ({'K': 'five'}, 'control.K'),
    ({'b': 1.5}, 'control.b'),
    ({'b': -0.1}, 'control.b'),
    ({'b': math.inf}, 'control.b'),
    ({'T_q': -1e-3}, 'control.T_q'),
    ({'T_q': 0.0}, 'control.T_q'),
    ({'omega_q_ratio': 0.0}, 'control.omega_q_ratio'),
    ({'T_omega': -1.0}, 'control.T_omega'),
    ({'K_p': -0.1}, 'control.K_p'),
    ({'K_i': math.inf}, 'control.K_i'),
    ({'integral_ratio': 0.0}, 'control.integral_ratio'),
])
def test_design_validation(kwargs, field):
    args = {'K': 5.0, **kwargs}
    with pytest.raises(ConfigError) as error:
        d.design(TABLE1, **args)
    assert str(error.value).startswith(field)
    assert repr(kwargs[list(kwargs)[0]]) in str(error.value)
