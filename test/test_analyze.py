"""srrc-analyze on synthetic bags written with BagWriter (no ROS graph)."""

import json
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from srrc_ros.bag.writer import BagWriter
from srrc_ros.core import metrics
from srrc_ros.tools import analyze

T_S = 1e-3
RIG = {'rig.J_M0': 4.016e-3, 'rig.J_L': 2.921e-3, 'rig.K_s': 39.21, 'rig.T_M_max': 3.84,
       'control.K': 2.368, 'control.omega_q_ratio': 1.7}


def js(stamp_s, names, position=(), velocity=(), effort=()):
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity),
                     effort=list(effort))
    msg.header.stamp.sec = int(stamp_s)
    msg.header.stamp.nanosec = int(round((stamp_s % 1) * 1e9))
    return serialize_message(msg)


def write_run(path, t, omega_ref, omega_L, omega_M, T_M, T_L, params=RIG):
    topics = ['joint_states', 'speed_reference', 'motor_torque_command', 'torque_reference',
              'load_torque_command']
    with BagWriter(path) as bag:
        for name in topics:
            bag.add_topic('/rig/' + name, 'sensor_msgs/msg/JointState')
        bag.add_metadata('params:/rig/drive', {k: json.dumps(v) for k, v in params.items()})
        theta_M = np.cumsum(omega_M) * T_S
        theta_L = np.cumsum(omega_L) * T_S
        for k, tk in enumerate(t):
            ns = int(round((100 + tk) * 1e9))
            bag.write('/rig/joint_states', js(100 + tk, ['motor', 'load'],
                                              [theta_M[k], theta_L[k]],
                                              [omega_M[k], omega_L[k]], [T_M[k], T_L[k]]), ns)
            bag.write('/rig/speed_reference', js(100 + tk, ['motor'], velocity=[omega_ref[k]]),
                      ns)
            bag.write('/rig/motor_torque_command', js(100 + tk, ['motor'], effort=[T_M[k]]), ns)
            bag.write('/rig/torque_reference', js(100 + tk, ['motor'], effort=[T_M[k]]), ns)
            bag.write('/rig/load_torque_command', js(100 + tk, ['load'], effort=[T_L[k]]), ns)
    return path


def step2(t, zeta, wn):
    t = np.clip(t, 0, None)
    wd = wn * math.sqrt(1 - zeta ** 2)
    y = 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta ** 2) * np.sin(wd * t + math.acos(zeta))
    return np.where(t > 0, y, 0.0)


@pytest.fixture(scope='module')
def step_bag(tmp_path_factory):
    t = np.arange(0, 2.0, T_S)
    omega_ref = np.where(t >= 0.2, 10.0, 0.0)
    omega_L = 10 * step2(t - 0.2, 0.4, 40.0)
    s = np.clip(t - 1.2, 0, None)
    omega_L = omega_L - 1.5 * (s / 0.04) * np.exp(1 - s / 0.04)   # load-step dip
    omega_M = 10 * step2(t - 0.2, 0.6, 50.0)
    u = np.clip(t - 0.2, 0, None) / 0.05
    T_M = 3 * u * np.exp(1 - u) + 0.05 * np.sin(2 * np.pi * 200 * t)
    T_L = np.where(t >= 1.2, 1.0, 0.0)
    path = write_run(tmp_path_factory.mktemp('bags') / 'step_run', t, omega_ref, omega_L,
                     omega_M, T_M, T_L)
    return path, dict(t=t, omega_L=omega_L, omega_M=omega_M, T_M=T_M)


def test_analyze_step_run(step_bag, tmp_path):
    path, sig = step_bag
    result = analyze.analyze_bag(path)
    assert result['params']['K_s'] == RIG['rig.K_s']
    [ref_step] = result['reference_steps']
    assert_allclose(ref_step['t_step_s'], 0.2, atol=1e-9)
    expected = metrics.step_metrics(sig['t'], sig['omega_L'], 0.0, 10.0, 0.2, 0.02, t_end=1.2)
    for key, value in expected.items():
        assert_allclose(ref_step['omega_L'][key], value, rtol=1e-6, atol=1e-6)
    assert_allclose(ref_step['omega_L']['overshoot_pct'],
                    100 * math.exp(-0.4 * math.pi / math.sqrt(1 - 0.16)), rtol=2e-3)
    [load_step] = result['load_steps']
    assert_allclose(load_step['omega_L']['dip'], -1.5, rtol=1e-2)
    assert_allclose(result['T_M_hf_rms'], metrics.high_frequency_rms(sig['t'], sig['T_M'], 100.0),
                    rtol=1e-6)
    assert_allclose(result['T_M_hf_rms'], 0.05 / math.sqrt(2), rtol=0.1)
    assert result['time_in_saturation_s'] == 0.0
    plots = analyze.plot_runs({'a': result, 'b': result}, tmp_path / 'plots')
    assert all(p.endswith('.png') for p in plots)
    table = analyze.markdown_table({'a': result, 'b': result})
    assert table.count('\n') == 3 and 'overshoot' in table


def test_analyze_cli_json(step_bag, capsys):
    path, _ = step_bag
    assert analyze.main([str(path), str(path), '--json']) == 0
    data = json.loads(capsys.readouterr().out)
    assert len(data) == 2
    assert all(r['reference_steps'] for r in data.values())


def test_msequence_frequency_response(tmp_path):
    # A known discrete filter from T_M' to omega_L: the estimate must match it.
    from scipy import signal
    rng = np.random.default_rng(3)
    n = 8192
    t = np.arange(n) * T_S
    prbs = np.repeat(np.where(rng.random(n // 4) > 0.5, 1.0, -1.0), 4)[:n]
    b, a = signal.butter(2, 60.0, fs=1 / T_S)
    omega_L = signal.lfilter(b, a, prbs)
    zeros = np.zeros(n)
    path = write_run(tmp_path / 'mseq', t, zeros, omega_L, omega_L, prbs, zeros,
                     dict(RIG, **{'reference.type': 'msequence'}))
    result = analyze.analyze_bag(path)
    fr = result['frequency_responses']['omega_L/T_M_ref']
    f = np.asarray(fr['f_hz'])
    good = (np.asarray(fr['coherence']) > 0.98) & (f > 1) & (f < 100)
    _, h = signal.freqz(b, a, worN=f[good], fs=1 / T_S)
    assert_allclose(np.asarray(fr['mag'])[good], np.abs(h), rtol=0.05)
    assert 'analytic_eq10_mag' in fr
    assert analyze.plot_runs({'m': result}, tmp_path / 'p')[-1].endswith('bode.png')
