"""Bags of real suite runs (srrc-rig --bag): read back, replayed, analysed (issue 5).

Every run here is lockstep with every node in its own process, as ``srrc-rig`` starts them.
"""

import json
import math

import helpers
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from ros_probe import TopicProbe
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState

import srrc_ros
from srrc_ros.analysis import loading
from srrc_ros.analysis import metrics as analysis_metrics
from srrc_ros.bag import reader
from srrc_ros.core.config import load_experiment
from srrc_ros.core.simulation import simulate

pytestmark = pytest.mark.ros

CONFIG = helpers.REPO_ROOT / 'config'
SAMPLE_TOPICS = ['/rig/joint_states', '/rig/motor_torque_command', '/rig/torque_reference',
                 '/rig/disturbance_estimate', '/rig/load_torque_command',
                 '/rig/speed_reference', '/rig/applied_command', '/rig/clock']
NODES = ['/rig/drive', '/rig/speed_controller', '/rig/disturbance_observer',
         '/rig/disturbance_injector']
SHORT_S = 0.3


def record(params, bag, duration=None, timeout=120):
    """Run the suite once with ``srrc-rig --bag``; return the rig's output."""
    args = ['--params', params, '--bag', bag, '--mode', 'lockstep', '--quiet']
    if duration is not None:
        args += ['--duration', duration]
    result = helpers.run_module('srrc_ros.tools.rig', *args, timeout=timeout,
                                env=helpers.make_ros_env())
    assert result.returncode == 0, result.stdout
    return result.stdout


def stamp_of(msg):
    """Sample time of a decoded JointState or Clock, integer ns (any reader's classes)."""
    stamp = msg.clock if hasattr(msg, 'clock') else msg.header.stamp
    return stamp.sec * 10**9 + getattr(stamp, 'nanosec', getattr(stamp, 'nsec', None))




@pytest.fixture(scope='module')
def short_bag(tmp_path_factory):
    """A 0.3 s slow-RRC suite run recorded by srrc-rig: ``(bag dir, params file)``."""
    params = CONFIG / 'table1_slow_rrc.yaml'
    bag = tmp_path_factory.mktemp('suite') / 'short'
    record(params, bag, SHORT_S)
    return bag, params


def test_suite_bag_read_back_by_two_readers(short_bag):
    bag, params = short_bag
    experiment = load_experiment(params)
    n = int(round(SHORT_S / experiment.rig.T_s)) + 1
    expected = [k * experiment.rig.period_ns for k in range(n)]

    # Reader 1: rosbags AnyReader on the bag directory, every message decoded.
    by_rosbags = {}
    designs = {}
    with AnyReader([bag]) as anyreader:
        for conn, _, raw in anyreader.messages():
            msg, excess = helpers.rosbags_deserialize(anyreader, raw, conn.msgtype)
            assert excess in (0, 8), conn.topic
            if conn.topic in SAMPLE_TOPICS:
                by_rosbags.setdefault(conn.topic, []).append(stamp_of(msg))
            elif conn.topic == '/rig/design':
                assert conn.msgtype == 'std_msgs/msg/String'
                designs.setdefault('rosbags', []).append(json.loads(msg.data))

    # Reader 2: the mcap-ros2-support decoder through mcap's indexed reader.
    by_mcap = {}
    with open(reader.find_mcap(bag), 'rb') as stream:
        mreader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert mreader.get_header().profile == 'ros2'
        meta = {m.name: m.metadata for m in mreader.iter_metadata()}
        decoded_count = 0
        for _, channel, _, decoded in mreader.iter_decoded_messages():
            decoded_count += 1
            if channel.topic in SAMPLE_TOPICS:
                by_mcap.setdefault(channel.topic, []).append(stamp_of(decoded))
            elif channel.topic == '/rig/design':
                designs.setdefault('mcap', []).append(json.loads(decoded.data))
        total = sum(mreader.get_summary().statistics.channel_message_counts.values())
    assert decoded_count == total

    assert by_mcap == by_rosbags
    for topic in SAMPLE_TOPICS:
        stamps = by_rosbags[topic]
        # Zero lost: every sample exactly once (a re-sent sample may add a repeat).
        assert sorted(set(stamps)) == expected, (topic, len(set(stamps)), n)
        assert stamps == sorted(stamps), topic
    # The bag explains itself: every node's parameters, the resolved design of both
    # controllers (latched, sent before the recorder matched), the package version.
    for node in NODES:
        assert 'params:' + node in meta, sorted(meta)
    assert json.loads(meta['srrc_ros.expected']['nodes']) == sorted(NODES)
    assert designs['rosbags'] == designs['mcap']
    by_node = {d['node']: d for d in designs['mcap']}
    assert sorted(by_node) == ['disturbance_observer', 'speed_controller']
    resolved = experiment.control.design(experiment.rig)   # computed here, independently
    for record in by_node.values():
        assert record['K'] == resolved.K and record['T_q'] == resolved.T_q
        assert record['K_p'] == resolved.K_p and record['K_i'] == resolved.K_i
    explained = reader.info(bag)['explained']
    assert explained['checked'] and explained['missing'] == [], explained
    ours = reader.read_bag(bag)
    assert ours.params['/rig/drive']['rig.K_s'] == experiment.rig.K_s
    assert ours.params['/rig/disturbance_observer']['control.K'] == experiment.control.K
    assert ours.params['/rig/speed_controller']['reference.type'] == 'step'
    assert ours.params['/rig/disturbance_injector']['disturbance.amplitude'] == 2.0
    assert meta['srrc_ros']['version'] == srrc_ros.__version__


