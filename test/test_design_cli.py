"""srrc-design: JSON against core.design.design, the table, the plots, clear errors."""

import json
from pathlib import Path
import subprocess
import sys

from helpers import make_ros_env
from matplotlib import image
import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

from srrc_ros.core.design import design
from srrc_ros.core.rig import RigParams
from srrc_ros.tools import design as cli

REPO = Path(__file__).resolve().parent.parent
TABLE1_FILE = REPO / 'config' / 'table1_slow_rrc.yaml'
REQUIRED = ('omega_a', 'omega_r0', 'R0', 'H0', 'K', 'R', 'omega_r', 'Tq', 'omega_q', 'omega_0',
            'peak_at_omega_0', 'alpha', 'Kp', 'Ki', 'Tq_umida', 'omega_q_over_omega_a')


def file_design(K=None):
    """design() run directly on the file's raw rig and control sections."""
    section = yaml.safe_load(TABLE1_FILE.read_text())['/**']['ros__parameters']
    control = dict(section['control'])
    if K is not None:
        control['K'] = K
    return design(RigParams(**section['rig']), **control)


def run_json(capsys, *args):
    assert cli.main(['--params', str(TABLE1_FILE), '--json', *args]) == 0
    out = capsys.readouterr().out
    assert out.count('\n') == 1
    return json.loads(out)


def test_json_matches_design(capsys):
    values = run_json(capsys)
    assert set(REQUIRED) <= set(values)
    expected = file_design()
    for key, field in (('Tq', 'T_q'), ('Kp', 'K_p'), ('Ki', 'K_i'), ('omega_a', 'omega_a'),
                       ('omega_r0', 'omega_r0'), ('R0', 'R0'), ('H0', 'H0'), ('K', 'K'),
                       ('R', 'R'), ('omega_r', 'omega_r'), ('omega_q', 'omega_q'),
                       ('omega_0', 'omega_0'), ('peak_at_omega_0', 'peak_at_omega_0'),
                       ('alpha', 'alpha'), ('Tq_umida', 'Tq_umida')):
        assert values[key] == getattr(expected, field), key
    assert_allclose(values['omega_q_over_omega_a'], expected.omega_q / expected.omega_a)
    assert round(values['omega_q_over_omega_a'], 1) == 1.7  # Table I


def test_K_override(capsys):
    values = run_json(capsys, '--K', '5')
    assert values['K'] == 5.0
    assert values['Tq'] == file_design(K=5.0).T_q
    assert values['Kp'] == file_design().K_p  # the file's other settings stay
    # K = 1 has no fixed point: the eq. 14 peak is infinite, printed as null (strict JSON).
    assert run_json(capsys, '--K', '1')['peak_at_omega_0'] is None


def test_table_output(capsys):
    assert cli.main(['--params', str(TABLE1_FILE)]) == 0
    out = capsys.readouterr().out
    expected = file_design()
    for text in ('omega_a', '115.86', 'omega_q / omega_a', 'T_q', 'K_p',
                 f'{expected.omega_q / expected.omega_a:.6g}', f'{expected.T_q:.6g}'):
        assert text in out


def nontrivial_png(path):
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert path.stat().st_size > 10_000
    pixels = image.imread(path)[..., :3]
    assert pixels.shape[0] > 300 and pixels.shape[1] > 400
    rgb = (pixels * 255).astype(np.int64).reshape(-1, 3)
    colours = np.unique(rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2])
    assert len(colours) > 20  # curves in several colours, not a blank canvas


def test_plots(tmp_path, capsys):
    out_dir = tmp_path / 'plots'
    assert cli.main(['--params', str(TABLE1_FILE), '--plot', str(out_dir)]) == 0
    names = sorted(p.name for p in out_dir.iterdir())
    assert names == ['bode_omega_L_T_M_ref.png', 'fig5_peak_vs_K.png', 'fig6_omega_q_vs_K.png']
    for name in names:
        nontrivial_png(out_dir / name)


@pytest.mark.parametrize('text, named', [
    ('/**:\n  ros__parameters:\n    rig: {J_M0: 4.0e-3, J_L: -1.0, K_s: 39.21}\n',
     'J_L must be > 0, got -1.0'),
    ('/**:\n  ros__parameters:\n    rig: {J_M0: 4.0e-3, J_L: 3.0e-3, K_s: 39.21}\n'
     '    control: {b: 3.0}\n', 'control.b'),
    ('/**: [oops\n', 'not valid YAML'),
])
def test_invalid_file_exits_2_with_one_line(tmp_path, capsys, text, named):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    assert cli.main(['--params', str(path), '--json']) == 2
    captured = capsys.readouterr()
    assert captured.out == ''
    assert named in captured.err and captured.err.count('\n') == 1


def test_invalid_K_and_missing_file(tmp_path, capsys):
    assert cli.main(['--params', str(TABLE1_FILE), '--K', '-3']) == 2
    assert 'control.K' in capsys.readouterr().err
    assert cli.main(['--params', str(tmp_path / 'missing.yaml')]) == 2
    assert 'missing.yaml' in capsys.readouterr().err


def test_module_runs_as_a_program(tmp_path):
    result = subprocess.run(
        [sys.executable, '-m', 'srrc_ros.tools.design', '--params', str(TABLE1_FILE),
         '--json'], env=make_ros_env(), cwd=tmp_path, capture_output=True, text=True,
        timeout=60)
    assert result.returncode == 0, result.stderr
    assert set(REQUIRED) <= set(json.loads(result.stdout))
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    rig: {J_M0: 0, J_L: 1, K_s: 1}\n')
    result = subprocess.run(
        [sys.executable, '-m', 'srrc_ros.tools.design', '--params', str(bad)],
        env=make_ros_env(), cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'J_M0' in result.stderr
