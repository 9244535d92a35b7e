"""Fault injection (issue 6): every fault ends in a safe stop or a clean refusal, data kept.

The nodes run as processes over DDS on loopback (:mod:`node_harness`), fed by ``bag_player``
on pieces of the bundled ``walk_around`` recording or by the test's own publisher; the test
records what they publish with its probe node (queues deep enough to keep every message)
and checks what a user cares about: the robot's commands stay within the joint limits and
come to rest and hold when data stop, the task resumes when data return, no control-point
sphere touches the played obstacle, bad input never reaches the filter, bad parameters and
bad files are refused with one line, no process outlives a run and recorded data survive.

Numbers come from ``config/experiment.yaml``; the stop-time bound is
``obstacle_timeout + |q̇|max / q̈max`` plus ``LATENCY_S`` for DDS hops and cycle phase on a
loaded 2-core machine (measured 0.27-0.33 s against a bound of 0.46 s).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import TransformStamped
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt64

from cbf_safety.ros import launcher
from cbf_safety.cli import main
from cbf_safety.experiment.bag_io import ResultBagWriter, stamp_fields
from cbf_safety.experiment.closed_loop import ExperimentConfig
from cbf_safety.experiment.parameters import load_parameter_file
from support.fault_helpers import (DEEP, LATENCY_S, OBSTACLE_TOPIC, WALK_AROUND,
                                   assert_brakes_and_holds, assert_within_joint_limits,
                                   clearances, command_arrays, diagnostics_of, stale_reports,
                                   stamp_s, start_tracker_with_publisher, write_pieces)
from support.node_harness import CONFIG, NodeProcesses, RosProbe, private_domain

PIPELINE = ('robot_driver_sim', 'delay_predictor', 'nominal_trajectory', 'safety_filter',
            'obstacle_tracker')
_FILE = load_parameter_file(CONFIG)
LINE_SPEED = float(_FILE['nominal_trajectory']['speed'])  # m/s

OK = int.from_bytes(DiagnosticStatus.OK, 'little')
WARN = int.from_bytes(DiagnosticStatus.WARN, 'little')


class Recording:
    """What the probe receives from a running pipeline: (monotonic time, message) lists."""

    def __init__(self, probe: RosProbe) -> None:
        self.commands = probe.record('/joint_command', JointState, DEEP)
        self.states = probe.record('/joint_states', JointState, DEEP)
        self.mocap = probe.record(OBSTACLE_TOPIC, TransformStamped, qos_profile_sensor_data)
        self.diagnostics = probe.record('/diagnostics', DiagnosticArray, DEEP)

    def filter_reports(self) -> list[dict[str, Any]]:
        """Return the safety filter's /diagnostics statuses so far."""
        return diagnostics_of(self.diagnostics, 'safety_filter')


LAYOUTS = ('separate', 'pipeline')
"""Five processes, or the ``pipeline`` executable (the same five nodes in one process)."""


def start_pipeline(processes: NodeProcesses, probe: RosProbe, layout: str = 'separate',
                   filter_overrides: tuple[str, ...] = ()) -> Recording:
    """Start tracker, predictor, nominal task, filter and simulated robot; wait until up.

    ``filter_overrides`` are the filter's ``name:=value`` overrides (separate layout only).
    """
    recording = Recording(probe)
    if layout == 'pipeline':
        assert not filter_overrides
        processes.start('pipeline')
    else:
        for node in PIPELINE:
            processes.start(node, *(filter_overrides if node == 'safety_filter' else ()))
    for node in PIPELINE:
        probe.parameters(node, timeout=30.0)  # every node is up, in either layout
    return recording


# ----------------------------------------------------------------------- 1. data stop


