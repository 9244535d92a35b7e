"""``robot_driver_sim``: a simulated position-streamed robot with a fixed delay.

Stands in for the FANUC controller of Fig. 11 (Section VII): commands arrive on
``/joint_command`` as they would through Remote Motion Interface, and ``/joint_states``
reports at ``rate`` what High Speed Position Output would: the position the robot is at now,
which is the command sent ``delay`` seconds ago, ``q_cur(t) = q_cmd(t − τ)``
(:class:`DelayLineRobot`; a command counts from its header stamp). Before the first command
takes effect the robot stands at ``initial_positions``; when the commands stop it holds the
last position at zero velocity, as a real controller does.

A robot driver is where the robot's description comes from: the node also publishes the
URDF text on ``/robot_description`` (``std_msgs/String``, latched).
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.simulated_robot import DelayLineRobot
from cbf_safety.nodes.common import (CbfNode, LATCHED_QOS, NodeParameters, STATE_QOS,
                                     joint_arrays_or_warn, joint_state_msg, load_robot, now_s,
                                     spin_node, stamp_to_ns, stamp_to_s, urdf_text)

NODE = 'robot_driver_sim'
MAX_COMMAND_RATE_HZ = 2000.0
"""Fastest command stream the delay line holds (the largest ``rate`` a node accepts)."""


class RobotDriverSimNode(CbfNode):
    """Delays the command stream by τ and reports it as ``/joint_states``."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        robot = load_robot(self.params['robot_description'])
        self.joint_names = list(robot.joint_names)
        q0 = np.array(self.params['initial_positions'], dtype=float)
        if q0.shape != (robot.n,):
            raise ConfigError(f'initial_positions needs {robot.n} values (one per joint of '
                              f'{robot.urdf_path.name}), got {q0.shape[0]}')
        self.robot = DelayLineRobot(float(self.params['delay']), q0,
                                    max_rate_hz=MAX_COMMAND_RATE_HZ)
        self.commands = 0
        self.state_pub = self.create_publisher(JointState, '/joint_states', STATE_QOS)
        self.description_pub = self.create_publisher(String, '/robot_description', LATCHED_QOS)
        self.description_pub.publish(String(data=urdf_text(self.params['robot_description'])))
        self.create_subscription(JointState, '/joint_command', self._on_command, STATE_QOS)
        self.create_timer(1.0 / float(self.params['rate']), self._publish_state)
        self.get_logger().info(f'{robot.n} joints, delay {self.robot.delay_s:g} s, '
                               f'/joint_states at {self.params["rate"]:g} Hz')

    def _on_command(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names, '/joint_command')
        if joints is None:
            return
        q, v = joints
        stamp = stamp_to_s(msg.header.stamp) if stamp_to_ns(msg.header.stamp) else now_s(self)
        try:
            self.robot.command(stamp, q, v if len(msg.velocity) else None)
        except ValueError as err:
            self.get_logger().warn(f'/joint_command dropped: {err}', throttle_duration_sec=5.0)
            return
        self.commands += 1

    def _publish_state(self) -> None:
        now = now_s(self)
        try:
            q, v = self.robot.state(now)
        except ValueError as err:
            self.get_logger().error(str(err), throttle_duration_sec=5.0)
            return
        self.state_pub.publish(joint_state_msg(now, self.joint_names, q, v))


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(RobotDriverSimNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
