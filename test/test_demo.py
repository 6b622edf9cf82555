"""The main job: the shortened demo runs end to end and produces every report artifact."""

import json
import math

import helpers
import pytest

from srrc_ros.core.config import load_experiment
from srrc_ros.core.design import anti_resonance, optimal_observer_time_constant

CONFIG = helpers.REPO_ROOT / 'config'
TABLE1 = {  # controller: (K, omega_q/omega_a, K_p, K_i), Table I of the paper
    'dob': (0.0, 2.0, 0.804, 26.6),
    'fast_rrc': (3.025, 3.0, 0.435, 14.26),
    'slow_rrc': (2.368, 1.7, 0.535, 17.71),
}


@pytest.mark.parametrize('controller', sorted(TABLE1))
def test_table1_configs_match_the_paper(controller):
    experiment = load_experiment(CONFIG / f'table1_{controller}.yaml')
    design = experiment.control.design(experiment.rig)
    K, ratio, K_p, K_i = TABLE1[controller]
    assert (round(design.omega_a, 1), round(design.omega_r0, 1)) == (115.9, 152.3)
    assert (round(design.R0, 4), round(design.H0, 3)) == (0.7273, 1.314)
    assert design.K == K and round(design.omega_q / design.omega_a, 1) == ratio
    assert (design.K_p, design.K_i, design.b) == (K_p, K_i, 0.0)
    assert experiment.rig.T_M_max == 3.84 and experiment.rig.T_s == 0.001
    assert experiment.reference.amplitude == 10.0 and experiment.reference.start == 0.0
    assert experiment.disturbance.amplitude == 2.0


def test_slow_rrc_observer_speed_is_eq15():
    experiment = load_experiment(CONFIG / 'table1_slow_rrc.yaml')
    rig = experiment.rig
    R0 = rig.J_L / rig.J_M0
    omega_q = 1.0 / optimal_observer_time_constant(anti_resonance(rig.J_L, rig.K_s),
                                                   2.368 * R0, R0)
    assert round(omega_q / anti_resonance(rig.J_L, rig.K_s), 1) == 1.7


@pytest.mark.parametrize('R0', ['0.2', '1', '5'])
def test_fig7_configs_are_normalized_with_the_papers_conditions(R0):
    experiment = load_experiment(CONFIG / f'fig7_r0_{R0}.yaml')
    rig = experiment.rig
    assert math.isclose(rig.J_M0 + rig.J_L, 1.0) and rig.K_s == 1.0
    assert math.isclose(rig.J_L / rig.J_M0, float(R0))
    assert rig.backlash == 0.01 and rig.T_M_max == 1.2
    assert experiment.control.K == 5.0 and experiment.control.b == 0.5
    errors = [abs(f - 1.0) for f in experiment.plant_error.values()]
    assert errors and all(0.1 <= e <= 0.2 for e in errors)
    assert (experiment.reference.start, experiment.reference.amplitude) == (5.0, 1.0)
    assert (experiment.disturbance.start, experiment.disturbance.amplitude) == (25.0, -0.5)


@pytest.mark.ros
@pytest.mark.slow
def test_quick_demo_writes_every_artifact(tmp_path, run_module):
    out, bags = tmp_path / 'report', tmp_path / 'bags'
    result = run_module('srrc_ros.tools.demo', '--quick', '--out', out, '--bags', bags,
                        timeout=1500)
    assert result.returncode == 0, result.stdout[-5000:]
    for figure in ('fig9_time.png', 'fig7_time.png', 'frequency_responses.png',
                   'monte_carlo.png', 'fig5.png', 'fig6.png'):
        assert (out / figure).stat().st_size > 10_000, figure
    report = (out / 'report.md').read_text()
    for section in ('Verdict, claim by claim', 'Table I rig', 'Frequency responses',
                    'Fig. 7', 'Monte Carlo', 'Design charts'):
        assert section in report
    summary = json.loads((out / 'metrics.json').read_text())
    assert len(summary['claims']) == 4
    assert {'table1_dob', 'table1_fast_rrc', 'table1_slow_rrc', 'fig7_r0_0.2', 'fig7_r0_1',
            'fig7_r0_5'} <= set(summary['runs'])
    for run in ('table1_dob', 'table1_fast_rrc', 'table1_slow_rrc'):
        assert (bags / run / 'metadata.yaml').is_file()
        assert (bags / run / f'{run}_0.mcap').is_file()
    assert 'report:' in result.stdout and 'REPRODUCED' in result.stdout