@pytest.mark.parametrize('layout', LAYOUTS)
def test_obstacle_data_gap_brakes_within_limits_holds_and_resumes(ros, tmp_path, layout):
    """A 2.5 s pause of the mocap stream: stop within limits, hold, WARN stale, resume.

    The bag is walk_around 3.5-7 s (the box comes within 0.14 m of the line at the end; the
    robot is at the task's speed by then, on a loaded machine too) and 9.5-11.8 s (far again,
    then held still there for 3 s more), stamps kept, so the player pauses 2.5 s in between.
    After
    ``obstacle_timeout`` the filter brakes (|q̈| within its limit) to rest and holds the
    position; its /diagnostics say WARN "stale: obstacle estimate ... old". With fresh data
    it is back to optimal and the robot moves again, returning to the task's speed gradually
    (the line task's ``ramp_time_s`` and the joint limits): in the first 0.5 s the flange
    covers less than half of what the task's speed gives, and in the best of the three whole
    seconds after the first (one of them is clear of the line's turns) at least 70 %. No
    control-point sphere touches the obstacle while it is seen.
    """
    processes, probe = ros
    bag = write_pieces(tmp_path / 'gap', [(3.5, 7.0), (9.5, 11.8)], hold=(11.2, 11.8, 3.0))
    run = start_pipeline(processes, probe, layout)
    player = processes.start('bag_player', f'bag:={bag}')
    assert probe.spin_until(lambda: player.poll() is not None, 60.0), processes.log('bag_player')
    probe.spin_for(0.3)
    assert player.returncode == 0, processes.log('bag_player')

    arrivals = np.array([t for t, _ in run.mocap])
    k = int(np.argmax(np.diff(arrivals)))
    lost, back = arrivals[k], arrivals[k + 1]
    assert back - lost == pytest.approx(2.5, abs=0.2)
    received, stamps, q, v = command_arrays(run.commands)
    qdd_max = assert_within_joint_limits(v, stamps)
    stop_s, _ = assert_brakes_and_holds(received, q, v, lost, back)

    stale = stale_reports(run.filter_reports(), lost + stop_s, back)
    assert len(stale) > 15
    for report in stale:
        assert report['level'] == WARN and report['fallback'] == 'stale', report
        assert report['message'].startswith('stale: obstacle estimate'), report
        assert report['message'].endswith(' s old'), report
    # Before the gap the filter ran its QP (a report's fallback is its window's worst
    # status, which near the box may be 'relaxed'; its optimal cycles are counted).
    earlier = [r for r in run.filter_reports() if lost - 1.0 < r['received'] < lost]
    assert any(int(r['optimal_cycles']) > 0 for r in earlier), earlier

    # Fresh data: optimal again, the robot moves within 0.5 s, its speed ramps up.
    later = [r for r in run.filter_reports() if back < r['received'] < back + 1.0]
    assert any(r['level'] == OK and r['fallback'] == 'optimal' for r in later)
    moving = np.flatnonzero((received > back) & np.any(v != 0.0, axis=1))
    resumed_s = received[moving[0]] - back
    assert resumed_s < 0.5
    robot = ExperimentConfig().robot()
    times = np.array([t for t, _ in run.states])
    flange = np.array([robot.frame_position(np.array(m.position), 'tool0') for _, m in run.states])
    start = received[moving[0]]

    def travel(seconds: float) -> float:
        """Flange path length (m) from ``start`` to ``start + seconds``."""
        span = (times >= start) & (times <= start + seconds)
        return float(np.linalg.norm(np.diff(flange[span], axis=0), axis=1).sum())

    ramp = travel(0.5)
    assert ramp < 0.5 * LINE_SPEED * 0.5  # no jump to the task's speed: half of it at most
    cruise = max(travel(k + 1.0) - travel(k) for k in (1.0, 2.0, 3.0))
    assert cruise > 0.7 * LINE_SPEED * 1.0  # then at the task's speed

    distances = clearances(run.states, run.mocap)
    assert distances.size > 300 and distances.min() > 0.0
    print(f'\ndata gap ({layout}): stop {stop_s:.3f} s after the last sample, '
          f'max |qdd| {qdd_max:.3f} rad/s², {len(stale)} stale reports, '
          f'moving {resumed_s:.3f} s after fresh data, '
          f'flange {ramp:.3f} m in the first 0.5 s and {cruise:.3f} m in the best second '
          f'after the first, min clearance {distances.min():.3f} m')


# ------------------------------------------------------------ 6 + 2. killed tracker, driver


