"""srrc-rig: exit status when the configuration or a node fails; single-process mode."""

import os
from pathlib import Path

import helpers
import pytest
import yaml

pytestmark = pytest.mark.ros
TABLE1 = helpers.REPO_ROOT / 'config' / 'table1_slow_rrc.yaml'


def params(tmp_path, edit):
    """The Table I file edited by ``edit(document)``."""
    document = yaml.safe_load(TABLE1.read_text())
    edit(document)
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(document))
    return path


def test_invalid_file_exits_2_naming_the_value(tmp_path, run_module):
    path = params(tmp_path, lambda d: d['/**']['ros__parameters']['rig'].update(K_s=0.0))
    result = run_module('srrc_ros.tools.rig', '--params', path, timeout=60)
    assert result.returncode == 2
    assert 'K_s must be > 0, got 0.0' in result.stdout


def test_a_failing_node_fails_the_run(tmp_path, run_module):
    path = params(tmp_path, lambda d: d['/**/speed_controller']['ros__parameters'].update(
        reference_source='joystick'))
    result = run_module('srrc_ros.tools.rig', '--params', path, '--duration', '0.2',
                        timeout=120)
    assert result.returncode == 1, result.stdout
    assert 'speed_controller failed' in result.stdout
    assert "reference_source must be 'profile' or 'topic', got 'joystick'" in result.stdout


def test_single_process_run_finishes(tmp_path, run_module):
    path = params(tmp_path, lambda d: None)
    result = run_module('srrc_ros.tools.rig', '--params', path, '--duration', '0.2',
                        '--single-process', timeout=120)
    assert result.returncode == 0, result.stdout
    assert 'run finished after 201 samples' in result.stdout


def test_single_process_run_records_every_sample_in_a_separate_recorder(tmp_path, run_module):
    from srrc_ros.bag.reader import Bag
    path = params(tmp_path, lambda d: None)
    bag = tmp_path / 'bag'
    result = run_module('srrc_ros.tools.rig', '--params', path, '--duration', '0.2',
                        '--single-process', '--bag', bag, timeout=120)
    assert result.returncode == 0, result.stdout
    assert '[recorder]' in result.stdout  # its own process, relayed by the launcher
    recorded = Bag(bag)
    for topic in ('joint_states', 'torque_reference', 'motor_torque_command',
                  'load_torque_command'):
        assert recorded.topics[f'/rig/{topic}'].count == 201, topic


def scheduling_policies(module, namespace):
    """SCHED_* policy of every thread of the running ``module`` node in ``namespace``."""
    for proc in Path('/proc').iterdir():
        try:
            argv = (proc / 'cmdline').read_bytes().split(b'\0')
        except OSError:
            continue
        if module.encode() in argv and f'__ns:={namespace}'.encode() in argv:
            return {int((task / 'stat').read_text().rsplit(')', 1)[1].split()[38])
                    for task in (proc / 'task').iterdir()}
    return None


def test_rt_priority_puts_the_control_nodes_under_sched_fifo(tmp_path, start_module_process):
    from srrc_ros.tools.rig import fifo_allowed
    if not fifo_allowed(10):
        pytest.skip('SCHED_FIFO is not allowed on this machine')
    rig = start_module_process('srrc_ros.tools.rig', '--params', TABLE1, '--mode', 'realtime',
                               '--duration', '30', '--namespace', 'rt_rig', '--rt-priority',
                               '10', '--bag', tmp_path / 'bag')
    try:
        assert helpers.wait_for_output(rig, 'progress: sample', timeout=60), \
            helpers.process_output(rig)
        assert 'SCHED_FIFO priority 10' in helpers.process_output(rig)
        for node in ('drive', 'speed_controller', 'disturbance_observer',
                     'disturbance_injector'):
            assert scheduling_policies(f'srrc_ros.nodes.{node}', '/rt_rig') == {
                os.SCHED_FIFO}, node
        assert scheduling_policies('srrc_ros.nodes.recorder', '/rt_rig') == {os.SCHED_OTHER}
    finally:
        helpers.stop_process(rig)
