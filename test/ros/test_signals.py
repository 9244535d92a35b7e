"""A terminal's Ctrl-C and ``ros2 launch``'s own SIGINT: each node gets two, and ends with 0.

A Ctrl-C reaches every process of the terminal's group, and launch sends SIGINT to each
node right after; a node must end cleanly (exit 0, no traceback) however the two fall, also
while it is already tearing down.
"""

from __future__ import annotations

import os
import signal
import time

import pytest


@pytest.mark.parametrize('node', ['safety_filter', 'robot_driver_sim', 'pipeline'])
def test_two_sigints_end_a_node_with_status_0(ros, node) -> None:
    processes, probe = ros
    for gap_s in (0.02, 0.3):
        process = processes.start(node)
        probe.parameters('safety_filter' if node == 'pipeline' else node, timeout=30.0)
        os.killpg(process.pid, signal.SIGINT)
        time.sleep(gap_s)
        try:
            os.killpg(process.pid, signal.SIGINT)
        except ProcessLookupError:
            pass  # already gone: the second signal found nothing to end
        assert process.wait(15.0) == 0, (gap_s, processes.log(node)[-2000:])
        assert 'Traceback' not in processes.log(node)