def test_killed_tracker_stops_the_robot_a_restarted_one_resumes_and_lost_joint_states_brake(
        ros, tmp_path):
    """SIGKILL the tracker while the robot moves, restart it; then SIGKILL the robot driver.

    The player plays walk_around from 3.5 s, where the box comes to 0.14 m from the line and
    is held there (its 6.3-7.4 s repeated for 20 s), so the robot keeps passing close by.
    Tracker killed while the robot moves near the box: the filter brakes to rest within the
    joint limits and holds, WARN "stale: obstacle estimate ... old", and no control-point
    sphere touches the box; tracker restarted: optimal again and the robot moves. Driver
    killed (``/joint_states`` silent): the filter stops integrating toward a state it
    cannot see, brakes its commands to rest and holds them, WARN "stale: joint state ...
    old". (That the driver holds its last position when the commands stop is
    test_nodes.py::test_robot_driver_delays_the_commands_and_holds_the_last_one_when_they_stop.)
    """
    processes, probe = ros
    bag = write_pieces(tmp_path / 'held', [(3.5, 7.4)], hold=(6.3, 7.4, 20.0))
    run = start_pipeline(processes, probe)
    processes.start('bag_player', f'bag:={bag}')
    assert probe.spin_until(lambda: run.mocap, 30.0), processes.log('bag_player')
    settled = run.mocap[0][0] + 6.4 - 3.5  # the box is held from here on

    def moving_near_the_box() -> bool:
        return (time.monotonic() > settled and bool(run.commands)
                and float(np.abs(run.commands[-1][1].velocity).max()) > 0.1)

    assert probe.spin_until(moving_near_the_box, 10.0)
    killed = time.monotonic()
    assert processes.stop('obstacle_tracker', signal.SIGKILL) == -signal.SIGKILL
    probe.spin_for(1.5)
    restarted = time.monotonic()
    processes.start('obstacle_tracker')
    assert probe.spin_until(lambda: any(r['fallback'] == 'optimal' and r['received'] > restarted
                                        for r in run.filter_reports()), 30.0), \
        processes.log('obstacle_tracker')
    resumed = time.monotonic()
    # The robot moves again (how soon depends on the load: the task ramps up from rest).
    assert probe.spin_until(lambda: any(t > resumed and np.any(np.asarray(m.velocity) != 0.0)
                                        for t, m in run.commands[-50:]), 10.0), 'did not resume'
    moving = time.monotonic()
    probe.spin_for(0.5)
    lost, lost_wall = time.monotonic(), time.time()
    assert processes.stop('robot_driver_sim', signal.SIGKILL) == -signal.SIGKILL
    probe.spin_for(1.2)
    end = time.monotonic()

    received, stamps, q, v = command_arrays(run.commands)
    qdd_max = assert_within_joint_limits(v, stamps)
    # Killed tracker: stop and hold until the new tracker's estimates arrive.
    tracker_stop_s, _ = assert_brakes_and_holds(received, q, v, killed, restarted)
    stale = stale_reports(run.filter_reports(), killed + tracker_stop_s, restarted)
    assert len(stale) >= 3  # 10 Hz nominally, fewer on a loaded machine
    assert all(r['level'] == WARN and r['message'].startswith('stale: obstacle estimate')
               for r in stale), stale
    distances = clearances(run.states, run.mocap)
    assert distances.size > 300 and distances.min() > 0.0

    # Lost joint states: the commands brake to rest and hold.
    # By the states' own stamps (the node clock is wall time): the probe may still be
    # working off a backlog after the kill on a loaded machine.
    last_state = max(stamp_s(m) for _, m in run.states)
    assert last_state < lost_wall + 0.1
    driver_stop_s, _ = assert_brakes_and_holds(received, q, v, lost, end)
    stale = stale_reports(run.filter_reports(), lost + driver_stop_s, end)
    assert len(stale) > 3
    assert all(r['level'] == WARN and r['message'].startswith('stale: joint state')
               for r in stale), stale
    print(f'\nkilled tracker: stop {tracker_stop_s:.3f} s, restart to optimal '
          f'{resumed - restarted:.2f} s, moving {moving - resumed:.2f} s later, '
          f'min clearance {distances.min():.3f} m; killed driver: '
          f'stop {driver_stop_s:.3f} s; max |qdd| {qdd_max:.3f} rad/s²')


# ----------------------------------------------------------------------- 3. bad numbers