def estimates_by_stamp(messages):
    """``{stamp ns: effort[0]}`` of JointStates, checking repeats carry the same value."""
    out = {}
    for msg in messages:
        stamp, value = stamp_of(msg), msg.effort[0]
        assert out.setdefault(stamp, value) == value
    return out


def get_parameter(probe, node, name):
    """A parameter's value as the running node holds it (its get_parameters service)."""
    from rcl_interfaces.srv import GetParameters

    from srrc_ros.nodes.recorder import parameter_value
    client = probe.node.create_client(GetParameters, f'{node}/get_parameters')
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(GetParameters.Request(names=[name]))
    assert probe.spin_until(future.done, 10)
    return parameter_value(future.result().values[0])


def replay_into_observer(start_module_process, bag, params, namespace, extra=()):
    """Start a fresh disturbance_observer in ``namespace``, replay its inputs into it.

    :returns: ``{stamp ns: T_d_hat}`` it published, and its stored ``control.T_q``.
    """
    topic = f'{namespace}/disturbance_estimate'
    probe = TopicProbe({topic: JointState}, name='replay_probe')
    try:
        observer = start_module_process(
            'srrc_ros.nodes.disturbance_observer', '--ros-args', '-r', f'__ns:={namespace}',
            '--params-file', params, '-p', 'use_sim_time:=true', *extra)
        assert probe.spin_until(lambda: probe.node.count_publishers(topic) > 0, 30), (
            helpers.process_output(observer))
        probe.spin_for(0.3)   # let the probe's reliable subscription match
        t_q = get_parameter(probe, f'{namespace}/disturbance_observer', 'control.T_q')
        # Lockstep replay: sample by sample, each after the observer answered the one before
        # (timed replay reproduces the recording's bursts and can overrun the observer's
        # depth-10 subscriptions). The recorded /clock goes along, so the observer's sim
        # time is the run's.
        replayer = start_module_process(
            'srrc_ros.tools.replay', bag, '--quiet', '--wait', '20', '--clock-hz', '0',
            '--lockstep', topic,
            '--topics', '/rig/joint_states', '/rig/torque_reference', '/clock',
            '--remap', f'/rig/joint_states:={namespace}/joint_states',
            f'/rig/torque_reference:={namespace}/torque_reference', '/rig/clock:=/clock')
        assert probe.spin_until(lambda: replayer.poll() is not None, 60)
        assert replayer.returncode == 0, helpers.process_output(replayer)
        assert 'published' in helpers.process_output(replayer)
        probe.spin_for(0.3)
        return estimates_by_stamp(probe.messages[topic]), t_q
    finally:
        probe.close()


def test_replay_into_fresh_observer_reproduces_estimate(short_bag, start_module_process):
    bag, params = short_bag
    recorded = estimates_by_stamp(
        m for _, _, m in reader.read_bag(bag).messages('/rig/disturbance_estimate'))
    replayed, t_q = replay_into_observer(start_module_process, bag, params, '/replay')
    assert t_q == 'auto'
    assert sorted(replayed) == sorted(recorded)
    # Same inputs, same core block: bit-identical, sample for sample.
    assert [replayed[s] for s in sorted(recorded)] == [recorded[s] for s in sorted(recorded)]
    assert max(abs(v) for v in recorded.values()) > 0.1

    # The point of replay: another T_q on the same recorded run. control.T_q lives under
    # /** in the file, so -p wins over it (rcl lets only node-specific file keys beat -p).
    retuned, t_q = replay_into_observer(start_module_process, bag, params, '/replay_tq',
                                        ('-p', 'control.T_q:=0.01'))
    assert t_q == 0.01
    assert sorted(retuned) == sorted(recorded)
    diff = max(abs(retuned[s] - recorded[s]) for s in recorded)
    assert diff > 1e-3, diff


