"""ament-style lint (99 columns, single quotes, pep257 docstrings) through ruff; see ruff.toml."""

from pathlib import Path
import shutil
import subprocess
import sys

REPO_ROOT = Path(__file__).resolve().parent.parent


def _ruff():
    candidate = Path(sys.executable).parent / 'ruff'
    return str(candidate) if candidate.exists() else shutil.which('ruff')


def test_ruff_clean():
    ruff = _ruff()
    assert ruff, 'ruff is not installed (it is pinned in requirements-dev.txt)'
    result = subprocess.run(
        [ruff, 'check', '--no-cache', '--output-format', 'concise',
         'srrc_ros', 'test', 'setup.py'],
        cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    findings = (result.stdout + result.stderr).strip()
    print(findings)
    assert result.returncode == 0, f'ruff found problems:\n{findings}'