def test_bad_mocap_samples_are_rejected_counted_and_never_reach_the_filter(ros):
    """NaN, Inf, 10 m away, a 1 m jump, future, backwards and duplicate stamps: all rejected.

    The test publishes a box moving at 0.1 m/s along x at 100 Hz, stamped now, with one bad
    sample of each kind in place of a good one. Every bad one is counted by reason in the
    tracker's /diagnostics (WARN while it happens, with the rejection rate);
    ``/obstacle/state`` (all the filter ever sees of the mocap) has one report per accepted
    sample, plus one for the 1 m jump (a candidate: a position, unconfirmed, which the filter
    brakes for, never an estimate); the track's point is finite and on the true track; the
    first 9 reports (a new track) and the jump's two are ``box#unconfirmed``.
    """
    processes, probe = ros
    publisher, estimates, diagnostics = start_tracker_with_publisher(processes, probe)

    def sample(stamp_ns: int, x: float, y: float = 0.0, z: float = 0.5) -> TransformStamped:
        msg = TransformStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.header.frame_id = 'world'
        msg.child_frame_id = 'vicon/box/box'
        msg.transform.translation.x, msg.transform.translation.y = x, y
        msg.transform.translation.z = z
        msg.transform.rotation.w = 1.0
        return msg

    clock = probe.node.get_clock()
    t0 = clock.now().nanoseconds

    def x_of(ns: int) -> float:
        """Return the true track's x at stamp ``ns``: 0.1 m/s from 1 m."""
        return 1.0 + 0.1 * (ns - t0) * 1e-9

    # In its own 10 ms slot each (no burst for the tracker's 5-deep queue), given the stamp
    # now and that of the last good sample.
    bad = {40: lambda now, last: sample(now, math.nan),
           60: lambda now, last: sample(now, math.inf),
           80: lambda now, last: sample(now, 10.0),  # out of the 5 m workspace
           100: lambda now, last: sample(now, x_of(now), 1.0),  # 1 m in one frame
           120: lambda now, last: sample(now + 10**9, x_of(now)),  # 1 s in the future
           140: lambda now, last: sample(last - 50_000_000, x_of(last)),  # backwards
           160: lambda now, last: sample(last, x_of(last))}  # duplicate
    good, last = 0, 0
    for i in range(200):
        now = clock.now().nanoseconds
        if i in bad:
            publisher.publish(bad[i](now, last))
        else:
            publisher.publish(sample(now, x_of(now)))
            good, last = good + 1, now
        probe.spin_for(0.01)
    probe.spin_for(1.3)  # the next once-a-second report

    reports = diagnostics_of(diagnostics, 'obstacle_tracker')
    final = reports[-1]
    expected = {'non_finite': 2, 'out_of_workspace': 1, 'jump': 1, 'stamp_in_future': 1,
                'stamp_not_increasing': 2}
    assert {key[9:]: int(value) for key, value in final.items()
            if key.startswith('rejected_')} == expected, final
    accepted = int(final['accepted'])  # a loaded machine may drop a few from the queue
    assert 0.9 * good <= accepted <= good
    assert float(final['rejection_rate']) == pytest.approx(7 / (accepted + 7), rel=1e-5)
    # Each report's message names the rejections of its second, at level WARN.
    rejecting = [r for r in reports if 'rejecting samples' in r['message']]
    assert rejecting and all(r['level'] == WARN for r in rejecting)
    announced: dict[str, int] = {}
    for report in rejecting:
        text = report['message'].split('rejecting samples: ')[1].split(';')[0]
        for item in text.split(', '):
            reason, number = item.rsplit(' ', 1)
            announced[reason] = announced.get(reason, 0) + int(number)
    assert announced == expected

    # One per accepted sample and one for the jump; no report for the other rejections.
    assert len(estimates) == accepted + 1
    names = [msg.joint_names for _, msg in estimates]
    assert names[:9] == [['box#unconfirmed']] * 9  # the young track, velocity not confirmed
    assert names.count(['box', 'box#unconfirmed']) == 2  # the jump's frame and the next
    assert all(n == ['box'] for n in names[9:] if n != ['box', 'box#unconfirmed'])
    for n, (_, msg) in enumerate(estimates):
        point = msg.points[0]  # the track's point
        p = point.transforms[0].translation
        values = [p.x, p.y, p.z, *(getattr(point.velocities[0].linear, a) for a in 'xyz'),
                  *(getattr(point.accelerations[0].linear, a) for a in 'xyz')]
        assert all(map(math.isfinite, values))
        t = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert abs(p.x - x_of(t)) < 0.005 and abs(p.y) < 0.005 and abs(p.z - 0.5) < 0.005
        if n >= 13:  # the Savitzky-Golay window is full
            velocity = point.velocities[0].linear
            assert np.hypot(velocity.x - 0.1, velocity.y) < 0.05, (n, velocity)
    print(f"\nbad numbers: rejected {expected}, rejection rate {final['rejection_rate']}, "
          f'{len(estimates)} estimates for {good} good samples sent, {accepted} accepted')


# ----------------------------------------------------------------------- 4. bad parameters


def _plain(value: Any) -> Any:
    """Return a parameter value as plain Python (lists for arrays)."""
    return list(value) if hasattr(value, '__len__') and not isinstance(value, str) else value


