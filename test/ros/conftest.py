"""Fixtures of the DDS tests: node processes and a probe node on a private domain."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pytest

from support.node_harness import NodeProcesses, RosProbe, ros_session


@pytest.fixture
def ros(tmp_path: Path) -> Iterator[tuple[NodeProcesses, RosProbe]]:
    """Node processes and the test's probe node on a private domain; both torn down."""
    yield from ros_session(tmp_path / 'logs')
