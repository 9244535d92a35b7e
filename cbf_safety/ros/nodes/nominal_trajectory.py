"""``nominal_trajectory``: the task's desired flange acceleration u_des of eq. (18).

Section VII-B: the robot tracks a straight line back and forth. On each
``/predicted/joint_states`` (the robot at the time a command takes effect) the node computes
the task frame's pose and twist with the robot model (eq. (16) kinematics) and runs the core
:class:`LineTask` (a waiting reference and a Cartesian PD law), publishing u_des as
``/nominal/accel`` (``geometry_msgs/AccelStamped``, world frame, linear m/s², angular
rad/s²) stamped with the stamp of the state it was computed from. The flange holds the
"pointing down" orientation the start pose has.

With the filter's ``method: ssm`` the line task obeys ISO/TS 15066 speed and separation
monitoring: the reference's speed is at most the speed scale s on
``/safety_filter/speed_scale`` (``std_msgs/Float64``, the smallest of those received in the
last 50 ms, so a second publisher cannot raise it), and s = 0 (a protective stop) once the
newest is older than 0.25 s. Before any speed scale is heard the task runs at full speed
(the CBF filter publishes none; with SSM the filter brakes by itself at s = 0).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from geometry_msgs.msg import AccelStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from cbf_safety.core.nominal_task import FLANGE_DOWN
from cbf_safety.core.nominal_task import LineTask
from cbf_safety.experiment.parameters import line_task_config as task_config
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import joint_arrays_or_warn, now_s, stamp_to_s
from cbf_safety.ros.interface import STATE_QOS, WORLD_FRAME
from cbf_safety.ros.node_parameters import NodeParameters, validated
from cbf_safety.ros.robot_description import load_robot
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'nominal_trajectory'
SCALE_WINDOW_S = 0.05
"""The speed scales received within this long of the newest count (the smallest wins), s."""


class NominalTrajectoryNode(CbfNode):
    """Line task on the predicted robot state; publishes ``/nominal/accel``."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        self.params.validator = validated(task_config)
        self.params.on_change(self._apply)
        self.robot = load_robot(self.params['robot_description'],
                                task_frame=self.params['task_frame'])
        self.task = LineTask(task_config(self.params.values), FLANGE_DOWN)
        self.accel_pub = self.create_publisher(AccelStamped, interface.NOMINAL_ACCEL, STATE_QOS)
        self.state_sub = self.create_subscription(JointState, interface.PREDICTED_JOINT_STATES,
                                                  self._on_state, STATE_QOS)
        self._scales: deque[tuple[float, float]] = deque(maxlen=64)  # (received s, s)
        self.scale_sub = self.create_subscription(Float64, interface.SPEED_SCALE,
                                                  self._on_scale, STATE_QOS)
        cfg = self.task.config
        self.get_logger().info(
            f'line {np.round(cfg.line_start, 3).tolist()} -> '
            f'{np.round(cfg.line_end, 3).tolist()} m at {cfg.speed:g} m/s, '
            f'task frame {self.params["task_frame"]}')

    def _apply(self, values: dict[str, Any], changed: set[str]) -> None:
        config = task_config(values)
        if changed & {'line_start', 'line_end'}:
            self.task = LineTask(config, FLANGE_DOWN)  # a new line: start from its start
            self.get_logger().info('new line: the reference restarts at line_start')
        else:
            self.task.config = config

    def _on_scale(self, msg: Float64) -> None:
        value = msg.data if math.isfinite(msg.data) else 0.0
        self._scales.append((now_s(self), min(max(value, 0.0), 1.0)))

    def speed_scale(self) -> float:
        """Return the speed scale the task obeys now (see the module docstring)."""
        if not self._scales:
            return 1.0
        newest = self._scales[-1][0]
        if now_s(self) - newest > interface.SPEED_SCALE_TIMEOUT_S:
            self.log_throttled(5.0, 'warn',
                               f'{self.scale_sub.topic_name} silent: stopping the task')
            return 0.0
        return min(s for t, s in self._scales if t >= newest - SCALE_WINDOW_S)

    def _on_state(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.robot.joint_names,
                                      self.state_sub.topic_name)
        if joints is None:
            return
        q, v = joints
        snap = self.robot.snapshot(q, v)
        twist = snap.task_jacobian @ v
        u_des = self.task.update(stamp_to_s(msg.header.stamp), snap.task_position,
                                 snap.task_rotation, twist[:3], twist[3:],
                                 self.speed_scale())
        out = AccelStamped()
        out.header.stamp = msg.header.stamp
        out.header.frame_id = WORLD_FRAME
        out.accel.linear.x, out.accel.linear.y, out.accel.linear.z = (
            float(u_des[0]), float(u_des[1]), float(u_des[2]))
        out.accel.angular.x, out.accel.angular.y, out.accel.angular.z = (
            float(u_des[3]), float(u_des[4]), float(u_des[5]))
        self.accel_pub.publish(out)


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(NominalTrajectoryNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
