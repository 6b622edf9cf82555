"""srrc-rig with a one-stage controller ('pid'): no observer node, recorded, equal to core."""

import helpers
import numpy as np
import pytest
import yaml

from srrc_ros.analysis.loading import load_run
from srrc_ros.core.config import load_experiment
from srrc_ros.core.simulation import simulate

pytestmark = pytest.mark.ros


def test_srrc_rig_runs_a_one_stage_controller_without_the_observer_node(tmp_path, run_module):
    document = yaml.safe_load((helpers.REPO_ROOT / 'config' / 'table1_pid.yaml').read_text())
    document['/**/drive']['ros__parameters'].update(duration=0.2)
    document['/**/disturbance_injector']['ros__parameters']['disturbance']['start'] = 0.1
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(document))
    bag = tmp_path / 'bag'
    result = run_module('srrc_ros.tools.rig', '--params', params, '--bag', bag, timeout=120)
    assert result.returncode == 0, result.stdout
    first = next(line for line in result.stdout.splitlines() if line.startswith('srrc-rig: '))
    assert first.startswith('srrc-rig: recorder, speed_controller, disturbance_injector, '
                            'drive in /rig'), first
    assert '[disturbance_observer]' not in result.stdout
    assert 'design: PID on omega_M K_p=0.591933' in result.stdout  # the file's gains

    run = load_run(bag)
    expected = simulate(load_experiment(params))
    assert run.t.size == expected.t.size == 201
    for name in ('theta_M', 'theta_L', 'omega_M', 'omega_L', 'T_M', 'T_L'):
        np.testing.assert_array_equal(getattr(run, name), getattr(expected, name),
                                      err_msg=name)  # the graph is the core, bit for bit
    assert np.all(np.isnan(run.T_M_ref)) and np.all(np.isnan(run.T_d_hat))
    assert run.designs and all(d.get('K_d') is not None for d in run.designs.values())
