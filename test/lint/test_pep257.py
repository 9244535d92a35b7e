"""pep257 docstring conventions (pydocstyle), as an ordinary pytest test."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# The pep257 convention (what ament_pep257 checks), less ament's D100-D104 exemptions:
# public modules, classes and functions here must have docstrings. D105/D107: magic
# methods and __init__ are documented on their class.
ADD_IGNORE = 'D105,D107'


@pytest.mark.linter
def test_pep257() -> None:
    """Every module, class and public function has a pep257-conforming docstring."""
    result = subprocess.run(
        [sys.executable, '-m', 'pydocstyle', '--convention=pep257',
         f'--add-ignore={ADD_IGNORE}', 'cbf_safety', 'setup.py'],
        cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, 'pep257 findings:\n' + result.stdout + result.stderr
