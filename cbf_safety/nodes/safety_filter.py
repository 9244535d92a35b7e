"""``safety_filter``: the eq. (18) CBF safety filter at the robot's command rate.

The "CBF-based safety optimization" block of Fig. 11 (Section VII). A timer at ``rate`` (the
node clock, so ``use_sim_time`` is honoured) runs one cycle of the core
:class:`ArmSafetyFilter` at time t:

1. inputs, all referring to t + τ, the time a command sent now takes effect (Section VII-B):
   the newest ``/predicted/joint_states``, ``/predicted/obstacle_state`` (carried from its
   stamp to t + τ with its velocity and acceleration, a few ms; when the mocap stream
   pauses for more than ``CARRY_LIMIT_S``, held and moved on at constant velocity, both
   kept clear of, rather than extrapolated along a guessed path) and ``/nominal/accel``
   (u_des);
2. when any of them is older than ``obstacle_timeout`` (its stamp against t + τ), or none
   has arrived yet, no QP is trusted: :meth:`ArmSafetyFilter.brake` (which holds once
   stopped); otherwise :meth:`ArmSafetyFilter.step`, the QP with the barrier rows of
   eq. (17) for every control point and obstacle;
3. the integrated command goes out on ``/joint_command`` (positions and velocities in URDF
   order, what FANUC's Remote Motion Interface would stream), h per control point on
   ``/safety_filter/barrier``.

The command chain starts at the first predicted joint state. ``/diagnostics`` (10 Hz)
summarises the cycles since the last report: level OK (every QP optimal), WARN (relaxed QP,
stale data, waiting for data) or ERROR (the stop fallback); key-values ``gamma``, ``min_h``
(smallest h), ``solve_time_us`` (largest QP solve time), ``active_constraints`` (of the last
QP), ``fallback`` (the worst of optimal/relaxed/stale/stop), ``rate_hz`` and
``late_cycles`` (cycles more than 1.5 periods after the previous one), both on the node
clock, and ``step_time_us`` (largest whole filter step). ``/safety_filter/markers`` (10 Hz)
shows the control-point spheres coloured by h, the obstacle now and the predicted obstacle
the filter used.

``/safety_filter/timing`` (``sensor_msgs/TimeReference``, one per command, published right
after it) says which obstacle data each command used: ``header.stamp`` is the command's own
stamp (that of the ``/joint_command`` just sent, the start of the cycle on the node clock),
``time_ref`` the ``header.stamp`` of the motion-capture sample behind the obstacle estimate
the cycle used, ``source`` ``'mocap'``. ``time_ref`` is 0 with ``source`` ``'none'`` for a
cycle that used no estimate (stale data), ``'unknown'`` while the sample of the estimate in
use has not been found (its ``/obstacle/state`` not yet received). The delay predictor
stamps its prediction with the time it refers to (t + τ), so the sample is found through
the tracker's ``/obstacle/state`` (stamped with the sample's time), which the node also
subscribes to for this: the prediction carries the tracker's acceleration over unchanged
(its velocity, under constant-velocity prediction), which identifies the estimate it was
made from. ``cbf_safety bench`` measures the mocap-to-command latency and the missed
deadlines from this topic.

``gamma`` and the other filter parameters not marked read-only can be set while running;
a value the core refuses is refused with its reason and the old value kept.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from rclpy.duration import Duration
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import MultiDOFJointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from cbf_safety.core.arm_safety_filter import (ArmCommand, ArmSafetyFilter,
                                               ArmSafetyFilterConfig, ObstacleSet)
from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
from cbf_safety.nodes.common import (STATE_QOS, WORLD_FRAME, CbfNode, NodeParameters,
                                     ObstacleStates, diagnostic_status, joint_arrays_or_warn,
                                     joint_state_msg, load_robot,
                                     now_s, obstacle_states, one_line, per_joint, s_to_stamp,
                                     spin_node, stamp_to_s)

NODE = 'safety_filter'
REPORT_RATE_HZ = 10.0
"""Rate of /diagnostics and /safety_filter/markers, Hz."""

FALLBACKS = ('optimal', 'relaxed', 'stale', 'stop')
"""The fallback key-value, from best to worst."""
_LEVELS = {'optimal': DiagnosticStatus.OK, 'relaxed': DiagnosticStatus.WARN,
           'stale': DiagnosticStatus.WARN, 'stop': DiagnosticStatus.ERROR}

CARRY_LIMIT_S = 0.03
"""Oldest obstacle prediction carried on with its acceleration, s (three 100 Hz mocap periods).

