"""A person on a PoseArray source, through the whole live pipeline over DDS.

The tracker takes ``/poses`` (``pose_array_topics``, no TransformStamped input), the bag
player plays a person who reaches a hand onto the arm's line (``support.person``): every
keypoint's sphere (its own radius from ``pose_array_radii``) stays clear of the arm's, the
radii reach the filter in ``/obstacle/state``, and the arm works while nobody is in view
(the empty arrays are news, not stale data) — before the person comes and after they left.
With the filter's ``method:=ssm`` the same run is ISO/TS 15066 speed and separation
monitoring: the filter publishes the speed scale, the line task obeys it, and a protective
stop (s = 0) brings the arm to rest.
"""

from __future__ import annotations

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from cbf_safety.core.obstacle_inputs import PERSON_KEYPOINT_RADII_M
from cbf_safety.experiment.closed_loop import ExperimentConfig
from support.fault_helpers import DEEP, diagnostics_of, stamp_s
from support.node_harness import RosProbe
from support.person import ENTERS_S, LEAVES_S, TOPIC, person_bag
from test_faults import PIPELINE, Recording

MAX_GAP_S = 0.1


def _clearances(states, poses) -> tuple[np.ndarray, np.ndarray]:
    """(stamps s, smallest sphere-to-sphere distance m) of each joint state with a person.

    Every keypoint with its radius, interpolated between the PoseArrays the probe received.
    """
    config = ExperimentConfig()
    robot = config.robot()
    arm_radii = np.array([p.radius for p in robot.control_points])
    frames = sorted((stamp_s(m), m) for _, m in poses if len(m.poses))
    t = np.array([s for s, _ in frames])
    p = np.array([[[q.position.x, q.position.y, q.position.z] for q in m.poses]
                  for _, m in frames])
    radii = np.maximum(np.array(PERSON_KEYPOINT_RADII_M), config.filter.obstacle_radius)
    stamps, out = [], []
    zero = np.zeros(robot.n)
    for _, msg in states:
        now = stamp_s(msg)
        k = int(np.searchsorted(t, now))
        if k == 0 or k == t.size or t[k] - t[k - 1] > MAX_GAP_S:
            continue
        w = (now - t[k - 1]) / (t[k] - t[k - 1])
        person = (1.0 - w) * p[k - 1] + w * p[k]                      # (6, 3)
        arm = robot.snapshot(np.array(msg.position), zero).positions  # (k, 3)
        gaps = np.linalg.norm(arm[:, None] - person[None], axis=2) - arm_radii[:, None] \
            - radii[None]
        stamps.append(now)
        out.append(float(np.nanmin(gaps)))
    return np.array(stamps), np.array(out)


def _run_person(processes, probe, tmp_path, filter_overrides: tuple[str, ...] = (),
                remaps: dict[str, tuple[str, ...]] | None = None):
    """Play the person bag through the pipeline; return the recording, poses, reports.

    ``remaps``: ``from:=to`` rules per node.
    """
    assert isinstance(probe, RosProbe)
    bag = person_bag(tmp_path / 'person')
    run = Recording(probe)
    poses = probe.record(TOPIC, PoseArray, qos_profile_sensor_data)
    reports = probe.record('/obstacle/state', MultiDOFJointTrajectory, DEEP)
    overrides = {'obstacle_tracker': ("input_topics:=['']", f'pose_array_topics:=[{TOPIC}]'),
                 'safety_filter': filter_overrides}
    for node in PIPELINE:
        processes.start(node, *overrides.get(node, ()), remaps=(remaps or {}).get(node, ()))
    for node in PIPELINE:
        probe.parameters(node, timeout=30.0)
    player = processes.start('bag_player', f'bag:={bag}')
    assert probe.spin_until(lambda: player.poll() is not None, 60.0), processes.log('bag_player')
    probe.spin_for(0.3)
    assert player.returncode == 0, processes.log('bag_player')
    return run, poses, reports


def _flange_speeds(states, start: float) -> tuple[np.ndarray, np.ndarray]:
    """(times s from ``start``, flange speed m/s) between consecutive joint states."""
    robot = ExperimentConfig().robot()
    zero = np.zeros(robot.n)
    t = np.array([stamp_s(msg) - start for _, msg in states])
    x = np.array([robot.snapshot(np.array(msg.position), zero).task_position
                  for _, msg in states])
    speed = np.linalg.norm(np.diff(x, axis=0), axis=1) / np.maximum(np.diff(t), 1e-6)
    return t[1:], speed


