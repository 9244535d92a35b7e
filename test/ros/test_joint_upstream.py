"""The filter between a joint-space upstream and the robot: MoveIt Servo's two output types.

MoveIt Servo (or a trajectory controller's output, a teleoperation node) streams joint
targets as ``trajectory_msgs/JointTrajectory`` or ``std_msgs/Float64MultiArray``; remapped to
the filter's ``nominal/joint_trajectory`` or ``nominal/joint_positions`` (``nominal_input``),
the filter takes the arm there under its barriers and limits, and brakes when the stream
stops.
"""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from cbf_safety.experiment.closed_loop import ExperimentConfig
from cbf_safety.experiment.parameters import START_POSITIONS
from support.fault_helpers import DEEP, diagnostics_of

NAMES = list(ExperimentConfig().robot().joint_names)
TARGET = np.array(START_POSITIONS) + np.array([0.3, -0.1, 0.1, 0.0, 0.0, 0.0])
V_MAX = 2.0
BOX = (0.0, -2.5, 0.5)  # far away: nothing binds


def _trajectory(target: np.ndarray) -> JointTrajectory:
    """Servo's JointTrajectory: its own joint order, stamp 0 ("start at once")."""
    order = NAMES[::-1]
    msg = JointTrajectory(joint_names=order)
    msg.points = [JointTrajectoryPoint(positions=[float(target[NAMES.index(n)]) for n in order],
                                       velocities=[0.0] * len(order))]
    return msg


def _positions(target: np.ndarray) -> Float64MultiArray:
    return Float64MultiArray(data=[float(x) for x in target])


@pytest.mark.parametrize('kind, topic, msg_type, make', [
    ('joint_trajectory', '/nominal/joint_trajectory', JointTrajectory, _trajectory),
    ('joint_positions', '/nominal/joint_positions', Float64MultiArray, _positions),
])
def test_a_streamed_joint_target_drives_the_arm_and_its_loss_brakes_it(ros, kind, topic,
                                                                       msg_type, make):
    processes, probe = ros
    states = probe.record('/joint_states', JointState, DEEP)
    commands = probe.record('/joint_command', JointState, DEEP)
    diagnostics = probe.record('/diagnostics', DiagnosticArray, DEEP)
    for node in ('robot_driver_sim', 'delay_predictor', 'obstacle_tracker'):
        processes.start(node)
    processes.start('safety_filter', f'nominal_input:={kind}')
    probe.parameters('safety_filter', timeout=30.0)
    mocap = probe.node.create_publisher(TransformStamped, '/vicon/box/box',
                                        qos_profile_sensor_data)
    targets = probe.node.create_publisher(msg_type, topic, 10)
    assert probe.spin_until(lambda: targets.get_subscription_count() == 1
                            and mocap.get_subscription_count() == 1, 20.0)

    def box() -> TransformStamped:
        msg = TransformStamped()
        msg.header.stamp = probe.node.get_clock().now().to_msg()
        msg.header.frame_id, msg.child_frame_id = 'world', 'vicon/box/box'
        msg.transform.translation.x, msg.transform.translation.y, \
            msg.transform.translation.z = BOX
        msg.transform.rotation.w = 1.0
        return msg

    streaming = [True]
    bad = Float64MultiArray(data=[0.0, 1.0]) if msg_type is Float64MultiArray else \
        JointTrajectory(joint_names=['nope'], points=[JointTrajectoryPoint(positions=[0.0])])
    bad_left = [25]  # the first half second: a malformed target before each good one

    def send() -> None:
        if bad_left[0] > 0:  # refused with a (throttled) warning, nothing else happens;
            bad_left[0] -= 1  # sent more than once: the first may precede discovery
            targets.publish(bad)
        if streaming[0]:
            targets.publish(make(TARGET))

    probe.node.create_timer(0.01, lambda: mocap.publish(box()))
    probe.node.create_timer(0.02, send)

    def arrived() -> bool:
        return bool(states) and np.abs(np.array(states[-1][1].position) - TARGET).max() < 0.01

    assert probe.spin_until(arrived, 20.0), (np.array(states[-1][1].position) - TARGET,
                                             processes.log('safety_filter')[-1500:])
    speeds = np.abs([list(m.velocity) for _, m in commands]).max()
    assert speeds <= V_MAX + 1e-9
    reports = diagnostics_of(diagnostics, 'safety_filter')
    assert any(r['fallback'] == 'optimal' for r in reports)
    assert 'ignored' in processes.log('safety_filter')  # the malformed target

    streaming[0] = False  # the upstream stops: the arm is braked and held
    probe.spin_for(1.5)
    last = diagnostics_of(diagnostics, 'safety_filter')[-1]
    assert last['fallback'] == 'stale' and 'joint target' in last['message'], last
    held = [m for t, m in commands[-20:]]
    assert all(np.all(np.array(m.velocity) == 0.0) for m in held)
    for key in processes.processes:
        assert 'Traceback' not in processes.log(key), processes.log(key)
