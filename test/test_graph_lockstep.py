"""The ROS graph in lockstep (separate processes) reproduces the core simulation exactly."""

import math

import helpers
import numpy as np
import pytest
from ros_probe import TopicProbe
from sensor_msgs.msg import JointState
import yaml

from srrc_ros.core.config import load_experiment
from srrc_ros.core.simulation import simulate

CONTROLLERS = ('speed_controller', 'disturbance_observer', 'disturbance_injector')

CASES = {
    'dob_K0': {'K': 0.0, 'omega_q_ratio': 2.0, 'K_p': 0.804, 'K_i': 26.6},
    'no_observer_K1': {'K': 1.0},
    'slow_rrc': {'K': 2.368},
}


def write_params(tmp_path, control, delay, duration=0.25):
    """The Table I slow-RRC file with ``control`` overrides, a short run and a delay."""
    document = yaml.safe_load((helpers.REPO_ROOT / 'config' / 'table1_slow_rrc.yaml').read_text())
    document['/**']['ros__parameters']['control'].update(control)
    drive = document['/**/drive']['ros__parameters']
    drive.update(duration=duration, delay_samples=delay)
    drive['sim'] = {'plant_error': {'J_L': 1.1, 'K_s': 0.9}}  # true plant differs
    document['/**/disturbance_injector']['ros__parameters']['disturbance']['start'] = 0.1
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(document))
    return path


@pytest.mark.ros
@pytest.mark.parametrize('delay', [0, 1])
@pytest.mark.parametrize('case', sorted(CASES))
def test_lockstep_graph_equals_core_simulation(tmp_path, start_module_process, case, delay):
    params = write_params(tmp_path, CASES[case], delay)
    experiment = load_experiment(params)
    expected = simulate(experiment)
    n = experiment.num_samples
    topics = {t: JointState for t in ('/rig/joint_states', '/rig/motor_torque_command',
                                      '/rig/torque_reference', '/rig/disturbance_estimate',
                                      '/rig/load_torque_command')}
    probe = TopicProbe(topics)
    try:
        ros_args = ['--ros-args', '-r', '__ns:=/rig', '--params-file', params]
        for node in CONTROLLERS:
            start_module_process(f'srrc_ros.nodes.{node}', *ros_args)
        commands = [t for t in topics if t != '/rig/joint_states']
        assert probe.spin_until(lambda: probe.matched(*commands), timeout=30)
        drive = start_module_process('srrc_ros.nodes.drive', *ros_args,
                                     '-p', f'expected_subscribers:={len(CONTROLLERS) + 1}')
        assert probe.spin_until(
            lambda: all(len(probe.messages[t]) >= n for t in topics), timeout=30), (
            f'graph did not finish: {[(t, len(m)) for t, m in probe.messages.items()]}; '
            'drive output:\n' + helpers.process_output(drive))
        drive.wait(timeout=30)
        assert drive.returncode == 0, helpers.process_output(drive)
    finally:
        probe.close()

    def by_stamp(topic):
        unique = {}
        for msg in probe.messages[topic]:
            unique[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg
        return [unique[k] for k in sorted(unique)]

    states = by_stamp('/rig/joint_states')
    assert len(states) == n
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in states]
    assert stamps == [k * experiment.rig.period_ns for k in range(n)]
    graph = {
        'theta_M': [m.position[0] for m in states], 'theta_L': [m.position[1] for m in states],
        'omega_M': [m.velocity[0] for m in states], 'omega_L': [m.velocity[1] for m in states],
        'T_M': [m.effort[0] for m in by_stamp('/rig/motor_torque_command')],
        'T_M_ref': [m.effort[0] for m in by_stamp('/rig/torque_reference')],
        'T_d_hat': [m.effort[0] for m in by_stamp('/rig/disturbance_estimate')],
        'T_L': [m.effort[0] for m in by_stamp('/rig/load_torque_command')],
    }
    # Tolerance: none. Both run the same core blocks on the same float64 values in the same
    # order, and messages carry float64, so the graph must be bit-identical to the core.
    for name, values in graph.items():
        np.testing.assert_array_equal(np.array(values), getattr(expected, name), err_msg=name)
    applied = [m.effort[0] for m in states[1:]]
    np.testing.assert_array_equal(applied, expected.T_M_applied[:-1])
    assert math.isfinite(expected.omega_L[-1]) and abs(expected.omega_L[-1]) > 1.0


ONE_STAGE = {  # one-stage controllers: the speed_controller node commands T_M itself
    'pid': ('table1_pid.yaml', {}),
    'lq_motor_load': ('table1_lq.yaml', {'lq': {'sensors': 'motor_load'}}),
}


@pytest.mark.ros
@pytest.mark.parametrize('case', sorted(ONE_STAGE))
def test_lockstep_graph_equals_core_for_one_stage_controllers(tmp_path, start_module_process,
                                                              case):
    base, control = ONE_STAGE[case]
    document = yaml.safe_load((helpers.REPO_ROOT / 'config' / base).read_text())
    section = document['/**']['ros__parameters']['control']
    for key, value in control.items():
        section[key].update(value)
    drive = document['/**/drive']['ros__parameters']
    drive.update(duration=0.25, delay_samples=1)
    drive['sim'] = {'plant_error': {'J_L': 1.1, 'K_s': 0.9}}
    document['/**/disturbance_injector']['ros__parameters']['disturbance']['start'] = 0.1
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(document))
    experiment = load_experiment(params)
    assert experiment.control.type == case.split('_')[0]
    expected = simulate(experiment)
    n = experiment.num_samples
    topics = {t: JointState for t in ('/rig/joint_states', '/rig/motor_torque_command',
                                      '/rig/load_torque_command', '/rig/torque_reference')}
    probe = TopicProbe(topics)
    try:
        ros_args = ['--ros-args', '-r', '__ns:=/rig', '--params-file', params]
        for node in ('speed_controller', 'disturbance_injector'):
            start_module_process(f'srrc_ros.nodes.{node}', *ros_args)
        commands = ['/rig/motor_torque_command', '/rig/load_torque_command']
        assert probe.spin_until(lambda: probe.matched(*commands), timeout=30)
        drive = start_module_process('srrc_ros.nodes.drive', *ros_args,
                                     '-p', 'expected_subscribers:=3')
        assert probe.spin_until(
            lambda: all(len(probe.messages[t]) >= n for t in ['/rig/joint_states'] + commands),
            timeout=30), helpers.process_output(drive)
        drive.wait(timeout=30)
        assert drive.returncode == 0, helpers.process_output(drive)
    finally:
        probe.close()
    assert probe.messages['/rig/torque_reference'] == []  # one stage: no T_M' on the wire

    def by_stamp(topic):
        unique = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m
                  for m in probe.messages[topic]}
        return [unique[k] for k in sorted(unique)]

    states = by_stamp('/rig/joint_states')
    assert len(states) == n
    graph = {
        'theta_M': [m.position[0] for m in states], 'theta_L': [m.position[1] for m in states],
        'omega_M': [m.velocity[0] for m in states], 'omega_L': [m.velocity[1] for m in states],
        'T_M': [m.effort[0] for m in by_stamp('/rig/motor_torque_command')],
        'T_L': [m.effort[0] for m in by_stamp('/rig/load_torque_command')],
    }
    for name, values in graph.items():  # bit-identical, as for 'rrc'
        np.testing.assert_array_equal(np.array(values), getattr(expected, name), err_msg=name)
    assert abs(expected.omega_L[-1]) > 1.0 and np.all(np.isfinite(expected.T_M))
