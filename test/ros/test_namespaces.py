"""Two arms side by side on one ROS domain, each pipeline in its own namespace.

The nodes' pipeline topics are relative names (:mod:`cbf_safety.ros.interface`): with no
namespace they resolve to the names other programs use (``/joint_command``,
``/safety_filter/barrier`` ...), and with ``-r __ns:=/arm1`` they move under ``/arm1``, while
``/diagnostics`` stays one absolute topic (a namespaced node's status is ``arm1/<node>``) and
the tracker's ``input_topics`` are used as given.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from cbf_safety.experiment.closed_loop import ExperimentConfig
from support.fault_helpers import DEEP, clearances, diagnostics_of
from support.node_harness import ROOT, RosProbe

PIPELINE = ('robot_driver_sim', 'delay_predictor', 'nominal_trajectory', 'safety_filter',
            'obstacle_tracker')
ARM1_MOCAP = '/arm1/vicon/box/box'  # absolute: used as given
ARM2_MOCAP = 'vicon/box/box'  # relative: /arm2/vicon/box/box
ARM1_BOX = (0.0, -2.5, 0.5)
"""The /arm1 box, still and far from the arm (its filter runs optimal and the arm moves)."""
ARM2_BOX = (0.8, 0.05, 0.5)
"""The /arm2 box, still, on the line both arms run (y from -0.4 to 0.4 m at x 0.8, z 0.5)."""

# Each node's own topics in the root namespace: today's names, which other programs use.
ROOT_NAMES = {
    'obstacle_tracker': (['/diagnostics', '/obstacle/state'], ['/vicon/box/box']),
    'delay_predictor': (['/predicted/joint_states', '/predicted/obstacle_state'],
                        ['/joint_command', '/joint_states', '/obstacle/state']),
    'nominal_trajectory': (['/nominal/accel'], ['/predicted/joint_states',
                                                '/safety_filter/speed_scale']),
    'safety_filter': (['/diagnostics', '/forward_position_controller/commands', '/joint_command',
                       '/safety_filter/barrier', '/safety_filter/markers',
                       '/safety_filter/timing'],
                      ['/joint_states', '/nominal/accel', '/obstacle/state',
                       '/predicted/joint_states', '/predicted/obstacle_state']),
    'robot_driver_sim': (['/diagnostics', '/joint_states', '/robot_description'],
                         ['/joint_command']),
}
ABSOLUTE = {'/diagnostics', '/vicon/box/box'}
"""Not moved by a namespace: the aggregator's topic and the tracker's (absolute) input."""

_RESOLVE = r'''
import json, sys
import rclpy
from cbf_safety.ros.nodes import (bag_recorder, delay_predictor, nominal_trajectory,
                                  obstacle_tracker, robot_driver_sim, safety_filter)
rclpy.init(args=sys.argv)
out = {}
for module, cls in [(obstacle_tracker, 'ObstacleTrackerNode'),
                    (delay_predictor, 'DelayPredictorNode'),
                    (nominal_trajectory, 'NominalTrajectoryNode'),
                    (safety_filter, 'SafetyFilterNode'),
                    (robot_driver_sim, 'RobotDriverSimNode'),
                    (bag_recorder, 'BagRecorderNode')]:
    node = getattr(module, cls)()
    hidden = ('/parameter_events', '/rosout')
    out[module.NODE] = (
        sorted({p.topic_name for p in node.publishers} - set(hidden)),
        sorted({s.topic_name for s in node.subscriptions} - set(hidden)))
    if module is safety_filter:
        out['command_pub'] = node.command_pub.topic_name
    if module is robot_driver_sim:
        out['command_topic'] = node.command_topic
    if module is obstacle_tracker:
        out['tracker_topics'] = sorted(node.topics.values())
    if module is bag_recorder:
        out['recorder_wanted'] = sorted(node.wanted)
    node.destroy_node()
rclpy.shutdown()
print('RESULT ' + json.dumps(out))
'''


def resolved_names(tmp_path: Path, *ros_args: str) -> dict[str, Any]:
    """Construct every node (not spun) in a child process; return its topics' resolved names."""
    params = tmp_path / 'recorder.yaml'
    params.write_text('/**/bag_recorder:\n  ros__parameters:\n'
                      f'    output: {tmp_path / "bag"}\n    topics: [joint_states]\n')
    env = dict(os.environ, ROS_DOMAIN_ID='0', ROS_AUTOMATIC_DISCOVERY_RANGE='OFF')
    done = subprocess.run(
        [sys.executable, '-c', _RESOLVE, '--ros-args', '--params-file', str(params), *ros_args],
        capture_output=True, text=True, timeout=120, cwd=ROOT, env=env,
        start_new_session=True)
    lines = [line for line in done.stdout.splitlines() if line.startswith('RESULT ')]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads(lines[-1][len('RESULT '):])


