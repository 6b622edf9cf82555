"""The five-controller comparison: verdicts follow the numbers, estimates match the model."""

import math

import helpers
import numpy as np
import pytest

from srrc_ros.analysis import comparison
from srrc_ros.core.config import load_experiment
from srrc_ros.core.controllers import build_controller
from srrc_ros.core.frequency import sampled_loop_response


@pytest.mark.parametrize('judged, other, word', [
    (1.0, 2.0, 'superior'), (2.0, 1.0, 'inferior'), (1.0, 1.05, 'same'), (1.05, 1.0, 'same'),
    (0.0, 0.0, 'same'), (1.0, math.inf, 'superior'), (math.inf, 1.0, 'inferior'),
    (math.inf, math.inf, 'same'), (1.0, 1.2, 'superior'),
])
def test_verdict_rule(judged, other, word):
    assert comparison.verdict(judged, other) == word


def synthetic(seed):
    rng = np.random.default_rng(seed)
    results = {label: {'values': {
        key: float(rng.choice([rng.uniform(0.5, 2.0), math.inf], p=[0.9, 0.1]))
        for key, _ in comparison.METRICS}} for label in comparison.FILES}
    for r in results.values():
        r['values'].update(mc_overshoot_spread='1 [0, 2]', mc_residual_spread='1 [0, 2]')
    return {'variants': 3, 'results': results}


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_the_verdict_table_is_the_numbers_it_prints(seed):
    data = synthetic(seed)
    data['verdicts'] = comparison.verdicts(data['results'])
    lines = comparison.verdict_table(data).splitlines()[2:]
    others = [label for label in comparison.FILES if label != comparison.JUDGED]
    assert len(lines) == len(comparison.METRICS)
    for (key, header), line in zip(comparison.METRICS, lines):
        cells = [c.strip() for c in line.strip('|').split(' | ')]
        assert cells[0] == header.strip()
        judged = data['results'][comparison.JUDGED]['values'][key]
        words = []
        for label, text in zip(others, cells[1:-1]):
            other = data['results'][label]['values'][key]
            word = comparison.verdict(judged, other)
            words.append(word)
            shown = [float(v.replace('–', 'inf')) for v in
                     text.split('(')[1].rstrip(')').split(' vs ')]
            assert text.startswith(word + ' (')
            for value, number in zip(shown, (judged, other)):
                assert value == pytest.approx(number, rel=5e-3) or value == number == math.inf
        holds = 'inferior' not in words
        assert cells[-1] == ('**same or superior**' if holds else '**not**')
        assert data['verdicts'][key]['holds'] == holds
    section = comparison.section(data, 'five.png')
    held = sum(v['holds'] for v in data['verdicts'].values())
    assert f'The claim holds on {held} of {len(comparison.METRICS)} metrics.' in section


def test_one_controller_evaluated_estimates_match_the_sampled_model():
    experiment = load_experiment(helpers.REPO_ROOT / 'config' / 'table1_slow_rrc.yaml')
    result = comparison.evaluate(experiment, variants=3, quick=True)
    values, curves = result['values'], result['curves']
    # The M-sequence estimate at its harmonics is the sampled loop's response there (up to
    # 10 omega_a, the peaks' band; the plant integrates by sub-steps, the model by a ZOH).
    controller = build_controller(experiment.rig, experiment.control)
    for kind, key in (('ref', 'omega_L/omega_ref'), ('load', 'omega_L/T_L')):
        omega = curves[f'{kind}_omega']
        band = omega <= 1159.0
        model = np.abs(sampled_loop_response(omega[band], experiment.rig, experiment.rig,
                                             controller, delay_samples=1)[key])
        np.testing.assert_allclose(curves[f'{kind}_measured'][band], model, rtol=0.01)
    assert values['peak_load'] == pytest.approx(np.max(curves['load_measured'][
        (curves['load_omega'] >= 11.5) & (curves['load_omega'] <= 1159)]), rel=1e-12)
    assert values['mc_unstable_pct'] == 0.0 and math.isfinite(values['delay2_slowest_s'])
    assert 0.0 < values['overload_recovery_s'] < 2.0