RUN_TIME_REFUSALS = [
    ('safety_filter', 'gamma', 1e6), ('safety_filter', 'a_max', -1.0),
    ('safety_filter', 'a_max', math.nan), ('safety_filter', 'a_max', 'fast'),
    ('safety_filter', 'a_max', 0.0), ('safety_filter', 'safety_margin', -0.1),
    ('safety_filter', 'safety_margin', math.inf), ('safety_filter', 'safety_margin', True),
    ('safety_filter', 'obstacle_radius', 5.0), ('safety_filter', 'obstacle_timeout', 0.0),
    ('safety_filter', 'max_joint_acceleration', [8.0, 8.0]),
    ('safety_filter', 'max_joint_velocity', [-1.0]), ('safety_filter', 'rate', 500.0),
    # Safety limits may only be lowered at run time (issue 10: 20 rad/s and 10 s were taken).
    ('safety_filter', 'max_joint_velocity', [2.05]),
    ('safety_filter', 'max_joint_velocity', [1.0, 1.0, 1.0, 1.0, 1.0, 2.5]),
    ('safety_filter', 'max_joint_acceleration', [20.0]),
    ('safety_filter', 'obstacle_timeout', 0.4), ('safety_filter', 'obstacle_timeout', 10.0),
    ('obstacle_tracker', 'stale_timeout', 0.3), ('obstacle_tracker', 'stale_timeout', 10.0),
    ('obstacle_tracker', 'stale_timeout', math.nan), ('obstacle_tracker', 'max_speed', 0.0),
    ('obstacle_tracker', 'window', 7), ('nominal_trajectory', 'speed', 5.0),
    ('nominal_trajectory', 'kp', 'stiff'),
    ('nominal_trajectory', 'line_end', list(_FILE['nominal_trajectory']['line_start'])),
]


def test_bad_parameters_at_run_time_are_refused_with_a_reason_and_the_old_value_kept(ros):
    """Out of range, NaN/Inf, wrong type, wrong length, read-only: refused, old value kept.

    Each set_parameters call on the running filter, tracker and nominal task fails with a
    reason naming the parameter (or its type); the value read back is the one before; a
    good value is still taken afterwards.
    """
    processes, probe = ros
    nodes = ('safety_filter', 'obstacle_tracker', 'nominal_trajectory')
    for node in nodes:
        processes.start(node)
    clients = {node: probe.parameters(node, timeout=30.0) for node in nodes}
    reasons = []
    for node, name, value in RUN_TIME_REFUSALS:
        result = probe.result(clients[node].set_parameters([Parameter(name, value=value)]))
        (outcome,) = result.results
        assert not outcome.successful, (node, name, value)
        reason = outcome.reason
        assert name in reason or 'type' in reason.lower(), (name, value, reason)
        reasons.append(f'{node}.{name}={value!r}: {reason}')
        (kept,) = probe.result(clients[node].get_parameters([name])).values
        before = _FILE[node][name]
        assert _plain(parameter_value_to_python(kept)) == pytest.approx(before), (name, value)
    result = probe.result(clients['safety_filter'].set_parameters(
        [Parameter('a_max', value=2.5)]))
    assert result.results[0].successful
    # Lowering a limit is taken; raising it back to its start value is, too.
    for value in ([1.5], [1.5, 1.5, 1.0, 1.0, 1.0, 1.0], [2.0]):
        result = probe.result(clients['safety_filter'].set_parameters(
            [Parameter('max_joint_velocity', value=value)]))
        assert result.results[0].successful, (value, result.results[0].reason)
    for node in nodes:
        assert processes.processes[node].poll() is None, processes.log(node)
        assert 'Traceback' not in processes.log(node)
    print('\n' + '\n'.join(reasons))


START_REFUSALS = [
    ('safety_filter', ('robot_description:={garbage_urdf}',), 'does not contain a valid URDF'),
    ('delay_predictor', ('robot_description:=/nonexistent/arm.urdf',), '/nonexistent/arm.urdf'),
    ('nominal_trajectory', ('task_frame:=nope',), "'nope'"),
    ('safety_filter', ('control_point_radii:=[0.1, 0.1]',), 'control_point_radii'),
    ('obstacle_tracker', ('window:=3', 'polyorder:=4'), 'polyorder'),
    ('safety_filter', ('gamma:=.nan',), 'gamma must be finite'),
    ('safety_filter', ('a_max:=fast',), 'a_max must be of type float'),
    ('robot_driver_sim', ('initial_positions:=[0.0, 0.0]',), 'initial_positions needs 6'),
    ('safety_filter', ('max_joint_velocity:=[3.0]',),
     'max_joint_velocity exceeds the URDF velocity limit of joint_1 (3 > 2.0944 rad/s)'),
]


def test_unusable_start_values_exit_2_with_one_line(tmp_path):
    """Unusable values at start: exit 2 and exactly one line, naming the value.

    A URDF that does not load or is missing, an unknown frame, a wrong length, a NaN, a
    string for a number (which rcl alone would silently drop in favour of the parameter
    file). The unknown control point and gamma 0 are in test_nodes.py. All start at once.
    """
    garbage = tmp_path / 'garbage.urdf'
    garbage.write_text('this is not a URDF\n')
    domain = private_domain()
    started = []
    try:
        for k, (node, overrides, named) in enumerate(START_REFUSALS):
            processes = NodeProcesses(domain, tmp_path / f'case{k}')
            overrides = tuple(o.format(garbage_urdf=garbage) for o in overrides)
            started.append((processes, node, named, processes.start(node, *overrides)))
        for processes, node, named, process in started:
            assert process.wait(60.0) == 2, processes.log(node)
            lines = [line for line in processes.log(node).splitlines() if line.strip()]
            assert len(lines) == 1 and 'FATAL' in lines[0] and named in lines[0], lines
    finally:
        for processes, *_ in started:
            processes.stop_all()


