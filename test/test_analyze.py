"""srrc-analyze on synthetic bags written with BagWriter (no ROS graph)."""

import json
import math

import numpy as np
from numpy.testing import assert_allclose
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from srrc_ros.analysis import metrics as analysis_metrics
from srrc_ros.analysis import plots as analysis_plots
from srrc_ros.analysis import report
from srrc_ros.bag.writer import BagWriter
from srrc_ros.core import metrics
from srrc_ros.core.design import resonance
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
    omega_r0 = resonance(RIG['rig.J_M0'], RIG['rig.J_L'], RIG['rig.K_s'])  # default cutoff
    assert_allclose(result['T_M_hf_cutoff_hz'], omega_r0 / (2 * math.pi))
    assert_allclose(result['T_M_hf_rms'],
                    metrics.high_frequency_rms(sig['t'], sig['T_M'], omega_r0 / (2 * math.pi)),
                    rtol=1e-6)
    above_100_hz = analyze.analyze_bag(path, hf_cutoff=100.0)['T_M_hf_rms']
    assert_allclose(above_100_hz, 0.05 / math.sqrt(2), rtol=0.1)  # the 200 Hz ripple alone
    assert result['time_in_saturation_s'] == 0.0
    plots = analysis_plots.plot_runs({'a': result, 'b': result}, tmp_path / 'plots')
    assert all(p.endswith('.png') for p in plots)
    table = report.summary_table({'a': result, 'b': result})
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
    assert analysis_plots.plot_runs({'m': result}, tmp_path / 'p')[-1].endswith('bode.png')


