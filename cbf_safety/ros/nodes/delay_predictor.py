"""``delay_predictor``: the robot and the obstacle at the time a command takes effect.

Section VII-B: the robot follows its position command with a fixed delay τ,
``q_cur(t) = q_cmd(t − τ)``, so a command computed at t acts at t + τ, and the safety filter
must reason about the robot and the obstacle then. This node wraps the core
:class:`DelayPredictor` (Smith-predictor form, see its module):

- every ``/joint_command`` sent to the robot is recorded at its header stamp;
- on each ``/joint_states`` measurement (stamp t) it publishes ``/predicted/joint_states``,
  the joint state at t + τ, stamped t + τ;
- on each ``/obstacle/state`` it publishes ``/predicted/obstacle_state``: the estimates
  extrapolated (constant velocity, or constant acceleration with ``predict_acceleration``)
  to now + τ, stamped now + τ (the time the prediction refers to), the estimate's own stamp
  kept in the point's ``time_from_start`` (now + τ − estimate stamp), so that the filter
  judges the age of the measurement, not of the prediction (a stream of old or
  future-stamped estimates, e.g. from a host whose clock is off, is not made fresh here).

With ``delay`` = 0 both predictions are the inputs, restamped.
"""

from __future__ import annotations

import math

import numpy as np
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory

from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig, pipeline_config
from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import (joint_arrays_or_warn, joint_state_msg, now_s,
                                        obstacle_state_msg, obstacle_states, stamp_to_s)
from cbf_safety.ros.interface import STATE_QOS
from cbf_safety.ros.node_parameters import NodeParameters
from cbf_safety.ros.robot_description import load_robot
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'delay_predictor'


class DelayPredictorNode(CbfNode):
    """Publishes the predicted joint and obstacle states at t + τ (Section VII-B)."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        self.params.on_change(self._apply)
        robot = load_robot(self.params['robot_description'])
        self.joint_names = list(robot.joint_names)
        self.delay = float(self.params['delay'])
        # Robot prediction (holds the command history) and obstacle extrapolation.
        self.predictor = DelayPredictor(self._config(), robot.n, max_rate_hz=2000.0)
        self.obstacle_predictor = DelayPredictor(self._config(), 1)
        self.joints_pub = self.create_publisher(JointState, interface.PREDICTED_JOINT_STATES,
                                                STATE_QOS)
        self.obstacle_pub = self.create_publisher(MultiDOFJointTrajectory,
                                                  interface.PREDICTED_OBSTACLE_STATE, STATE_QOS)
        self.states_sub = self.create_subscription(JointState, interface.JOINT_STATES,
                                                   self._on_joint_states, STATE_QOS)
        self.command_sub = self.create_subscription(JointState, interface.JOINT_COMMAND,
                                                    self._on_command, STATE_QOS)
        self.obstacle_sub = self.create_subscription(MultiDOFJointTrajectory,
                                                     interface.OBSTACLE_STATE, self._on_obstacle,
                                                     STATE_QOS)
        self.get_logger().info(f'predicting {self.delay:g} s ahead')

    def _config(self) -> DelayPredictorConfig:
        return pipeline_config(self.delay, bool(self.params['predict_acceleration']))

    def _apply(self, _values: dict, _changed: set[str]) -> None:
        # Only predict_acceleration can change: it concerns the (stateless) obstacle
        # extrapolation, so the robot's command history is kept.
        self.obstacle_predictor = DelayPredictor(self._config(), 1)

    def _on_command(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names,
                                      self.command_sub.topic_name)
        if joints is None:
            return
        q, v = joints
        stamp = stamp_to_s(msg.header.stamp)
        try:
            self.predictor.record_command(stamp, q, v)
        except ValueError:
            # A stamp that does not advance: the command source restarted (or sim time
            # jumped back). The old history says nothing about the new stream.
            self.log_throttled(5.0, 'warn', f'{self.command_sub.topic_name} stamps went '
                               'backwards; history restarted')
            self.predictor.reset()
            self.predictor.record_command(stamp, q, v)

    def _on_joint_states(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names,
                                      self.states_sub.topic_name)
        if joints is None:
            return
        q, v = joints
        stamp = stamp_to_s(msg.header.stamp)
        q_pred, v_pred = self.predictor.predict_robot(stamp, q, v)
        self.joints_pub.publish(joint_state_msg(stamp + self.delay, self.joint_names, q_pred,
                                                v_pred))

    def _on_obstacle(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            states = obstacle_states(msg)
        except ValueError as err:
            self.log_throttled(5.0, 'warn', f'{self.obstacle_sub.topic_name} ignored: {err}')
            return
        target = now_s(self) + self.delay
        if not math.isfinite(target):
            return
        if states.names:
            p, v, a = self.obstacle_predictor.predict_obstacle(
                states.stamp_s, states.positions, states.velocities, states.accelerations,
                target)
        else:
            p = v = a = np.zeros((0, 3))
        self.obstacle_pub.publish(obstacle_state_msg(ObstacleStates(
            target, states.names, p, v, a, states.source_stamp_s, states.radii)))


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(DelayPredictorNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
