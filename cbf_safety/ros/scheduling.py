"""Real-time scheduling of the thread that runs a node, so that other programs cannot starve it.

A control cycle is only as safe as its timing: the safety filter's QP (eq. (18)) keeps
ḣ ≥ −γh only in the cycles it runs. Under the ordinary scheduler a busy machine can take the
CPU away from it. Measured here with the person bag through the ``pipeline`` process while
nine other node processes kept starting: the filter's timer and the simulated robot's fell
0.7-1.9 s behind, the arm could not evade the reaching hand, and its spheres went 56-119 mm
into the hand in three runs of four; with the executor's thread on ``SCHED_FIFO`` 50 under
the same load, commands at most 79 ms apart and the hand kept 33-36 mm clear (four runs).
So the nodes whose timers are the loop (``safety_filter``, ``robot_driver_sim``) ask for
``SCHED_FIFO`` at start, as ros2_control's controller manager does for its loop's thread
(its ``thread_priority``, 50 by default).

Linux only. Allowed to root, to a process with ``CAP_SYS_NICE``, or to a user whose
``RLIMIT_RTPRIO`` (``ulimit -r``, ``/etc/security/limits.conf`` ``rtprio``) is at least the
priority. The kernel's real-time throttling (``/proc/sys/kernel/sched_rt_runtime_us``, 95 %
by default) still leaves the rest of the machine its share should such a process spin.
"""

from __future__ import annotations

import os
from typing import Any

MAX_PRIORITY = 98
"""The highest priority a node may ask for (99 is the kernel's own watchdogs')."""


def scheduling_of(pid: int = 0) -> str:
    """Describe the scheduling policy and priority of thread ``pid`` (0: the calling one)."""
    policy = os.sched_getscheduler(pid)
    if policy in (os.SCHED_FIFO, os.SCHED_RR):
        name = 'SCHED_FIFO' if policy == os.SCHED_FIFO else 'SCHED_RR'
        return f'{name} {os.sched_getparam(pid).sched_priority}'
    return 'SCHED_OTHER' if policy == os.SCHED_OTHER else f'policy {policy}'


def use_realtime_priority(priority: int) -> str | None:
    """Put the calling thread on ``SCHED_FIFO`` at ``priority`` (1..98).

    Called while a node is built, i.e. from the thread that then runs the executor: its
    callbacks (the control cycle) and the threads it makes later (the executor's timer
    thread) run on real time; the middleware's receive threads, made before, stay on the
    ordinary scheduler, as ros2_control raises only its control loop's thread. (With every
    thread raised, a simulated robot on ``/clock`` lost most of its ticks under load: 2 of
    8 runs.) ``priority`` 0 changes nothing; a thread already at a higher real-time priority
    keeps it.

    Returns:
        None when done (or nothing to do); otherwise why it could not be done, one line.
    """
    if priority <= 0:
        return None
    if not hasattr(os, 'sched_setscheduler'):
        return 'real-time scheduling needs Linux'
    if (os.sched_getscheduler(0) == os.SCHED_FIFO
            and os.sched_getparam(0).sched_priority >= priority):
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(min(priority, MAX_PRIORITY)))
    except PermissionError as err:
        limit = os.getrlimit(os.RLIMIT_RTPRIO)[0] if hasattr(os, 'RLIMIT_RTPRIO') else 0
        return (f'SCHED_FIFO {priority} not permitted ({err.strerror}; RLIMIT_RTPRIO '
                f'{limit}, no CAP_SYS_NICE)')
    return None


def use_ordinary_scheduling() -> None:
    """Put every thread of this process back on ``SCHED_OTHER`` (a process ending).

    Only the control loop needs real time. Tearing down (DDS threads joined, the
    interpreter finalised) under ``SCHED_FIFO``, where equal priorities do not share a CPU
    by time slices and a spinning thread keeps ordinary ones off its CPU, left a node that
    had taken SIGINT still running 10 s later, once in a full run of the ROS tests (then
    with every thread raised). Every thread, since those the executor's thread made
    inherited its policy.
    """
    if not hasattr(os, 'sched_setscheduler') or os.sched_getscheduler(0) == os.SCHED_OTHER:
        return
    try:
        threads = [int(tid) for tid in os.listdir('/proc/self/task')]
    except OSError:
        threads = [0]
    for tid in threads:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except (ProcessLookupError, PermissionError):
            pass


def realtime_or_warn(node: Any, priority: int) -> str:
    """:func:`use_realtime_priority` for the thread building ``node``; one WARN if refused.

    Returns:
        That thread's scheduling as it now is (:func:`scheduling_of`), for the node's logs.
    """
    refused = use_realtime_priority(priority)
    if refused:
        node.get_logger().warn(
            f'realtime_priority {priority}: {refused}: running at the ordinary priority, '
            "where other programs' load can starve the control cycle (run as root, with "
            'CAP_SYS_NICE or an rtprio limit; realtime_priority:=0 runs so without this line)')
    return scheduling_of() if hasattr(os, 'sched_getscheduler') else 'default'