def test_with_no_namespace_the_resolved_names_are_unchanged_and_a_namespace_moves_them(
        tmp_path):
    """Root namespace: exactly today's names; /arm1: all under /arm1 but /diagnostics."""
    plain = resolved_names(tmp_path)
    for node, (publishers, subscriptions) in ROOT_NAMES.items():
        assert plain[node] == [publishers, subscriptions], node
    assert plain['command_pub'] == '/joint_command'
    assert plain['command_topic'] == '/joint_command'
    assert plain['tracker_topics'] == ['/vicon/box/box']
    assert plain['recorder_wanted'] == ['/joint_states', '/robot_description']

    (tmp_path / 'arm1').mkdir()
    moved = resolved_names(tmp_path / 'arm1', '-r', '__ns:=/arm1')

    def in_arm1(names: list[str]) -> list[str]:
        return sorted(n if n in ABSOLUTE else '/arm1' + n for n in names)

    for node, (publishers, subscriptions) in ROOT_NAMES.items():
        assert moved[node] == [in_arm1(publishers), in_arm1(subscriptions)], node
    assert moved['command_pub'] == moved['command_topic'] == '/arm1/joint_command'
    assert moved['tracker_topics'] == ['/vicon/box/box']  # absolute input: as given
    assert moved['recorder_wanted'] == ['/arm1/joint_states', '/arm1/robot_description']


def mocap_sample(probe: RosProbe, position: tuple[float, float, float]) -> TransformStamped:
    """A still box at ``position`` (m, world), stamped now."""
    msg = TransformStamped()
    msg.header.stamp = probe.node.get_clock().now().to_msg()
    msg.header.frame_id = 'world'
    msg.child_frame_id = 'vicon/box/box'
    t = msg.transform.translation
    t.x, t.y, t.z = position
    msg.transform.rotation.w = 1.0
    return msg


def positions(received: list[tuple[float, Any]]) -> np.ndarray:
    """Joint positions of every received JointState, one row each."""
    return np.array([list(msg.position) for _, msg in received])


def flange_y(received: list[tuple[float, Any]]) -> np.ndarray:
    """World y (m) of the flange control point at each received joint state."""
    robot = ExperimentConfig().robot()
    k = [p.name for p in robot.control_points].index('flange')
    zero = np.zeros(robot.n)
    return np.array([robot.snapshot(np.array(msg.position), zero).positions[k, 1]
                     for _, msg in received])