def compare(a, b, path=''):
    """Assert two metric trees agree (floats to 1e-12 relative; NaN equals NaN)."""
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for key in a:
            compare(a[key], b[key], f'{path}.{key}')
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            compare(x, y, f'{path}[{i}]')
    elif isinstance(a, float) or isinstance(b, float):
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(
            a, b, rel_tol=1e-12, abs_tol=1e-15), (path, a, b)
    else:
        assert a == b, (path, a, b)


# Two of the three 40 s Fig. 7 runs are marked slow: they take the same path as fig7_r0_1.
FULL_RUNS = ['table1_dob', 'table1_fast_rrc', 'table1_slow_rrc', 'fig7_r0_1',
             pytest.param('fig7_r0_0.2', marks=pytest.mark.slow),
             pytest.param('fig7_r0_5', marks=pytest.mark.slow)]


@pytest.mark.parametrize('name', FULL_RUNS)
def test_analysis_of_suite_bag_equals_core_simulation(tmp_path, name):
    params = CONFIG / f'{name}.yaml'
    experiment = load_experiment(params)
    bag = tmp_path / name
    record(params, bag)
    run = loading.load_run(bag)
    sim = loading.run_from_simulation(simulate(experiment), experiment)
    # The graph is bit-identical to the core simulation, and so are the aligned arrays.
    assert run['time_base'] == 'stamp'
    assert run['missing'] == dict.fromkeys(run['missing'], 0) and len(run['missing']) == 5
    for key in ('t', 'omega_L', 'omega_M', 'theta_M', 'theta_L', 'omega_ref', 'T_M_ref',
                'T_M_cmd', 'T_d_hat', 'T_L_cmd'):
        np.testing.assert_array_equal(run[key], sim[key], err_msg=key)
    from_bag = analysis_metrics.analyze_run(run)
    from_sim = analysis_metrics.analyze_run(sim)
    for key in ('bag', 'time_base', 'missing'):
        from_bag.pop(key)
        from_sim.pop(key)
    # The bag's parameters also carry the controllers' resolved design (the design topic),
    # which the simulation's lack: those are checked against core.design, the rest compared.
    bag_params, sim_params = from_bag.pop('params'), from_sim.pop('params')
    assert bag_params.pop('design_source') == 'design topic'
    sim_params.pop('design_source')
    compare({k: bag_params[k] for k in sim_params}, sim_params)
    resolved = experiment.control.design(experiment.rig)
    for key in set(bag_params) - set(sim_params):
        assert bag_params[key] == getattr(resolved, key), key
    # Only the bag knows the run's events (diagnostics, applied_command): in lockstep every
    # command is applied at its own sample and nothing trips. (Drops are not asserted: a
    # sample re-sent on a loaded machine draws a repeated, dropped command.)
    events = from_bag.pop('events')
    assert from_sim.pop('events')['diagnostics_recorded'] is False
    assert events['diagnostics_recorded'] is True
    assert (events['counts']['supervisor'], events['counts']['faults']) == (0, 0), events
    assert events['applied']['held_samples'] == 0, events['applied']
    compare(from_bag, from_sim)

    # The events are the configured ones, and the metrics are defined.
    reference, disturbance = experiment.reference, experiment.disturbance
    [ref_step] = from_bag['reference_steps']
    [load_step] = from_bag['load_steps']
    assert ref_step['t_step_s'] == pytest.approx(reference.start)
    assert ref_step['to'] == pytest.approx(reference.offset + reference.amplitude)
    assert ref_step['t_end_s'] == pytest.approx(disturbance.start)
    assert load_step['t_step_s'] == pytest.approx(disturbance.start)
    assert load_step['to'] == pytest.approx(disturbance.amplitude)
    assert load_step['t_end_s'] == pytest.approx(experiment.duration)
    omega_l = ref_step['omega_L']
    assert 0 < omega_l['settling_time_s'] < disturbance.start - reference.start
    assert 0 < omega_l['rise_time_s'] < omega_l['settling_time_s']
    assert math.isfinite(load_step['omega_L']['recovery_time_s'])
    # The load torque pulls omega_L against its direction.
    assert np.sign(load_step['omega_L']['dip']) == -np.sign(disturbance.amplitude)
    print(json.dumps({name: analysis_metrics.summary_row(name, from_bag)}))