def diagnostic_array(name, level, message, values):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    status = DiagnosticStatus(level=level, name=name, message=message,
                              values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    return serialize_message(DiagnosticArray(status=[status]))


@pytest.fixture(scope='module')
def tripped_bag(tmp_path_factory):
    """A 2 s run whose drive misses 2 deadlines at 0.5 s and trips its watchdog at 1.0 s."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from std_msgs.msg import String
    t = np.arange(0, 2.0, T_S)
    n = t.size
    omega = np.where(t >= 0.2, 10.0, 0.0)
    path = write_run(tmp_path_factory.mktemp('bags') / 'tripped', t, omega, omega, omega,
                     np.zeros(n), np.zeros(n))
    ages = np.ones(n)
    ages[0] = -1                 # before the first command
    ages[500:502] = (2, 3)       # two missed deadlines: the command of sample 499 held
    ages[1000:1101] = -1         # watchdog: zero torque until commands are back
    drive = '/rig/drive: loop'
    reports = [  # (log time [s after the first sample], level, message, values)
        (0.3, DiagnosticStatus.OK, 'OK', {'total missed': 0, 'missed': 0}),
        (0.6, DiagnosticStatus.WARN, '2 deadline misses', {'total missed': 2, 'missed': 2,
                                                           'miss_ratio': 0.006}),
        (1.05, DiagnosticStatus.ERROR, 'watchdog: no fresh motor_torque_command for 20 ms',
         {'total missed': 2, 'missed': 0, 'total watchdog trips': 1}),
        (1.5, DiagnosticStatus.OK, 'OK', {'total missed': 2, 'missed': 0,
                                          'total watchdog trips': 1})]
    with BagWriter(str(path) + '_diag') as bag:
        for topic, kind in (('/rig/joint_states', 'sensor_msgs/msg/JointState'),
                            ('/rig/applied_command', 'sensor_msgs/msg/JointState'),
                            ('/rig/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
                            ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray'),
                            ('/rig/design', 'std_msgs/msg/String')):
            bag.add_topic(topic, kind)
        bag.add_metadata('params:/rig/drive', {k: json.dumps(v) for k, v in RIG.items()})
        design = {'node': 'disturbance_observer', 'stamp_ns': None, 'K': 2.368,
                  'T_q': 4.0e-3, 'alpha': 1.5, 'T_M_max': 3.84}
        bag.write('/rig/design', serialize_message(String(data=json.dumps(design))),
                  int(100e9))
        reported = iter(reports)
        pending = next(reported)
        for k, tk in enumerate(t):
            ns = int(round((100 + tk) * 1e9))
            bag.write('/rig/joint_states', js(100 + tk, ['motor', 'load'], [0.0, 0.0],
                                              [omega[k], omega[k]], [0.0, 0.0]), ns)
            bag.write('/rig/applied_command', js(100 + tk, ['motor', 'load'],
                                                 [ages[k], ages[k]], [], [0.0, 0.0]), ns)
            if pending and tk >= pending[0]:
                bag.write('/rig/diagnostics', diagnostic_array(drive, *pending[1:]), ns + 1)
                pending = next(reported, None)
        bag.write('/diagnostics', diagnostic_array(  # an old bag's recorder report
            '/rig/recorder', DiagnosticStatus.WARN, 'recording (gaps seen)',
            {'messages /rig/joint_states': n, 'dropped /rig/joint_states': 3}), int(101.9e9))
    return str(path) + '_diag', t, ages


def test_diagnostics_and_applied_commands_are_counted_and_marked(tripped_bag, tmp_path):
    path, t, ages = tripped_bag
    result = analyze.analyze_bag(path)
    events = result['events']
    assert events['diagnostics_recorded']
    counts = events['counts']
    assert (counts['misses'], counts['watchdog'], counts['drops']) == (2, 1, 3)
    assert counts['supervisor'] == 0
    applied = events['applied']
    motor = ages
    assert applied['held_samples'] == int(np.count_nonzero(motor >= 2)) == 2
    assert applied['zero_torque_samples'] == int(np.count_nonzero(motor[1:] < 0)) == 101
    assert applied['max_age'] == 3
    assert_allclose(applied['zero_torque_spans'], [(t[1000], t[1100])])
    assert_allclose(applied['held_spans'], [(t[500], t[501])])
    levels = [(e['level'], round(e['t_s'], 2)) for e in events['episodes']]
    assert ('ERROR', 1.05) in levels and ('WARN', 0.6) in levels
    row = analysis_metrics.summary_row('tripped', result)
    assert (row['watchdog trips'], row['misses'], row['zero-torque samples']) == (1, 2, 101)
    assert 'watchdog trips' in report.summary_table({'tripped': result})
    [time_png] = analysis_plots.plot_runs({'tripped': result}, tmp_path)
    assert time_png.endswith('time.png')


def test_design_topic_replaces_the_derivation(tripped_bag, step_bag):
    path, _, _ = tripped_bag
    with_topic = analyze.analyze_bag(path)['params']
    assert with_topic['design_source'] == analysis_metrics.DESIGN_SOURCE_TOPIC
    assert (with_topic['T_q'], with_topic['K'], with_topic['alpha']) == (4.0e-3, 2.368, 1.5)
    derived = analyze.analyze_bag(step_bag[0])['params']
    assert derived['design_source'] == analysis_metrics.DESIGN_SOURCE_DERIVED
    omega_a = math.sqrt(RIG['rig.K_s'] / RIG['rig.J_L'])  # T_q = 1/(omega_q_ratio omega_a)
    assert_allclose(derived['T_q'], 1 / (RIG['control.omega_q_ratio'] * omega_a), rtol=1e-9)


def test_progress_is_reported_on_long_bags(tmp_path, capsys):
    n = 4000
    t = np.arange(n) * T_S
    omega = np.where(t >= 0.2, 10.0, 0.0)
    long_bag = write_run(tmp_path / 'long', t, omega, omega, omega, np.zeros(n), np.zeros(n))
    assert analyze.main([str(long_bag)]) == 0
    err = capsys.readouterr().err
    assert 's recorded' in err and 'metrics computed' in err
    short_bag = write_run(tmp_path / 'short', t[:500], omega[:500], omega[:500], omega[:500],
                          np.zeros(500), np.zeros(500))
    assert analyze.main([str(short_bag)]) == 0
    assert 'metrics computed' not in capsys.readouterr().err


def test_bode_plot_is_in_rad_per_s_with_phase(tmp_path):
    from scipy import signal
    n = 4096
    t = np.arange(n) * T_S
    prbs = np.repeat(np.where(np.random.default_rng(5).random(n // 4) > 0.5, 1.0, -1.0), 4)
    b, a = signal.butter(1, 30.0, fs=1 / T_S)
    omega_L = signal.lfilter(b, a, prbs)
    path = write_run(tmp_path / 'mseq', t, np.zeros(n), omega_L, omega_L, prbs, np.zeros(n),
                     dict(RIG, **{'reference.type': 'msequence'}))
    fr = analyze.analyze_bag(path)['frequency_responses']['omega_L/T_M_ref']
    assert_allclose(fr['omega_rad_s'], 2 * np.pi * np.asarray(fr['f_hz']))
    f = np.asarray(fr['f_hz'])
    good = (np.asarray(fr['coherence']) > 0.98) & (f > 1) & (f < 100)
    _, h = signal.freqz(b, a, worN=f[good], fs=1 / T_S)
    assert_allclose(np.asarray(fr['phase_rad'])[good], np.angle(h), atol=0.05)
    assert len(fr['analytic_eq10_phase_rad']) == len(fr['f_hz'])