def test_a_person_on_a_pose_array_is_kept_clear_of_and_the_arm_works_when_nobody_is_there(
        ros, tmp_path):
    """No keypoint sphere touched; radii in /obstacle/state; the flange moves before and after."""
    processes, probe = ros
    drawn = probe.record('/safety_filter/markers', MarkerArray, DEEP)
    run, poses, reports = _run_person(processes, probe, tmp_path)
    stamps, distances = _clearances(run.states, poses)
    assert distances.size > 500, processes.log('obstacle_tracker')
    assert distances.min() > 0.0, distances.min()
    assert distances.min() < 0.2  # the hand came close: the filter had work to do

    named = [m for _, m in reports if len(m.joint_names) == 6]
    assert named, processes.log('obstacle_tracker')
    last = named[-1]
    radius = {n: v.angular.x for n, v in zip(last.joint_names, last.points[0].velocities)}
    assert radius['poses/1'] == PERSON_KEYPOINT_RADII_M[1]     # the torso's 0.2 m
    assert radius['poses/4'] == PERSON_KEYPOINT_RADII_M[4]     # a hand's 0.08 m
    assert any(len(m.joint_names) == 0 for _, m in reports)    # "nobody in view"
    # What RViz draws: the four link capsules (a cylinder and two ends each) and, while the
    # person is there, their six keypoints as the filter kept clear of them.
    assert drawn, processes.log('safety_filter')
    kinds = [[m.type for m in msg.markers if m.ns == 'link_capsules'] for _, msg in drawn]
    assert all(k == [Marker.CYLINDER, Marker.SPHERE, Marker.SPHERE] * 4 for k in kinds)
    assert max(sum(m.ns == 'obstacle' for m in msg.markers) for _, msg in drawn) >= 6

    t, speed = _flange_speeds(run.states, min(stamp_s(m) for _, m in poses))
    before = (t > 0.3) & (t < ENTERS_S - 0.1)
    after = t > LEAVES_S + 0.5
    assert speed[before].max() > 0.1, 'the arm waited for a person who was not there'
    assert speed[after].max() > 0.1, 'the arm did not resume after the person left'
    levels = {r['level'] for r in diagnostics_of(run.diagnostics, 'obstacle_tracker')}
    print(f'\nperson on /poses live: min clearance {distances.min() * 1000:.1f} mm, '
          f'tracker levels {sorted(levels)}')


@pytest.mark.parametrize('task', ['obeys', 'deaf'])
def test_ssm_live_stops_the_arm_while_the_person_is_near_and_lets_it_work_when_nobody_is(
        ros, tmp_path, task):
    """method:=ssm: s = 1 with nobody in view, a protective stop (s = 0) at rest, then work.

    ``deaf``: the line task never hears the speed scale (its topic remapped away, as a task
    node of one's own that knows nothing of it) and runs at full speed: the filter's own
    protective stop still brings the arm to rest while s = 0.
    """
    processes, probe = ros
    scales = probe.record('/safety_filter/speed_scale', Float64, DEEP)
    remaps = {'nominal_trajectory': ('safety_filter/speed_scale:=nobody_listens',)}
    run, poses, _ = _run_person(processes, probe, tmp_path, ('method:=ssm',),
                                remaps if task == 'deaf' else None)
    probe.spin_for(0.5)  # the bag is over: the tracker falls silent, the estimate ages
    assert 'SSM (ISO/TS 15066' in processes.log('safety_filter')
    assert scales[-1][1].data == 0.0, 'an old estimate must be a protective stop, not s = 1'
    start = min(stamp_s(m) for _, m in poses)
    # The scale's receive times on the bag's clock (poses are stamped as they are played).
    offset = np.median([stamp_s(m) - t for t, m in poses]) - start
    s_t = np.array([t for t, _ in scales]) + offset
    s = np.array([m.data for _, m in scales])
    assert s.size > 500 and np.all((s >= 0.0) & (s <= 1.0))
    nobody = s[s_t < ENTERS_S - 0.1]
    assert nobody.max() == 1.0, 'never at full speed with nobody there'
    assert nobody[np.argmax(nobody == 1.0):].min() == 1.0, 'slowed with nobody there'
    stopped = s == 0.0
    assert stopped[(s_t > ENTERS_S) & (s_t < LEAVES_S)].any(), 'no protective stop'
    reports = diagnostics_of(run.diagnostics, 'safety_filter')
    # The filter's own words for the time after they left (the clock of the receive times).
    said_after = sorted({r['message'] for r in reports if r['received'] + offset > LEAVES_S})
    # How late the keypoints came, beyond the quickest (a loaded machine's player and probe).
    late_s = np.array([t - stamp_s(m) for t, m in poses])
    late_s -= late_s.min()
    assert s[s_t > LEAVES_S + 0.5].max() == 1.0, f'not back to full speed after they left: ' \
        f'{said_after}; keypoints up to {late_s.max():.3f} s late'

    # Once the scale has been 0 for T_r + T_s (0.37 s at the default limits), the arm is at
    # rest (a mean flange speed under 5 mm/s) for as long as it stays 0.
    t, speed = _flange_speeds(run.states, start)
    settle = 0.5
    change = np.flatnonzero(np.diff(stopped.astype(int))) + 1
    edges = np.concatenate([[0], change, [s.size]])
    held = [(s_t[a], s_t[b - 1]) for a, b in zip(edges[:-1], edges[1:])
            if stopped[a] and s_t[b - 1] - s_t[a] > settle + 0.2]
    assert held, 'no protective stop long enough to judge'
    for first, last in held:
        inside = (t > first + settle) & (t < last)
        assert inside.any() and speed[inside].mean() < 0.005, (first, last, speed[inside])
    assert speed[t > LEAVES_S + 0.5].max() > 0.1, 'the arm did not resume after the person left'
    stops = sum(int(r.get('protective_stop_cycles', 0)) for r in reports)
    assert stops > 0, 'the filter never braked for SSM itself'  # it does, task or not
    print(f'\nSSM live ({task} task): {len(held)} protective stop(s) of '
          f'{sum(b - a for a, b in held):.1f} s held at rest')