# ----------------------------------------------------------------------- 5. bad files


@pytest.fixture(scope='module')
def bad_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Unusable bags: cut, cut inside a folder, corrupted, wrong type, empty, no topics."""
    folder = tmp_path_factory.mktemp('bad_bags')
    data = next(WALK_AROUND.glob('*.mcap')).read_bytes()
    bags = {'missing': folder / 'missing', 'cut': folder / 'cut.mcap',
            'cut_folder': folder / 'cut_folder', 'corrupted': folder / 'corrupted.mcap',
            'wrong_type': folder / 'wrong_type', 'empty': folder / 'empty',
            'no_topics': folder / 'no_topics'}
    bags['cut'].write_bytes(data[:len(data) // 2])
    bags['cut_folder'].mkdir()
    (bags['cut_folder'] / 'metadata.yaml').write_bytes((WALK_AROUND / 'metadata.yaml')
                                                       .read_bytes())
    (bags['cut_folder'] / 'walk_around.mcap').write_bytes(data[:-64])
    corrupted = bytearray(data)
    corrupted[len(data) // 3:len(data) // 3 + 200] = bytes(200)
    bags['corrupted'].write_bytes(bytes(corrupted))
    with ResultBagWriter(bags['wrong_type']) as bag:
        bag.add_topic(OBSTACLE_TOPIC, 'geometry_msgs/msg/PoseStamped')
        for i in range(50):
            stamp = 1_700_000_000_000_000_000 + i * 10_000_000
            bag.write(OBSTACLE_TOPIC, stamp, bag.message(
                'geometry_msgs/msg/PoseStamped',
                header={'stamp': stamp_fields(stamp), 'frame_id': 'world'},
                pose={'position': {'x': 1.0, 'z': 0.5}, 'orientation': {'w': 1.0}}))
    with ResultBagWriter(bags['empty']) as bag:
        bag.add_topic(OBSTACLE_TOPIC, 'geometry_msgs/msg/TransformStamped')
    with ResultBagWriter(bags['no_topics']):
        pass
    return bags


REPLAY_REFUSALS = {'missing': 'bag not found', 'cut': 'truncated', 'cut_folder': 'truncated',
                   'corrupted': 'corrupted', 'wrong_type': 'geometry_msgs/msg/PoseStamped',
                   'empty': 'has no messages', 'no_topics': 'the bag has no topics'}


@pytest.mark.parametrize('kind', sorted(REPLAY_REFUSALS))
def test_replay_refuses_a_bad_bag_with_one_line(bad_bags, kind, tmp_path, capsys):
    """``cbf_safety replay``: missing, cut, corrupted, wrong type, empty: exit 2, one line."""
    assert main(['replay', str(bad_bags[kind]), '--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and REPLAY_REFUSALS[kind] in err[0], err
    assert not (tmp_path / 'out').exists()


def test_realtime_replay_refuses_a_bad_bag_before_starting_a_node(bad_bags, tmp_path, capsys):
    """``--realtime`` on a corrupted bag: exit 2, one line, no node started (no logs)."""
    out = tmp_path / 'out'
    assert main(['replay', str(bad_bags['corrupted']), '--realtime', '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'corrupted' in err[0]
    assert not (out / 'logs').exists()


PLAYER_REFUSALS = {'missing': 'bag not found', 'cut': 'truncated', 'cut_folder': 'truncated',
                   'corrupted': 'corrupted', 'empty': 'is empty',
                   'no_topics': 'no topic that can be played',
                   'wrong_type': 'wrong message type on /vicon/box/box'}


def test_bag_player_refuses_a_bad_bag_with_one_line_and_exit_2(ros, bad_bags, tmp_path):
    """bag_player on each bad bag: exit 2, one FATAL line, nothing published.

    The wrong-type bag (PoseStamped on /vicon/box/box) is refused because a subscriber of
    that topic (the probe, as the tracker would) expects TransformStamped. All at once.
    """
    _, probe = ros
    probe.record(OBSTACLE_TOPIC, TransformStamped, qos_profile_sensor_data)
    domain = ros[0].domain
    started = []
    try:
        for kind in sorted(PLAYER_REFUSALS):
            processes = NodeProcesses(domain, tmp_path / kind)
            started.append((kind, processes, processes.start('bag_player',
                                                             f'bag:={bad_bags[kind]}')))
        for kind, processes, process in started:
            assert probe.spin_until(lambda: process.poll() is not None, 60.0), kind
            assert process.returncode == 2, (kind, processes.log('bag_player'))
            lines = [line for line in processes.log('bag_player').splitlines()
                     if line.strip() and 'INFO' not in line]
            assert len(lines) == 1 and 'FATAL' in lines[0], (kind, lines)
            assert PLAYER_REFUSALS[kind] in lines[0], (kind, lines)
    finally:
        for _, processes, _ in started:
            processes.stop_all()
    assert not probe.received[OBSTACLE_TOPIC]


# ----------------------------------------------------------------------- 6. Ctrl-C


def _interrupt_live_run(tmp_path: Path, sig: signal.Signals, log: str, text: str,
                        after_s: float) -> tuple[subprocess.CompletedProcess, Path, float]:
    """Start ``cbf_safety replay BAG --realtime`` in a group of its own; signal it.

    The signal goes to the command's process group (a shell job's Ctrl-C) ``after_s`` after
    ``text`` first shows in the node log ``log``. Returns the finished command, its output
    folder and the time from the signal to its exit (s).
    """
    bag = write_pieces(tmp_path / 'slice', [(3.0, 13.0)])
    out = tmp_path / 'live'
    command = subprocess.Popen([str(launcher.BIN / 'cbf_safety'), 'replay', str(bag),
                                '--realtime', '--out', str(out)],
                               env=launcher.ros_environment(private_domain()),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    watched = out / 'logs' / f'{log}.log'
    try:
        deadline = time.monotonic() + 60.0
        while text not in (watched.read_text() if watched.exists() else ''):
            assert command.poll() is None and time.monotonic() < deadline, \
                command.communicate()
            time.sleep(0.05)
        time.sleep(after_s)
        signalled = time.monotonic()
        os.killpg(command.pid, sig)
        stdout, stderr = command.communicate(timeout=30.0)
    finally:
        if command.poll() is None:
            os.killpg(command.pid, signal.SIGKILL)
            command.wait()
    done = subprocess.CompletedProcess(command.args, command.returncode, stdout, stderr)
    return done, out, time.monotonic() - signalled


def _no_node_left(out: Path) -> None:
    found = subprocess.run(['pgrep', '-f', str(out / 'parameters.yaml')], capture_output=True,
                           text=True)
    assert found.stdout.strip() == '', found.stdout


def test_ctrl_c_of_a_live_run_leaves_no_process_and_a_readable_bag(tmp_path):
    """``cbf_safety replay BAG --realtime`` SIGINTed while playing: nodes gone, bag readable.

    The nodes run in sessions of their own (a terminal's Ctrl-C does not reach them), so the
    command stops them: exit 1 with one "interrupted" line, no node left, no traceback
    anywhere, and the recorder's bag closed with what was recorded (every topic there).
    """
    # 'subscribers matched': the player sends from then on (it waits for the tracker and the
    # recorder first, 2-3 s after its 'playing' line).
    done, out, stop_s = _interrupt_live_run(tmp_path, signal.SIGINT, 'bag_player',
                                            'subscribers matched', 2.5)
    assert done.returncode == 1
    assert 'interrupted (SIGINT)' in done.stderr and 'Traceback' not in done.stderr, done.stderr
    _no_node_left(out)
    for log in (out / 'logs').glob('*.log'):
        assert 'Traceback' not in log.read_text(), log
    with AnyReader([out / 'result']) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert sum(1 for _ in reader.messages()) == sum(counts.values())
    assert counts['/joint_command'] > 100 and counts[OBSTACLE_TOPIC] > 50, counts
    assert counts['/robot_description'] == 1
    print(f'\nSIGINT: every node stopped {stop_s:.2f} s later; result bag {counts}')


def test_sigterm_of_a_starting_live_run_leaves_no_process_behind(tmp_path):
    """SIGTERM (``kill``, a CI timeout) while the nodes start: all stopped, the bag readable."""
    done, out, stop_s = _interrupt_live_run(tmp_path, signal.SIGTERM, 'bag_recorder',
                                            '[INFO]', 0.0)
    assert done.returncode == 1
    assert 'interrupted (SIGTERM)' in done.stderr, done.stderr
    _no_node_left(out)
    assert stop_s < 9.0  # every node obeyed its SIGINT (stop_all SIGKILLs after 10 s)
    assert not (out / 'logs' / 'bag_player.log').exists()  # playing never started
    with AnyReader([out / 'result']) as reader:
        assert sum(1 for _ in reader.messages()) == sum(c.msgcount for c in reader.connections)
    print(f'\nSIGTERM at start-up: every node stopped {stop_s:.2f} s later')


STOPPED_WHILE_STARTING = '''
import os, signal, sys
import rclpy
from rclpy.node import Node
from cbf_safety.ros.spinning import spin_node
moment = sys.argv[1]
if moment == 'before_init':  # rclpy has no signal handler yet
    real_init = rclpy.init
    def init(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)
        return real_init(*args, **kwargs)
    rclpy.init = init
class Starting(Node):
    def __init__(self):
        super().__init__('starting')
        if moment == 'while_building':  # rclpy shuts the context down under the set-up
            os.kill(os.getpid(), signal.SIGINT)
        self.create_timer(0.1, lambda: None)
sys.exit(spin_node(Starting, 'starting', ['starting']))
'''


@pytest.mark.parametrize('moment', ['before_init', 'while_building'])
def test_a_node_stopped_while_it_starts_exits_0_at_once(moment):
    """SIGINT before rclpy can act on it, or while the node is being built: exit 0 at once.

    (Before, the first kind was swallowed, and the node ran until stop_all SIGKILLed it
    10 s later; the second ended in a traceback about an invalid context.)
    """
    done = subprocess.run([sys.executable, '-c', STOPPED_WHILE_STARTING, moment],
                          capture_output=True, text=True, timeout=30.0,
                          env=launcher.ros_environment(private_domain()))
    assert done.returncode == 0 and 'Traceback' not in done.stderr, done.stderr


# ----------------------------------------------------------------------- 7. recorder


def _recorded(folder: Path, topic: str) -> list[int]:
    with AnyReader([folder]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [int(reader.deserialize(raw, c.msgtype).data)
                for c, _, raw in reader.messages(connections=connections)]


def _start_recorder(processes: NodeProcesses, probe: RosProbe, output: Path) -> Any:
    """Start bag_recorder on /test/counter; return a matched reliable publisher of it."""
    processes.start('bag_recorder', f'output:={output}', "topics:=['/test/counter']")
    publisher = probe.node.create_publisher(UInt64, '/test/counter', QoSProfile(
        history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    assert probe.spin_until(lambda: publisher.get_subscription_count() > 0, 30.0), \
        processes.log('bag_recorder')
    probe.spin_for(0.5)  # the recorder's side of the match
    return publisher


def _publish(publisher: Any, rate_hz: float, count: int) -> np.ndarray:
    """Publish 0..count-1 at ``rate_hz`` on a fixed schedule; return the publish times."""
    times = np.empty(count)
    start = time.monotonic()
    for i in range(count):
        delay = start + i / rate_hz - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publisher.publish(UInt64(data=i))
        times[i] = time.monotonic()
    return times


@pytest.mark.slow
def test_recorder_keeps_every_message_at_1khz_for_60_s(ros, tmp_path):
    """60 000 messages at 1 kHz: the bag closed on SIGINT holds each of them, in order."""
    processes, probe = ros
    publisher = _start_recorder(processes, probe, tmp_path / 'recorded')
    count = 60_000
    times = _publish(publisher, 1000.0, count)
    probe.spin_for(1.0)
    assert processes.stop('bag_recorder') == 0, processes.log('bag_recorder')
    assert _recorded(tmp_path / 'recorded', '/test/counter') == list(range(count))
    rate = (count - 1) / (times[-1] - times[0])
    assert rate == pytest.approx(1000.0, rel=0.02)
    print(f'\nrecorder: {count} in, {count} out at {rate:.1f} Hz')


def test_killed_recorder_loses_at_most_the_last_second(ros, tmp_path):
    """SIGKILL mid-recording (200 Hz): bag-repair gives every message but the last second's."""
    processes, probe = ros
    output = tmp_path / 'recorded'
    publisher = _start_recorder(processes, probe, output)
    times = _publish(publisher, 200.0, 700)  # 3.5 s
    killed = time.monotonic()
    assert processes.stop('bag_recorder', signal.SIGKILL) == -signal.SIGKILL
    assert not (output / 'metadata.yaml').exists()
    repaired = tmp_path / 'repaired'
    assert main(['bag-repair', str(output), '--out', str(repaired)]) == 0
    data = _recorded(repaired, '/test/counter')
    assert data == list(range(len(data)))  # a prefix: nothing lost before the last flush
    lost_s = killed - times[len(data)] if len(data) < len(times) else 0.0
    assert len(data) > 0 and lost_s <= 1.0 + LATENCY_S, lost_s
    print(f'\nkilled recorder: {len(data)} of {len(times)} recovered, lost the last '
          f'{lost_s:.2f} s')
