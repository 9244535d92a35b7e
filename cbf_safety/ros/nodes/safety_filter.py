"""``safety_filter``: the eq. (18) CBF safety filter at the robot's command rate.

The "CBF-based safety optimization" block of Fig. 11 (Section VII). The node is translation
around the core :class:`~cbf_safety.core.supervisor.CycleSupervisor`, the same object the
offline replay runs: each input message goes to it (``/predicted/joint_states`` as the plan,
``/joint_states`` as the measured robot, ``/predicted/obstacle_state``, ``/nominal/accel``,
and the number of publishers on ``/joint_command``, counted at 10 Hz), and a timer at
``rate`` on the node clock (``use_sim_time`` honoured) asks it for the cycle's decision:
the QP of eq. (18), or a brake when inputs are stale (``obstacle_timeout``), an obstacle is
unconfirmed or conflicting, or another node publishes commands; the chain re-anchored to
the robot when it lost touch with it. See the supervisor's module for the rules. The
command goes out on ``/joint_command`` (positions and velocities in URDF order, what
FANUC's Remote Motion Interface would stream, and what Isaac Sim and the topic-based
ros2_control hardware take) and, as the same positions in the order of
``controller_joints``, on ``controller_topic`` (``std_msgs/Float64MultiArray`` for a
ros2_control ``forward_position_controller``; empty for none); h per control point on
``/safety_filter/barrier``.

``/diagnostics`` (10 Hz) summarises the cycles since the last report: level OK (every QP
optimal), WARN (relaxed QP, stale data, an unconfirmed obstacle, waiting for data) or ERROR
(the stop fallback, a conflict); key-values ``gamma``, ``min_h`` (smallest h),
``solve_time_us`` (largest QP solve time), ``active_constraints`` (of the last QP),
``fallback`` (the worst status), ``<status>_cycles``, ``rate_hz`` and ``late_cycles``
(cycles more than 1.5 periods after the previous one), both on the node clock,
``step_time_us`` (largest whole filter step), ``reanchored``, ``command_publishers`` and
``qp_solver`` (the solver that runs). ``/safety_filter/markers`` (10 Hz,
:mod:`cbf_safety.ros.markers`) shows the control-point spheres and the link capsules
coloured by h, the obstacle points now and as predicted for the filter, and the person's
limbs it kept clear of.

With ``input_log`` set, every input and cycle call the supervisor sees is written to that
file as JSON lines (:func:`cbf_safety.core.supervisor.replay_journal` reproduces the run's
commands from it exactly).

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

import json
import math
from collections import deque
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import AccelStamped
from rclpy.duration import Duration
from sensor_msgs.msg import JointState, TimeReference
from std_msgs.msg import ColorRGBA, Float64, Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory
from visualization_msgs.msg import MarkerArray

from cbf_safety.core.arm_safety_filter import ArmCommand, ArmSafetyFilter
from cbf_safety.core.errors import CbfSafetyError, ConfigError
from cbf_safety.core.errors import one_line
from cbf_safety.core.separation_monitor import SeparationMonitor
from cbf_safety.core.supervisor import STATUS_LEVELS, STATUSES, CycleSupervisor, DecisionSummary
from cbf_safety.experiment.closed_loop import filter_barriers
from cbf_safety.experiment.parameters import (capsules, filter_config, joint_target_config,
                                              limbs, method, nominal_input, separation_config,
                                              supervisor_config)
from cbf_safety.ros import interface
from cbf_safety.ros.conversions import (diagnostic_array, joint_arrays_or_warn, joint_state_msg,
                                        now_s, obstacle_states, s_to_stamp, stamp_to_s)
from cbf_safety.ros.interface import STATE_QOS
from cbf_safety.ros.markers import barrier_color, capsule_markers, sphere_marker
from cbf_safety.ros.node_parameters import NodeParameters
from cbf_safety.ros.robot_description import load_robot
from cbf_safety.ros.scheduling import realtime_or_warn
from cbf_safety.ros.spinning import CbfNode, spin_node

NODE = 'safety_filter'
REPORT_RATE_HZ = 10.0
"""Rate of /diagnostics and /safety_filter/markers, Hz."""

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


PUBLISHER_CHECK_PERIOD_S = 0.1
"""How often the publishers on /joint_command are counted, s."""

_LEVELS = {0: DiagnosticStatus.OK, 1: DiagnosticStatus.WARN, 2: DiagnosticStatus.ERROR}


def controller_order(names: list[str], joint_names: list[str]) -> np.ndarray:
    """Return the indices into the URDF-ordered command of the controller's joints.

    ``['']`` (or no names) is the URDF's order. Otherwise the names must be the URDF's
    joints, each once, in the order of the controller's ``joints`` parameter.

    Raises:
        ConfigError: A name that is not a joint of the URDF, a repeated or a missing one.
    """
    given = [name for name in names if name]
    if not given:
        return np.arange(len(joint_names))
    unknown = [name for name in given if name not in joint_names]
    missing = [name for name in joint_names if name not in given]
    if unknown or missing or len(given) != len(joint_names):
        raise ConfigError(
            f'controller_joints must name each URDF joint once ({", ".join(joint_names)}); '
            + '; '.join(filter(None, [unknown and f'unknown: {", ".join(unknown)}',
                                      missing and f'missing: {", ".join(missing)}',
                                      not unknown and not missing and 'repeated names'])))
    return np.array([joint_names.index(name) for name in given])


class SafetyFilterNode(CbfNode):
    """Runs the supervisor and eq. (18) at ``rate``; publishes ``/joint_command``."""

    def __init__(self) -> None:
        super().__init__(NODE)
        self.params = NodeParameters(self, NODE)
        values = self.params.values
        self.robot = load_robot(values['robot_description'], values['control_points'],
                                values['control_point_radii'], values['task_frame'])
        self.joint_names = list(self.robot.joint_names)
        self.point_names = [p.name for p in self.robot.control_points]
        links = self.links = capsules(values)
        self.limbs = limbs(values)
        self.filter = ArmSafetyFilter(self.robot, filter_config(values),
                                      np.zeros(self.robot.n),
                                      barriers=filter_barriers(links, self.limbs))
        problem = self._beyond_urdf(self.filter.max_velocity)
        if problem:
            raise ConfigError(problem)
        self.method = method(values)
        monitor = (SeparationMonitor.for_robot(separation_config(values), self.robot, links)
                   if self.method == 'ssm' else None)
        self.speed_scale = 0.0
        self._journal_file = None
        journal = None
        if values['input_log']:
            self._journal_file = open(values['input_log'], 'w', encoding='utf-8')
            journal = self._write_journal
        self.supervisor = CycleSupervisor(self.filter, supervisor_config(values), journal,
                                          joint_target_config(values), monitor)
        self.params.validator = self._validate
        self.params.on_change(self._apply)
        self.delay = float(values['delay'])
        self.period = 1.0 / float(values['rate'])

        self.last_command: ArmCommand | None = None
        self.last_status = ''
        self.used_obstacles: np.ndarray = np.zeros((0, 3))
        self.used_velocities: np.ndarray = np.zeros((0, 3))
        self.used_radii: np.ndarray | None = None
        self.used_limbs: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        self.cycles = 0
        self._last_cycle: float | None = None
        self._report = DecisionSummary()
        self._report_every = max(1, round(float(values['rate']) / REPORT_RATE_HZ))

        self.command_pub = self.create_publisher(JointState, interface.JOINT_COMMAND, STATE_QOS)
        self.barrier_pub = self.create_publisher(Float64MultiArray, interface.BARRIER,
                                                 STATE_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS,
                                                     STATE_QOS)
        self.markers_pub = self.create_publisher(MarkerArray, interface.MARKERS,
                                                 STATE_QOS)
        self.timing_pub = self.create_publisher(TimeReference, interface.TIMING,
                                                STATE_QOS)
        self.speed_scale_pub = (self.create_publisher(Float64, interface.SPEED_SCALE, STATE_QOS)
                                if monitor is not None else None)
        self.controller_order = controller_order(values['controller_joints'], self.joint_names)
        self.controller_pub = (self.create_publisher(Float64MultiArray,
                                                     values['controller_topic'], STATE_QOS)
                               if values['controller_topic'] else None)
        # Stamps of the tracker's estimates, to find the sample behind each prediction.
        self._estimates: deque[tuple[TimeMsg, MotionKey]] = deque(maxlen=SOURCE_HISTORY)
        self._prediction_key: MotionKey | None = None  # its sample not found yet
        self.obstacle_sample: TimeMsg | None = None  # stamp of the sample behind obstacles
        self.create_subscription(MultiDOFJointTrajectory, interface.OBSTACLE_STATE,
                                 self._on_estimate, STATE_QOS)
        self.plan_sub = self.create_subscription(JointState, interface.PREDICTED_JOINT_STATES,
                                                 self._on_plan, STATE_QOS)
        self.measured_sub = self.create_subscription(JointState, interface.JOINT_STATES,
                                                     self._on_measured, STATE_QOS)
        self.obstacles_sub = self.create_subscription(MultiDOFJointTrajectory,
                                                      interface.PREDICTED_OBSTACLE_STATE,
                                                      self._on_obstacles, STATE_QOS)
        self.nominal_input = nominal_input(values)
        if self.nominal_input == 'task':
            self.nominal_sub = self.create_subscription(
                AccelStamped, interface.NOMINAL_ACCEL, self._on_nominal, STATE_QOS)
        elif self.nominal_input == 'joint_trajectory':
            self.nominal_sub = self.create_subscription(
                JointTrajectory, interface.NOMINAL_JOINT_TRAJECTORY, self._on_joint_trajectory,
                STATE_QOS)
        else:
            self.nominal_sub = self.create_subscription(
                Float64MultiArray, interface.NOMINAL_JOINT_POSITIONS, self._on_joint_positions,
                STATE_QOS)
        self.scheduling = realtime_or_warn(self, int(values['realtime_priority']))
        self.create_timer(self.period, self._cycle)
        self.create_timer(PUBLISHER_CHECK_PERIOD_S, self._count_publishers)
        layer = (f'gamma {self.filter.config.gamma:g} 1/s' if monitor is None else
                 'SSM (ISO/TS 15066, no obstacle rows; the speed scale on '
                 f'{self.speed_scale_pub.topic_name})')
        self.get_logger().info(
            f'filtering at {1.0 / self.period:g} Hz with {self.filter.qp.solver}, {layer}, '
            f'control points {", ".join(self.point_names)}'
            + (f', capsules {", ".join(c.name for c in links)}' if links else '')
            + (', limbs ' + ', '.join(f'{limb.start}-{limb.end}' for limb in self.limbs)
               if self.limbs else '') + f', scheduling {self.scheduling}')

    def _write_journal(self, record: dict[str, Any]) -> None:
        """Write one input or cycle, with the node-clock time it arrived (``received``, s)."""
        assert self._journal_file is not None
        record['received'] = now_s(self)
        self._journal_file.write(json.dumps(record) + '\n')

    def destroy_node(self) -> None:
        """Close the input log (if any) with the node."""
        if self._journal_file is not None:
            self._journal_file.close()
            self._journal_file = None
        super().destroy_node()

    # -- parameters

    def _beyond_urdf(self, max_velocity: np.ndarray) -> str | None:
        """Why the per-joint ``max_velocity`` (rad/s) exceeds the URDF's limits, or None."""
        limit = self.robot.velocity_limit
        if not np.all(limit > 0.0):
            return None  # the URDF gives no velocity limits
        over = np.flatnonzero(max_velocity > limit * (1 + 1e-9))
        if over.size == 0:
            return None
        return ('max_joint_velocity exceeds the URDF velocity limit of '
                + ', '.join(f'{self.joint_names[j]} ({max_velocity[j]:g} > {limit[j]:g} rad/s)'
                            for j in over))

    def _validate(self, values: dict[str, Any], _changed: set[str]) -> str | None:
        try:
            max_velocity, _ = self.filter.check(filter_config(values))
            supervisor_config(values)
        except (CbfSafetyError, ValueError) as err:
            return one_line(err)
        return self._beyond_urdf(max_velocity)

    def _apply(self, values: dict[str, Any], changed: set[str]) -> None:
        self.filter.configure(filter_config(values))
        self.supervisor.configure(supervisor_config(values))
        self.get_logger().info('set ' + ', '.join(f'{name} = {values[name]}'
                                                  for name in sorted(changed)))

    # -- inputs

    def _on_plan(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names, self.plan_sub.topic_name)
        if joints is None:
            return
        started = self.supervisor.started
        self.supervisor.on_plan(stamp_to_s(msg.header.stamp), *joints)
        if not started:
            self.get_logger().info('command chain started at the first predicted joint state')

    def _on_measured(self, msg: JointState) -> None:
        joints = joint_arrays_or_warn(self, msg, self.joint_names,
                                      self.measured_sub.topic_name)
        if joints is not None:
            # No velocities in the message (a position-only driver): the supervisor's own
            # difference of the measurements, not the zeros of joint_arrays.
            self.supervisor.on_measured(stamp_to_s(msg.header.stamp), joints[0],
                                        joints[1] if len(msg.velocity) else None)

    def _on_obstacles(self, msg: MultiDOFJointTrajectory) -> None:
        try:
            states = obstacle_states(msg)
        except ValueError as err:
            self.log_throttled(5.0, 'warn', f'{self.obstacles_sub.topic_name} ignored: {err}')
            return
        self.supervisor.on_obstacles(states)
        self._prediction_key = motion_key(msg)
        self.obstacle_sample = None
        self._find_sample()

    def _on_estimate(self, msg: MultiDOFJointTrajectory) -> None:
        """Keep the stamp of a tracker estimate (for ``/safety_filter/timing``).

        For SSM the estimate itself too: SSM measures the separation now, not at t + τ.
        """
        if self.supervisor.separation is not None:
            try:
                self.supervisor.on_persons(obstacle_states(msg))
            except ValueError:
                pass  # refused (and logged) as the prediction made of it is; goes stale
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
            self.supervisor.on_nominal(stamp_to_s(msg.header.stamp), u)

    def _on_joint_target(self, stamp: TimeMsg, positions: np.ndarray,
                         velocities: np.ndarray | None) -> None:
        """Hand a joint target (URDF order) to the supervisor, stamped with its effect time.

        The target is where the arm should be now; a stamp of 0 (MoveIt Servo's "start at
        once") is the arrival time. Like every input it refers to now + τ.
        """
        t = stamp_to_s(stamp) if stamp.sec or stamp.nanosec else now_s(self)
        try:
            self.supervisor.on_joint_target(t + self.delay, positions, velocities)
        except CbfSafetyError as err:
            self.log_throttled(5.0, 'warn',
                               f'{self.nominal_sub.topic_name} ignored: {one_line(err)}')

    def _on_joint_trajectory(self, msg: JointTrajectory) -> None:
        if not msg.points:
            return
        point = msg.points[0]
        try:
            index = [list(msg.joint_names).index(name) for name in self.joint_names]
        except ValueError:
            missing = [n for n in self.joint_names if n not in msg.joint_names]
            self.log_throttled(5.0, 'warn', f'{self.nominal_sub.topic_name} ignored: joint(s) '
                                            f'{", ".join(missing)} missing')
            return
        positions = np.asarray(point.positions, dtype=float)
        velocities = np.asarray(point.velocities, dtype=float)
        if positions.size != len(msg.joint_names) or velocities.size not in (
                0, len(msg.joint_names)):
            self.log_throttled(5.0, 'warn', f'{self.nominal_sub.topic_name} ignored: '
                               f'{positions.size} positions, {velocities.size} velocities '
                               f'for {len(msg.joint_names)} joints')
            return
        self._on_joint_target(msg.header.stamp, positions[index],
                              velocities[index] if velocities.size else None)

    def _on_joint_positions(self, msg: Float64MultiArray) -> None:
        data = np.asarray(msg.data, dtype=float)
        if data.size != len(self.joint_names):
            self.log_throttled(5.0, 'warn', f'{self.nominal_sub.topic_name} ignored: {data.size} '
                                            f'values for {len(self.joint_names)} joints')
            return
        urdf_order = np.empty_like(data)
        urdf_order[self.controller_order] = data  # given in the controller's joint order
        self._on_joint_target(TimeMsg(), urdf_order, None)

    def _count_publishers(self) -> None:
        topic = self.command_pub.topic_name  # resolved: namespace and remaps
        count, before = self.count_publishers(topic), self.supervisor.command_publishers
        if count > 1 and before <= 1:
            self.get_logger().error(f'{count} publishers on {topic}: braking until this '
                                    'node is the only one')
        elif count <= 1 < before:
            self.get_logger().info(f'this node is the only publisher on {topic} again')
        self.supervisor.on_command_publishers(count)

    # -- the control cycle

    def _cycle(self) -> None:
        now = now_s(self)
        if self.speed_scale_pub is not None:
            scale = self.supervisor.speed_scale(now)  # the cycle below brakes at 0
            if (scale == 0.0) != (self.speed_scale == 0.0):
                self.get_logger().warn('SSM: protective stop' if scale == 0.0 else
                                       'SSM: moving again')
            self.speed_scale = scale
            self.speed_scale_pub.publish(Float64(data=scale))
        decision = self.supervisor.cycle(now)
        if decision is None:
            return  # the clock has not advanced (sim time paused)
        if self._last_cycle is not None and now - self._last_cycle > 1.5 * self.period:
            self._report.late += 1
        self._last_cycle = now
        if self._report.started is None:
            self._report.started = now
        self.cycles += 1
        self._report.add(decision)
        command = decision.command
        if command is None:
            self.log_throttled(5.0, 'info', f'waiting for {self.plan_sub.topic_name}')
            self._maybe_report(now)
            return
        used = decision.obstacles
        self.used_obstacles, self.used_velocities = used.positions, used.velocities
        self.used_radii = used.radii
        self.used_limbs = (used.segments, used.segment_radii)
        self.last_command = command
        command_msg = joint_state_msg(now, self.joint_names, command.q, command.v)
        self.command_pub.publish(command_msg)
        if self.controller_pub is not None:
            self.controller_pub.publish(Float64MultiArray(
                data=command.q[self.controller_order].tolist()))
        timing = TimeReference()
        timing.header.stamp = command_msg.header.stamp
        if decision.status == 'stale':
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
        status = decision.status
        if decision.reanchored:
            self.get_logger().warn('command chain re-anchored to the measured robot state')
        if status != 'optimal' and STATUS_LEVELS[status] == 2:
            self.log_throttled(1.0, 'error', f'{status}: {decision.reason}')
        elif status != 'optimal':
            self.log_throttled(1.0, 'warn', f'{status}: {decision.reason}')
        elif self.last_status not in ('', 'optimal'):
            self.log_throttled(1.0, 'info', 'back to optimal QP solutions')
        self.last_status = status
        self._maybe_report(now)

    # -- reporting

    def _maybe_report(self, now: float) -> None:
        if self.cycles % self._report_every:
            return
        report, self._report = self._report, DecisionSummary(started=now)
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
            'reanchored': report.reanchored,
            'command_publishers': self.supervisor.command_publishers,
            'qp_solver': self.filter.qp.solver,
            'scheduling': self.scheduling,
        }
        for name in STATUSES:
            values[f'{name}_cycles'] = report.counts.get(name, 0)
        message = report.worst + (f': {report.message}' if report.message else '')
        self.diagnostics_pub.publish(diagnostic_array(
            self, NODE, _LEVELS[STATUS_LEVELS[report.worst]], message, values, now))
        plan = self.supervisor.plan
        if command is not None and plan is not None:
            self.markers_pub.publish(self._markers(now, command))

    def _markers(self, now: float, command: ArmCommand) -> MarkerArray:
        """Return the markers of this cycle (see :mod:`cbf_safety.ros.markers`).

        The control points and link capsules coloured by h, the obstacle points (now and as
        predicted for the filter) and the person's limbs the filter used.
        """
        plan = self.supervisor.plan
        assert plan is not None
        stamp = s_to_stamp(now)
        lifetime = Duration(seconds=3.0 / REPORT_RATE_HZ).to_msg()
        snap = self.robot.snapshot(plan.q, plan.v)
        markers = MarkerArray()
        out = markers.markers
        for i, point in enumerate(self.robot.control_points):
            out.append(sphere_marker('control_points', i, snap.positions[i], point.radius,
                                     barrier_color(float(command.barrier[i])), stamp,
                                     lifetime))
        if self.links:
            index = {name: j for j, name in enumerate(self.point_names)}
            h = command.cell_barrier.get('capsules', np.zeros(0))
            count = len(self.links)
            per_capsule = (h.reshape(-1, count).min(axis=0) if h.size
                           else np.full(count, np.inf))
            for c, capsule in enumerate(self.links):
                out.extend(capsule_markers(
                    'link_capsules', c, snap.positions[index[capsule.start]],
                    snap.positions[index[capsule.end]], capsule.radius_m,
                    barrier_color(float(per_capsule[c]), 0.4), stamp, lifetime))
        floor = self.filter.config.obstacle_radius
        radii = self.used_radii if self.used_radii is not None else np.zeros(
            len(self.used_obstacles))
        for j, (p, v, own) in enumerate(zip(self.used_obstacles, self.used_velocities, radii)):
            radius = max(float(own), floor)  # as the filter keeps clear of it
            out.append(sphere_marker('predicted_obstacle', j, p, radius,
                                     ColorRGBA(r=1.0, g=0.5, b=0.0, a=0.4), stamp, lifetime))
            out.append(sphere_marker('obstacle', j, p - v * self.delay, radius,
                                     ColorRGBA(r=0.1, g=0.4, b=1.0, a=0.8), stamp, lifetime))
        segments, segment_radii = self.used_limbs
        if segments is not None and len(segments):
            limb_radii = (np.full(len(segments), floor) if segment_radii is None
                          else np.maximum(segment_radii, floor))
            for m, ((i, j), radius) in enumerate(zip(segments, limb_radii)):
                out.extend(capsule_markers(
                    'predicted_limbs', m, self.used_obstacles[i], self.used_obstacles[j],
                    float(radius), ColorRGBA(r=1.0, g=0.5, b=0.0, a=0.3), stamp, lifetime))
        return markers


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit status 2 on unusable parameters."""
    return spin_node(SafetyFilterNode, NODE, args)


if __name__ == '__main__':
    raise SystemExit(main())
