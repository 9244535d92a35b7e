"""flake8 at 99 columns over the package and its tests, as an ordinary pytest test."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.linter
def test_flake8() -> None:
    """The code has no flake8 findings (max-line-length 99, from setup.cfg)."""
    result = subprocess.run(
        [sys.executable, '-m', 'flake8', 'cbf_safety', 'test', 'setup.py', 'launch', 'bags'],
        cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, 'flake8 findings:\n' + result.stdout + result.stderr
