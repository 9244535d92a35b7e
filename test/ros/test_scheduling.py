"""The control loop's processes on SCHED_FIFO (``realtime_priority``), or a clear refusal.

``safety_filter`` and ``robot_driver_sim`` put the thread that runs their callbacks (the
process's main thread) on SCHED_FIFO at start, so that another program's load cannot
starve their timers (README, Real-time scheduling); the middleware's threads stay on the
ordinary scheduler. Where that is not permitted the node runs on at the ordinary priority
and says so once. Scheduling is read from ``/proc`` and from the filter's ``/diagnostics``.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from support.fault_helpers import diagnostics_of

PRIORITY = 50  # realtime_priority in config/experiment.yaml
NO_REALTIME = ('prlimit', '--rtprio=0:0', '--',
               *(('setpriv', '--bounding-set=-sys_nice', '--inh-caps=-sys_nice')
                 if os.geteuid() == 0 else ()))
"""Run a node without the right to SCHED_FIFO: no rtprio limit, no CAP_SYS_NICE (for root)."""


def _fifo_permitted() -> bool:
    """Whether a process started from here may take SCHED_FIFO."""
    probe = 'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))'
    return subprocess.run([sys.executable, '-c', probe], capture_output=True).returncode == 0


def _policies(pid: int) -> set[tuple[int, int]]:
    """(policy, priority) of every thread of ``pid``."""
    found = set()
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            thread = int(tid)
            found.add((os.sched_getscheduler(thread), os.sched_getparam(thread).sched_priority))
        except ProcessLookupError:
            pass  # ended meanwhile
    return found


def _scheduling_reports(received: list) -> set[str]:
    """The ``scheduling`` values in the safety filter's statuses received so far."""
    return {r['scheduling'] for r in diagnostics_of(received, 'safety_filter')}


@pytest.mark.parametrize('layout', ['separate', 'pipeline'])
def test_the_filter_and_the_robot_run_their_callbacks_on_sched_fifo(ros, layout):
    """Default ``realtime_priority`` 50: the main thread SCHED_FIFO 50, logged, reported."""
    if not _fifo_permitted():
        pytest.skip('SCHED_FIFO is not permitted here (no CAP_SYS_NICE, rtprio limit 0); '
                    'the refusal is tested below')
    processes, probe = ros
    received = probe.record('/diagnostics', DiagnosticArray)
    nodes = ('safety_filter', 'robot_driver_sim') if layout == 'separate' else ('pipeline',)
    started = {node: processes.start(node) for node in nodes}
    for node in ('safety_filter', 'robot_driver_sim'):
        probe.parameters(node, timeout=30.0)
    assert probe.spin_until(lambda: _scheduling_reports(received), 10.0)
    for node, process in started.items():
        log = processes.log(node)
        assert f'scheduling SCHED_FIFO {PRIORITY}' in log, log
        assert 'not permitted' not in log, log
        assert (os.sched_getscheduler(process.pid), os.sched_getparam(process.pid)
                .sched_priority) == (os.SCHED_FIFO, PRIORITY), node
        assert _policies(process.pid) <= {(os.SCHED_FIFO, PRIORITY), (os.SCHED_OTHER, 0)}
    assert _scheduling_reports(received) == {f'SCHED_FIFO {PRIORITY}'}
    codes = processes.stop_all()
    assert set(codes.values()) == {0}, codes


def test_a_refused_priority_is_one_warning_and_the_filter_runs_on_and_zero_asks_nothing(ros):
    """Without the right to SCHED_FIFO: one WARN naming why, SCHED_OTHER, still running and
    reporting; ``realtime_priority:=0`` runs SCHED_OTHER without a word."""
    processes, probe = ros
    received = probe.record('/diagnostics', DiagnosticArray)
    refused = processes.start('safety_filter', prefix=NO_REALTIME)
    probe.parameters('safety_filter', timeout=30.0)
    assert probe.spin_until(lambda: _scheduling_reports(received), 10.0)
    log = processes.log('safety_filter')
    warned = [line for line in log.splitlines() if 'realtime_priority' in line]
    assert len(warned) == 1 and 'WARN' in warned[0], log
    assert f'SCHED_FIFO {PRIORITY} not permitted' in warned[0], warned
    assert 'scheduling SCHED_OTHER' in log, log
    assert {policy for policy, _ in _policies(refused.pid)} == {os.SCHED_OTHER}
    assert _scheduling_reports(received) == {'SCHED_OTHER'}
    assert refused.poll() is None, log  # it runs on
    assert processes.stop_all() == {'safety_filter': 0}

    quiet = processes.start('robot_driver_sim', 'realtime_priority:=0')
    assert probe.spin_until(lambda: 'scheduling SCHED_OTHER' in
                            processes.log('robot_driver_sim'), 30.0)
    assert 'realtime_priority' not in processes.log('robot_driver_sim')
    assert {policy for policy, _ in _policies(quiet.pid)} == {os.SCHED_OTHER}
    assert processes.stop_all()['robot_driver_sim'] == 0
