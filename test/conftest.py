"""Shared set-up of the test suite, laid out as the package is.

- ``unit/``: the ROS-free core, the offline experiment and the paper's examples;
- ``ros/``: node processes over DDS (each test on its own ``ROS_DOMAIN_ID``, localhost only);
- ``system/``: whole runs: the bench, ``cbf_safety demo``/``replay --realtime``, colcon;
- ``lint/``: style, docstrings, package metadata and the layers' import rules;
- ``support/``: helpers the tests import (``from support.node_harness import ...``).

Each test is marked with its folder's name, so ``pytest -m unit test`` runs the fast part.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

TEST_ROOT = Path(__file__).resolve().parent
LAYERS = ('unit', 'ros', 'system', 'lint')

if str(TEST_ROOT) not in sys.path:  # ``support`` is importable whatever the import mode
    sys.path.insert(0, str(TEST_ROOT))

# DDS stays on this machine for every test, whatever the caller's environment says.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)


def pytest_configure(config: pytest.Config) -> None:
    """Register one marker per test folder."""
    for layer in LAYERS:
        config.addinivalue_line('markers', f'{layer}: a test in test/{layer}/')


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark each test with the folder it is in."""
    for item in items:
        folder = Path(str(item.fspath)).resolve().parent.name
        if folder in LAYERS:
            item.add_marker(getattr(pytest.mark, folder))