Older ones are held and moved on at constant velocity instead (see
:meth:`SafetyFilterNode._obstacles_at`)."""

SOURCE_HISTORY = 32
"""Tracker estimates kept to find the sample behind a prediction (0.32 s of 100 Hz mocap)."""

MotionKey = tuple[tuple[float, ...], tuple[float, ...]]
"""Velocities and accelerations of an obstacle message, flattened (see :func:`motion_key`)."""


def motion_key(msg: MultiDOFJointTrajectory) -> MotionKey:
    """Return the velocities and accelerations of an obstacle message as flat float tuples."""
    point = msg.points[0]
    return (tuple(c for t in point.velocities for c in (t.linear.x, t.linear.y, t.linear.z)),
            tuple(c for t in point.accelerations
                  for c in (t.linear.x, t.linear.y, t.linear.z)))


def made_from(prediction: MotionKey, estimate: MotionKey) -> bool:
    """Return True when a ``/predicted/obstacle_state`` was predicted from this estimate.

    The predictor passes the acceleration through unchanged (constant acceleration:
    ``(p + v h + a h²/2, v + a h, a)``) or, under constant velocity, the velocity
    (``(p + v h, v, 0)``); doubles cross DDS bit for bit, so equality identifies the estimate.
    """
    velocity, acceleration = prediction
    return ((acceleration == estimate[1] and any(acceleration))
            or velocity == estimate[0])


H_GREEN_M = 0.3
"""Control points are drawn green at h >= this (m), red at h <= 0, in between blended."""


def filter_config(values: dict[str, Any], n_joints: int) -> ArmSafetyFilterConfig:
    """Build the core filter's configuration from the node's parameter values."""
    return replace(
        ArmSafetyFilterConfig(), gamma=float(values['gamma']), a_max=float(values['a_max']),
        obstacle_radius=float(values['obstacle_radius']),
        safety_margin=float(values['safety_margin']),
        max_joint_velocity=per_joint('max_joint_velocity', values['max_joint_velocity'],
                                     n_joints),
        max_joint_acceleration=per_joint('max_joint_acceleration',
                                         values['max_joint_acceleration'], n_joints),
        period_s=1.0 / float(values['rate']))


@dataclass
class _Report:
    """What the cycles since the last /diagnostics had."""

    cycles: int = 0
    worst: str = 'optimal'
    message: str = ''
    min_h: float = math.inf
    solve_us: float = 0.0
    step_us: float = 0.0
    late: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    started: float | None = None  # node-clock time of the first cycle, s


class SafetyFilterNode(CbfNode):
    """Runs eq. (18) at ``rate`` on the predicted state; publishes ``/joint_command``."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        values = self.params.values
        self.robot = load_robot(values['robot_description'], values['control_points'],
                                values['control_point_radii'], values['task_frame'])
        self.joint_names = list(self.robot.joint_names)
        self.point_names = [p.name for p in self.robot.control_points]
        self.filter = ArmSafetyFilter(self.robot, filter_config(values, self.robot.n),
                                      np.zeros(self.robot.n))
        self.params.validator = self._validate
        self.params.on_change(self._apply)
        self.delay = float(values['delay'])
        self.timeout = float(values['obstacle_timeout'])
        self.period = 1.0 / float(values['rate'])
        # Carries the predicted obstacle from its stamp to this cycle's t + τ (a few ms):
        # p + v h + a h²/2, so a constant-velocity prediction (a = 0) stays one.
        self._carry = DelayPredictor(DelayPredictorConfig(
            delay_s=0.0, use_acceleration=True, max_horizon_s=self.timeout), 1)

        self.plan: tuple[float, np.ndarray, np.ndarray] | None = None
        self.obstacles: ObstacleStates | None = None
        self.nominal: tuple[float, np.ndarray] | None = None
        self.started = False
        self.last_command_stamp = -math.inf
        self.last_command: ArmCommand | None = None
        self.last_fallback = ''
        self.used_obstacles: np.ndarray = np.zeros((0, 3))
        self.used_velocities: np.ndarray = np.zeros((0, 3))
        self.cycles = 0
        self._last_cycle: float | None = None
        self._report = _Report()
        self._report_every = max(1, round(float(values['rate']) / REPORT_RATE_HZ))

        self.command_pub = self.create_publisher(JointState, '/joint_command', STATE_QOS)
        self.barrier_pub = self.create_publisher(Float64MultiArray, '/safety_filter/barrier',
                                                 STATE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                                     STATE_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, '/safety_filter/markers',
                                                 STATE_QOS)
        self.timing_pub = self.create_publisher(TimeReference, '/safety_filter/timing',
                                                STATE_QOS)
        # Stamps of the tracker's estimates, to find the sample behind each prediction.
        self._estimates: deque[tuple[TimeMsg, MotionKey]] = deque(maxlen=SOURCE_HISTORY)
        self._prediction_key: MotionKey | None = None  # its sample not found yet
        self.obstacle_sample: TimeMsg | None = None  # stamp of the sample behind obstacles
        self.create_subscription(MultiDOFJointTrajectory, '/obstacle/state', self._on_estimate,
                                 STATE_QOS)
        self.create_subscription(JointState, '/predicted/joint_states', self._on_joint_state,
                                 STATE_QOS)
        self.create_subscription(MultiDOFJointTrajectory, '/predicted/obstacle_state',
                                 self._on_obstacles, STATE_QOS)
        self.create_subscription(AccelStamped, '/nominal/accel', self._on_nominal, STATE_QOS)
        self.create_timer(self.period, self._cycle)
        self.get_logger().info(
            f'filtering at {1.0 / self.period:g} Hz, gamma {self.filter.config.gamma:g} 1/s, '
            f'control points {", ".join(self.point_names)}')

    # -- parameters

    def _validate(self, values: dict[str, Any], _changed: set[str]) -> str | None:
        try:
            filter_config(values, self.robot.n)
        except ValueError as err:
            return one_line(err)
        return None

    def _apply(self, values: dict[str, Any], changed: set[str]) -> None:
        self.filter.configure(filter_config(values, self.robot.n))
        self.timeout = float(values['obstacle_timeout'])
        self._carry = DelayPredictor(replace(self._carry.config,
                                             max_horizon_s=self.timeout), 1)
        self.get_logger().info('set ' + ', '.join(f'{name} = {values[name]}'
                                                  for name in sorted(changed)))

    # -- inputs

    def _on_joint_state(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names, '/predicted/joint_states')
        if joints is None:
            return
        q, v = joints
        self.plan = (stamp_to_s(msg.header.stamp), q, v)
        if not self.started:
            self.filter.reset(q, v)
            self.started = True
            self.get_logger().info('command chain started at the first predicted joint state')

    def _on_obstacles(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            self.obstacles = obstacle_states(msg)
        except ValueError as err:
            self.get_logger().warn(f'/predicted/obstacle_state ignored: {err}',
                                   throttle_duration_sec=5.0)
            return
        self._prediction_key = motion_key(msg)
        self.obstacle_sample = None
        self._find_sample()

    def _on_estimate(self, msg: MultiDOFJointTrajectory) -> None:
        """Keep the stamp of a tracker estimate (only for ``/safety_filter/timing``)."""
        if msg.points:
            self._estimates.append((msg.header.stamp, motion_key(msg)))
            if self._prediction_key is not None:
                self._find_sample()

    def _find_sample(self) -> None:
        """Set :attr:`obstacle_sample` from the newest estimate the prediction was made from."""
        key = self._prediction_key
        assert key is not None
        for stamp, estimate in reversed(self._estimates):
            if made_from(key, estimate):
                self.obstacle_sample = stamp
                self._prediction_key = None
                return

    def _on_nominal(self, msg: AccelStamped) -> None:
        a = msg.accel
        u = np.array([a.linear.x, a.linear.y, a.linear.z,
                      a.angular.x, a.angular.y, a.angular.z], dtype=float)
        if np.all(np.isfinite(u)):
            self.nominal = (stamp_to_s(msg.header.stamp), u)

    # -- the control cycle

    def _stale(self, target: float) -> str | None:
        """Why the inputs cannot be trusted at t + τ = ``target``, or None."""
        assert self.plan is not None
        if target - self.plan[0] > self.timeout:
            return f'joint state {target - self.plan[0]:.3f} s old'
        if self.nominal is None:
            return 'no nominal acceleration yet'
        if target - self.nominal[0] > self.timeout:
            return f'nominal acceleration {target - self.nominal[0]:.3f} s old'
        if self.obstacles is None:
            return 'no obstacle estimate yet'
        if not self.obstacles.names:
            return 'no obstacle tracked'
        if target - self.obstacles.stamp_s > self.timeout:
            return f'obstacle estimate {target - self.obstacles.stamp_s:.3f} s old'
        return None

    def _cycle(self) -> None:
        now = now_s(self)
        if self._last_cycle is not None and now - self._last_cycle > 1.5 * self.period:
            self._report.late += 1
        self._last_cycle = now
        if self._report.started is None:
            self._report.started = now
        if not self.started or self.plan is None:
            self.cycles += 1
            self._note('stale', 'waiting for /predicted/joint_states', None)
            self.get_logger().info('waiting for /predicted/joint_states',
                                   throttle_duration_sec=5.0)
            self._maybe_report(now)
            return
        if now <= self.last_command_stamp:
            return  # the clock has not advanced (sim time paused)
        target = now + self.delay
        reason = self._stale(target)
        if reason is not None:
            command = self.filter.brake()
            fallback = 'stale'
            self.used_obstacles = np.zeros((0, 3))
            self.used_velocities = np.zeros((0, 3))
        else:
            assert self.nominal is not None
            used = self._obstacles_at(target)
            self.used_obstacles, self.used_velocities = used.positions, used.velocities
            command = self.filter.step(self.plan[1], self.plan[2], used, self.nominal[1])
            fallback = command.result.status.value
            reason = command.result.reason or ''
        self.last_command_stamp = now
        self.last_command = command
        self.cycles += 1
        command_msg = joint_state_msg(now, self.joint_names, command.q, command.v)
        self.command_pub.publish(command_msg)
        timing = TimeReference()
        timing.header.stamp = command_msg.header.stamp
        if fallback == 'stale':
            timing.source = 'none'
        elif self.obstacle_sample is None:
            timing.source = 'unknown'
        else:
            timing.time_ref, timing.source = self.obstacle_sample, 'mocap'
        self.timing_pub.publish(timing)
        barrier = Float64MultiArray()
        barrier.layout.dim = [MultiArrayDimension(label=','.join(self.point_names),
                                                  size=len(self.point_names),
                                                  stride=len(self.point_names))]
        barrier.data = [float(h) for h in command.barrier]
        self.barrier_pub.publish(barrier)
        if fallback != 'optimal':
            self.get_logger().warn(f'{fallback}: {reason}', throttle_duration_sec=1.0)
        elif self.last_fallback not in ('', 'optimal'):
            self.get_logger().info('back to optimal QP solutions', throttle_duration_sec=1.0)
        self.last_fallback = fallback
        self._note(fallback, reason, command)
        self._maybe_report(now)

    def _obstacles_at(self, target: float) -> ObstacleSet:
        """Return the obstacle points the QP keeps clear of at t + τ = ``target``.

        A fresh prediction (at most ``CARRY_LIMIT_S`` old) is carried to ``target`` with
        its velocity and acceleration. An older one (the mocap stream paused: occlusion, a
        dead tracker) is not extrapolated along a guessed path until ``obstacle_timeout``
        stops the robot: the acceleration of a person coming to a halt, carried for a
        quarter of a second, would move the obstacle 5-10 cm back out of the robot's way.
        The QP then keeps clear of two points per obstacle: held where it was last
        predicted, at rest, and moved on from there at its last velocity, which covers the
        obstacle that stopped and the one that kept going.
        """
        obstacles = self.obstacles
        assert obstacles is not None
        age = target - obstacles.stamp_s
        if age <= CARRY_LIMIT_S:
            return ObstacleSet(*self._carry.predict_obstacle(
                obstacles.stamp_s, obstacles.positions, obstacles.velocities,
                obstacles.accelerations, target))
        held, velocity = obstacles.positions, obstacles.velocities
        rest = np.zeros_like(held)
        return ObstacleSet(np.vstack([held, held + velocity * age]),
                           np.vstack([rest, velocity]), np.vstack([rest, rest]))

    # -- reporting

    def _note(self, fallback: str, reason: str, command: ArmCommand | None) -> None:
        report = self._report
        report.cycles += 1
        report.counts[fallback] = report.counts.get(fallback, 0) + 1
        if FALLBACKS.index(fallback) >= FALLBACKS.index(report.worst):
            report.worst, report.message = fallback, reason
        if command is not None:
            finite = command.barrier[np.isfinite(command.barrier)]
            if finite.size:
                report.min_h = min(report.min_h, float(finite.min()))
            report.solve_us = max(report.solve_us, command.result.solve_time_s * 1e6)
            report.step_us = max(report.step_us, command.step_time_s * 1e6)

    def _maybe_report(self, now: float) -> None:
        if self.cycles % self._report_every:
            return
        report, self._report = self._report, _Report(started=now)
        elapsed = now - (report.started if report.started is not None else now)
        command = self.last_command
        values: dict[str, Any] = {
            'gamma': float(self.filter.config.gamma),
            'min_h': report.min_h if math.isfinite(report.min_h) else 'nan',
            'solve_time_us': report.solve_us,
            'step_time_us': report.step_us,
            'active_constraints': (int(command.result.active_rows.size)
                                   if command is not None else 0),
            'fallback': report.worst,
            'rate_hz': report.cycles / elapsed if elapsed > 0 else 0.0,
            'late_cycles': report.late,
            'cycles': self.cycles,
        }
        for name in FALLBACKS:
            values[f'{name}_cycles'] = report.counts.get(name, 0)
        message = report.worst + (f': {report.message}' if report.message else '')
        array = DiagnosticArray()
        array.header.stamp = s_to_stamp(now)
        array.status = [diagnostic_status(NODE, _LEVELS[report.worst], message, values)]
        self.diagnostics_pub.publish(array)
        if command is not None and self.plan is not None:
            self.markers_pub.publish(self._markers(now, command))

    def _markers(self, now: float, command: ArmCommand) -> MarkerArray:
        assert self.plan is not None
        stamp = s_to_stamp(now)
        lifetime = Duration(seconds=3.0 / REPORT_RATE_HZ).to_msg()
        snap = self.robot.snapshot(self.plan[1], self.plan[2])
        markers = MarkerArray()

        def sphere(ns: str, index: int, centre: np.ndarray, radius: float,
                   color: ColorRGBA) -> Marker:
            marker = Marker()
            marker.header.frame_id = WORLD_FRAME
            marker.header.stamp = stamp
            marker.ns, marker.id = ns, index
            marker.type, marker.action = Marker.SPHERE, Marker.ADD
            marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (
                float(centre[0]), float(centre[1]), float(centre[2]))
            marker.pose.orientation.w = 1.0
            marker.scale.x = marker.scale.y = marker.scale.z = 2.0 * float(radius)
            marker.color = color
            marker.lifetime = lifetime
            return marker

        for i, point in enumerate(self.robot.control_points):
            h = float(command.barrier[i])
            if math.isfinite(h):
                green = float(np.clip(h / H_GREEN_M, 0.0, 1.0))
                color = ColorRGBA(r=1.0 - green, g=green, b=0.0, a=0.6)
            else:
                color = ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.6)  # no obstacle in use
            markers.markers.append(sphere('control_points', i, snap.positions[i],
                                          point.radius, color))
        radius = self.filter.config.obstacle_radius
        for j, (p, v) in enumerate(zip(self.used_obstacles, self.used_velocities)):
            markers.markers.append(sphere('predicted_obstacle', j, p, radius,
                                          ColorRGBA(r=1.0, g=0.5, b=0.0, a=0.4)))
            markers.markers.append(sphere('obstacle', j, p - v * self.delay, radius,
                                          ColorRGBA(r=0.1, g=0.4, b=1.0, a=0.8)))
        return markers


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(SafetyFilterNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