def test_two_arms_in_namespaces_on_one_domain_each_keep_their_own_obstacle_clear(ros):
    """Two pipelines, /arm1 and /arm2, on one domain; each arm's mocap shows its own box.

    Both arms stand at the same place in the world and run the same line. /arm1's box is
    far away, so /arm1's arm runs the line to where /arm2's box stands and beyond; /arm2's
    box stands on the line, so /arm2's filter stops its arm short of it, clear of it at every
    measured state. So neither pipeline sees the other's box, commands or states. Each
    filter is the only publisher on its own command topic, and each driver has one.
    """
    processes, probe = ros
    commands = {arm: probe.record(f'/{arm}/joint_command', JointState, DEEP)
                for arm in ('arm1', 'arm2')}
    states = {arm: probe.record(f'/{arm}/joint_states', JointState, DEEP)
              for arm in ('arm1', 'arm2')}
    barriers = probe.record('/arm2/safety_filter/barrier', Float64MultiArray, DEEP)
    diagnostics = probe.record('/diagnostics', DiagnosticArray, DEEP)
    root_commands = probe.record('/joint_command', JointState, DEEP)
    # Ten nodes on two cores: the commands and states at 50 Hz instead of 125 Hz.
    overrides = {'safety_filter': ['rate:=50.0'], 'robot_driver_sim': ['rate:=50.0']}
    for arm, mocap in (('arm1', ARM1_MOCAP), ('arm2', ARM2_MOCAP)):
        overrides['obstacle_tracker'] = [f'input_topics:=[{mocap}]']
        for node in PIPELINE:
            processes.start(node, *overrides.get(node, []), namespace=f'/{arm}')
    for arm in ('arm1', 'arm2'):
        for node in PIPELINE:
            probe.parameters(f'/{arm}/{node}', timeout=30.0)

    boxes = {'/arm1/vicon/box/box': ARM1_BOX, '/arm2/vicon/box/box': ARM2_BOX}
    publishers = {topic: probe.node.create_publisher(TransformStamped, topic,
                                                     qos_profile_sensor_data)
                  for topic in boxes}
    assert probe.spin_until(lambda: all(p.get_subscription_count() == 1
                                        for p in publishers.values()), 10.0)
    played: dict[str, list[tuple[float, Any]]] = {topic: [] for topic in boxes}

    def publish() -> None:
        for topic, publisher in publishers.items():
            msg = mocap_sample(probe, boxes[topic])
            publisher.publish(msg)
            played[topic].append((0.0, msg))

    probe.node.create_timer(0.01, publish)

    def optimal(arm: str) -> bool:
        return any(r['fallback'] == 'optimal'
                   for r in diagnostics_of(diagnostics, f'{arm}/safety_filter'))

    assert probe.spin_until(lambda: optimal('arm1') and optimal('arm2'), 30.0), [
        r['message'] for r in diagnostics_of(diagnostics, 'arm2/safety_filter')][-5:]
    started = len(states['arm2'])

    def arm1_passed_the_arm2_box() -> bool:  # /arm1 never sees /arm2's box
        return bool(states['arm1']) and flange_y(states['arm1'][-1:])[0] > ARM2_BOX[1] + 0.1

    # At 0.25 m/s the line's reference passes y = 0.15 after 2.2 s; a loaded machine is slower.
    passed = probe.spin_until(arm1_passed_the_arm2_box, 30.0)
    probe.spin_for(1.0)  # and enough of /arm2 held at its box to judge, however loaded
    probe.spin_until(lambda: len(states['arm2']) - started > 200, 10.0)

    logs = {key: processes.log(key)[-2000:] for key in processes.processes}
    for key, process in processes.processes.items():
        assert process.poll() is None, logs[key]
        assert 'Traceback' not in processes.log(key), logs[key]

    # Both filters command their own arm; nothing on the root namespace's topic.
    assert len(commands['arm1']) > 100 and len(commands['arm2']) > 100  # 250 each in 5 s
    assert not root_commands
    # /arm1 ran through the place where /arm2's box stands: it never saw that box.
    assert passed, (flange_y(states['arm1'][-1:]), [
        (r['fallback'], r['rate_hz']) for r in diagnostics_of(diagnostics, 'arm1/safety_filter')])
    # /arm2 stopped short of its box and kept clear of it at every measured state.
    arm2_y = flange_y(states['arm2'][started:])
    assert arm2_y.max() < ARM2_BOX[1] - 0.05, arm2_y.max()
    clear = clearances(states['arm2'][started:], played['/arm2/vicon/box/box'])
    assert clear.size > 100 and clear.min() > 0.0, clear.min()
    # Its filter held it there: the barrier of eq. (17) came down to the boundary (h ≈ 0
    # includes the 5 cm safety margin; the distance above is without it).
    h = np.array([min(msg.data) for _, msg in barriers if np.all(np.isfinite(msg.data))])
    assert h.size > 100 and h.min() < 0.1, h.min()
    arm2_all = flange_y(states['arm2'])  # from its start, before both filters were optimal
    assert arm2_all[0] < arm2_all.max() - 0.05  # it did move towards the box before stopping
    # One publisher on each command topic, as the filters and the drivers count it.
    for arm in ('arm1', 'arm2'):
        reports = diagnostics_of(diagnostics, f'{arm}/safety_filter')
        assert reports and {r['command_publishers'] for r in reports} == {'1'}, arm
        driver = diagnostics_of(diagnostics, f'{arm}/robot_driver_sim')
        assert driver and {r['command_publishers'] for r in driver} <= {'0', '1'}, arm
        assert driver[-1]['command_publishers'] == '1', arm
        assert probe.node.count_publishers(f'/{arm}/joint_command') == 1
    assert not diagnostics_of(diagnostics, 'safety_filter')  # no un-namespaced status
