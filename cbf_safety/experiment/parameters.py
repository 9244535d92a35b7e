"""The nodes' ROS parameters: one table of names, defaults, ranges and descriptions.

The table is the single source for the nodes (which declare each parameter with a
descriptor built from it), for the offline replay (which reads the same parameter file,
``config/experiment.yaml``, into an :class:`ExperimentConfig`), and for the test that checks
the file and the code agree. Nothing here imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from cbf_safety.core.arm_safety_filter import ArmSafetyFilterConfig
from cbf_safety.core.capsule_barrier import Capsule
from cbf_safety.core.errors import BadInputError, ConfigError
from cbf_safety.core.joint_nominal import JointTargetTrackerConfig
from cbf_safety.core.nominal_task import LineTaskConfig
from cbf_safety.core.obstacle_inputs import (DEFAULT_RADII_M, MARKER_ARRAY,
                                             PERSON_KEYPOINT_RADII_M, POSE_ARRAY, TRANSFORM,
                                             ObstacleInput, make_inputs)
from cbf_safety.core.obstacle_tracker import ObstacleTrackerConfig
from cbf_safety.core.person_limbs import Limb
from cbf_safety.core.robot_model import ControlPoint
from cbf_safety.core.safety_filter import QP_SOLVERS
from cbf_safety.core.separation_monitor import SeparationMonitorConfig
from cbf_safety.core.supervisor import SupervisorConfig
from cbf_safety.experiment.closed_loop import (DEFAULT_CAPSULES, DEFAULT_CONTROL_POINTS,
                                               METHODS, ExperimentConfig)

#: Start pose of the default experiment: flange on line_start, pointing down (solved with
#: cbf_safety.core.inverse_kinematics.solve_pose; test/unit/test_parameters.py re-solves it).
START_POSITIONS = (-0.463648, 0.414274, -0.544415, 0.0, -0.612107, 0.463648)

NODES = ('obstacle_tracker', 'delay_predictor', 'nominal_trajectory', 'safety_filter',
         'robot_driver_sim', 'bag_player', 'bag_recorder')

#: Parameters every node of the pipeline shares (the ``/**`` section of the file).
SHARED = ('robot_description', 'delay')


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter.

    Attributes:
        name: parameter name.
        default: default value (its Python type fixes the ROS type).
        description: what it is, with its unit.
        low: smallest allowed value (numbers, each element of arrays); None for no bound.
        high: largest allowed value; None for no bound.
        read_only: True where a change at run time makes no sense.
        low_exclusive: the value must be strictly above ``low`` (checked by the node,
            since ROS ranges are inclusive).
        tighten_only: a safety limit: at run time it may only be lowered, never raised above
            its start value (each element of an array against the start's).
        choices: the values a string may take; empty: any.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = False
    low_exclusive: bool = False
    tighten_only: bool = False
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is not acceptable, or None when it is."""
        expected = type(self.default)
        if expected is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if expected is list:
            if not isinstance(value, (list, tuple)):
                return f'{self.name} must be a list, got {type(value).__name__}'
            items = list(value)
            sample = self.default[0] if self.default else None
            if isinstance(sample, str):
                if not all(isinstance(v, str) for v in items):
                    return f'{self.name} must be a list of strings'
                return None
            if isinstance(sample, int) and not isinstance(sample, bool):
                if not all(isinstance(v, int) and not isinstance(v, bool) for v in items):
                    return f'{self.name} must be a list of integers'
                return self._check_numbers([float(v) for v in items])
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
                return f'{self.name} must be a list of numbers'
            return self._check_numbers([float(v) for v in items])
        if not isinstance(value, expected) or (expected is not bool and isinstance(value, bool)):
            return (f'{self.name} must be of type {expected.__name__}, '
                    f'got {type(value).__name__} {value!r}')
        if expected in (int, float):
            return self._check_numbers([float(value)])
        if self.choices and value not in self.choices:
            return f'{self.name} must be one of {", ".join(self.choices)}, got {value!r}'
        return None

    def _check_numbers(self, values: list[float]) -> str | None:
        for v in values:
            if not math.isfinite(v):
                return f'{self.name} must be finite, got {v!r}'
            if self.low is not None and (v < self.low or (self.low_exclusive and v <= self.low)):
                sign = '>' if self.low_exclusive else '>='
                return f'{self.name} must be {sign} {self.low:g}, got {v:g}'
            if self.high is not None and v > self.high:
                return f'{self.name} must be <= {self.high:g}, got {v:g}'
        return None


NOMINAL_INPUTS = ('task', 'joint_trajectory', 'joint_positions')
"""The kinds of nominal the filter takes (``nominal_input``), the default first."""

CONTROLLER_TOPIC = 'forward_position_controller/commands'
"""Where ros2_control's forward_position_controller takes streamed positions (relative)."""

MAX_TIMEOUT_S = 0.5
"""Largest ``obstacle_timeout`` and ``stale_timeout``, s.

Data older than a timeout are still trusted, and after it the robot needs
q̇_max/q̈_max = 0.25 s (the default limits) to stop: a person walking at 1.6 m/s (the approach
speed of ISO 13855) covers 1.6 m/s × (0.5 + 0.25) s = 1.2 m unseen at this bound, more than the
clearance the barrier keeps at any speed of the experiment (the default 0.25 s: 0.8 m). The
delay predictor extrapolates an obstacle at most max(0.5, τ + 0.25) s ahead, so a longer
timeout would also outlive the prediction it guards."""

REALTIME_PRIORITY = 50
"""``realtime_priority`` of ``safety_filter`` and ``robot_driver_sim``: ``SCHED_FIFO`` 50, the
default of ros2_control's controller manager (see :mod:`cbf_safety.ros.scheduling`)."""

NO_LIMB = -1
"""``limb_starts``/``limb_ends`` of ``[-1]``: no limbs (ROS cannot declare an empty array
without a type, so the default is this one-element list; ``capsule_starts`` uses
``['']`` alike)."""

_CP_NAMES = [name for name, _ in DEFAULT_CONTROL_POINTS]
_CP_RADII = [radius for _, radius in DEFAULT_CONTROL_POINTS]
_FILTER = ArmSafetyFilterConfig()
_TASK = LineTaskConfig()
_TRACKER = ObstacleTrackerConfig()
_SSM = SeparationMonitorConfig(0.0, 0.0)  # the ISO defaults (the times come from the limits)
_REALTIME = ParameterSpec(
    'realtime_priority', REALTIME_PRIORITY,
    "SCHED_FIFO priority of the thread that runs this node's callbacks, so that other "
    "programs' load cannot starve its cycle; 0 for the ordinary scheduler (a refused one "
    'runs so, with a warning)', 0, 98, read_only=True)

PARAMETERS: dict[str, tuple[ParameterSpec, ...]] = {
    'obstacle_tracker': (
        ParameterSpec('input_topics', ['/vicon/box/box'],
                      'TransformStamped topics, one per tracked obstacle point', read_only=True),
        ParameterSpec('input_radii', [DEFAULT_RADII_M[TRANSFORM]],
                      'radius of the TransformStamped points: one, or one per input_topics '
                      '[m]', 0.0, 2.0, read_only=True),
        ParameterSpec('pose_array_topics', [''],
                      'PoseArray topics of body keypoints (pose i: point i) [\'\'] = none',
                      read_only=True),
        ParameterSpec('pose_array_radii', list(PERSON_KEYPOINT_RADII_M),
                      'radius of each keypoint index, the largest beyond the list [m]',
                      0.0, 2.0, read_only=True),
        ParameterSpec('marker_array_topics', [''],
                      'MarkerArray body tracks (id = body*100 + joint) [\'\'] = none',
                      read_only=True),
        ParameterSpec('marker_array_radii', [DEFAULT_RADII_M[MARKER_ARRAY]],
                      'radius of each joint index (id % 100), the largest beyond the list [m]',
                      0.0, 2.0, read_only=True),
        ParameterSpec('window', _TRACKER.window, 'Savitzky-Golay window [samples]', 3, 101,
                      read_only=True),
        ParameterSpec('polyorder', _TRACKER.polyorder, 'Savitzky-Golay polynomial order', 1, 6,
                      read_only=True),
        ParameterSpec('sample_period', _TRACKER.period_s, 'nominal mocap period [s]', 1e-4, 1.0,
                      read_only=True),
        ParameterSpec('stale_timeout', _TRACKER.stale_timeout_s,
                      'an obstacle without a sample for this long is stale; keep it below '
                      "the filter's obstacle_timeout [s]", 0.0, MAX_TIMEOUT_S,
                      low_exclusive=True, tighten_only=True),
        ParameterSpec('max_speed', _TRACKER.max_speed,
                      'fastest plausible obstacle; larger jumps are rejected [m/s]', 0.0, 100.0,
                      low_exclusive=True),
        ParameterSpec('workspace_radius', _TRACKER.workspace_radius_m,
                      'samples farther from the world origin are rejected [m]', 0.0, 1000.0,
                      low_exclusive=True),
    ),
    'delay_predictor': (
        ParameterSpec('predict_acceleration', True,
                      'extrapolate the obstacle with 1/2 a tau^2 too (else constant velocity)'),
    ),
    'nominal_trajectory': (
        ParameterSpec('line_start', _TASK.line_start.tolist(),
                      'first end of the line, xyz in world [m]', -10.0, 10.0),
        ParameterSpec('line_end', _TASK.line_end.tolist(),
                      'second end of the line, xyz in world [m]', -10.0, 10.0),
        ParameterSpec('speed', _TASK.speed, 'speed along the line [m/s]', 0.0, 2.0,
                      low_exclusive=True),
        ParameterSpec('kp', _TASK.kp, 'Cartesian position gain [1/s^2]', 0.0, 1e4,
                      low_exclusive=True),
        ParameterSpec('kd', _TASK.kd, 'Cartesian velocity gain [1/s]', 0.0, 1e3,
                      low_exclusive=True),
        ParameterSpec('wait_error', _TASK.wait_error_m,
                      'tracking error at which the reference waits [m]', 0.0, 1.0,
                      low_exclusive=True),
        ParameterSpec('task_frame', 'tool0', 'frame that tracks the line', read_only=True),
    ),
    'safety_filter': (
        ParameterSpec('gamma', _FILTER.gamma, 'CBF gain gamma in hdot >= -gamma h [1/s]',
                      0.0, 1000.0, low_exclusive=True),
        ParameterSpec('a_max', _FILTER.a_max, 'deceleration a_max in h(d, ddot) [m/s^2]',
                      0.0, 100.0, low_exclusive=True),
        ParameterSpec('control_points', _CP_NAMES,
                      'URDF frames of the control points', read_only=True),
        ParameterSpec('control_point_radii', _CP_RADII,
                      'radius of each control-point sphere [m]', 0.0, 2.0, read_only=True),
        ParameterSpec('capsule_starts', [c[0] for c in DEFAULT_CAPSULES],
                      'link capsules: the control point at one end of each; [\'\'] = '
                      'spheres only', read_only=True),
        ParameterSpec('capsule_ends', [c[1] for c in DEFAULT_CAPSULES],
                      'the control point at the other end of each capsule', read_only=True),
        ParameterSpec('capsule_radii', [c[2] for c in DEFAULT_CAPSULES],
                      'radius of each capsule around its segment [m]', 0.0, 2.0,
                      read_only=True),
        ParameterSpec('limb_starts', [NO_LIMB],
                      "a person's limbs as capsules: the keypoint (joint) index at one end of "
                      'each (pose index, or marker id % 100); [-1] = no limbs',
                      NO_LIMB, 99, read_only=True),
        ParameterSpec('limb_ends', [NO_LIMB],
                      'the keypoint (joint) index at the other end of each limb', NO_LIMB, 99,
                      read_only=True),
        ParameterSpec('limb_radii', [0.0],
                      'radius of each limb around its segment, floored at obstacle_radius '
                      '(ignored without limbs) [m]', 0.0, 2.0, read_only=True),
        ParameterSpec('obstacle_radius', _FILTER.obstacle_radius,
                      'radius of the obstacle sphere [m]', 0.0, 2.0),
        ParameterSpec('safety_margin', _FILTER.safety_margin,
                      'added to the radii inside the filter only [m]', 0.0, 1.0),
        ParameterSpec('max_joint_velocity', [float(_FILTER.max_joint_velocity)],
                      'joint velocity limit, one value or one per joint, at most the '
                      "URDF's [rad/s]", 0.0, 20.0, low_exclusive=True, tighten_only=True),
        ParameterSpec('max_joint_acceleration', [float(_FILTER.max_joint_acceleration)],
                      'joint acceleration limit, one value or one per joint [rad/s^2]',
                      0.0, 200.0, low_exclusive=True, tighten_only=True),
        ParameterSpec('rate', 1.0 / _FILTER.period_s, 'control rate [Hz]', 1.0, 2000.0,
                      read_only=True),
        ParameterSpec('obstacle_timeout', 0.25,
                      'older inputs (obstacle, joint state, nominal) bring the robot to a '
                      'stop [s]', 0.0, MAX_TIMEOUT_S, low_exclusive=True, tighten_only=True),
        ParameterSpec('task_frame', 'tool0', 'frame whose acceleration u_des is',
                      read_only=True),
        ParameterSpec('qp_solver', _FILTER.settings.qp_solver,
                      "QP solver of the filter: 'proxqp' or 'daqp' (exact, faster)",
                      read_only=True, choices=QP_SOLVERS),
        ParameterSpec('input_log', '', 'JSON-lines file to write every input and cycle the '
                      'supervisor sees, for an exact offline replay; empty for none',
                      read_only=True),
        ParameterSpec('nominal_input', NOMINAL_INPUTS[0],
                      "where the nominal motion comes from: 'task' (the line task's "
                      "nominal/accel), 'joint_trajectory' (trajectory_msgs/JointTrajectory on "
                      "nominal/joint_trajectory, e.g. MoveIt Servo's) or 'joint_positions' "
                      "(std_msgs/Float64MultiArray on nominal/joint_positions, in the order of "
                      "controller_joints)", read_only=True, choices=NOMINAL_INPUTS),
        ParameterSpec('method', METHODS[0],
                      "the safety layer: 'cbf' (eq. (18) with the obstacle rows of eq. (17)) "
                      "or 'ssm' (ISO/TS 15066 speed and separation monitoring: no obstacle "
                      'rows, the line task slowed by the speed scale published on '
                      "safety_filter/speed_scale; needs nominal_input 'task')", read_only=True,
                      choices=METHODS),
        ParameterSpec('ssm_sensing_latency', _TRACKER.period_s,
                      "SSM: the sensing part of the reaction time T_r (T_r = it + 1/rate + "
                      'delay) [s]', 0.0, 1.0, read_only=True),
        ParameterSpec('ssm_intrusion_distance', _SSM.intrusion_distance_m,
                      'SSM: intrusion distance C (ISO 13855) [m]', 0.0, 2.0, read_only=True),
        ParameterSpec('ssm_human_uncertainty', _SSM.human_uncertainty_m,
                      "SSM: Z_d, the tracker's position uncertainty [m]", 0.0, 1.0,
                      read_only=True),
        ParameterSpec('ssm_robot_uncertainty', _SSM.robot_uncertainty_m,
                      "SSM: Z_r, the robot's position uncertainty [m]", 0.0, 1.0,
                      read_only=True),
        ParameterSpec('ssm_human_speed', _SSM.human_speed_m_s,
                      'SSM: the approach speed v_h far from the robot (ISO 13855: 1.6) [m/s]',
                      0.0, 10.0, low_exclusive=True, read_only=True),
        ParameterSpec('ssm_human_speed_near', _SSM.human_speed_near_m_s,
                      'SSM: v_h within ssm_near_distance (ISO 13855: 2.0) [m/s]', 0.0, 10.0,
                      low_exclusive=True, read_only=True),
        ParameterSpec('ssm_near_distance', _SSM.near_distance_m,
                      'SSM: the separation under which ssm_human_speed_near applies '
                      '(ISO 13855: 0.5) [m]', 0.0, 5.0, read_only=True),
        ParameterSpec('joint_target_stiffness', 25.0,
                      'K_p of the PD law to a joint target [1/s^2]', 0.0, 1e4,
                      low_exclusive=True, read_only=True),
        ParameterSpec('joint_target_damping', 10.0,
                      'K_d of the PD law to a joint target [1/s]', 0.0, 1e3,
                      low_exclusive=True, read_only=True),
        ParameterSpec('controller_topic', CONTROLLER_TOPIC,
                      'std_msgs/Float64MultiArray position commands for a ros2_control '
                      'forward_position_controller, sent with every /joint_command; empty '
                      'for none', read_only=True),
        ParameterSpec('controller_joints', [''],
                      "URDF joint names in the controller's order (its 'joints' parameter); "
                      "[''] for the URDF's order", read_only=True),
        _REALTIME,
    ),
    'robot_driver_sim': (
        ParameterSpec('rate', 125.0, 'joint_states publishing rate [Hz]', 1.0, 2000.0,
                      read_only=True),
        ParameterSpec('initial_positions', list(START_POSITIONS),
                      'joint positions before the first command [rad]', -10.0, 10.0,
                      read_only=True),
        _REALTIME,
    ),
    'bag_player': (
        ParameterSpec('bag', '', 'rosbag2 folder or .mcap file to play', read_only=True),
        ParameterSpec('rate_factor', 1.0, 'playback speed factor', 0.0, 100.0,
                      read_only=True, low_exclusive=True),
        ParameterSpec('loop', False, 'start again at the end', read_only=True),
        ParameterSpec('start_offset', 0.0, 'skip this much of the bag [s]', 0.0, 1e6,
                      read_only=True),
        ParameterSpec('publish_clock', False, 'publish /clock from the bag time',
                      read_only=True),
        ParameterSpec('min_subscribers', 1, 'subscriptions every played topic waits for '
                      '(at most 3 s each) before playing, e.g. 2 for a tracker and a recorder',
                      1, 100, read_only=True),
    ),
    'bag_recorder': (
        ParameterSpec('output', '', 'rosbag2 folder to write (must not exist)', read_only=True),
        ParameterSpec('topics', [''], 'topics to record', read_only=True),
    ),
}

SHARED_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec('robot_description', '',
                  'URDF path; empty for the bundled CR-15iA-like arm', read_only=True),
    ParameterSpec('delay', 0.1, 'command delay tau: q_cur(t) = q_cmd(t - tau) [s]', 0.0, 2.0,
                  read_only=True),
)

#: Which nodes use the shared parameters.
SHARED_USERS = {'robot_description': ('delay_predictor', 'nominal_trajectory', 'safety_filter',
                                      'robot_driver_sim'),
                'delay': ('delay_predictor', 'safety_filter', 'robot_driver_sim')}


def specs_for(node: str) -> tuple[ParameterSpec, ...]:
    """All parameters a node declares: its own and the shared ones it uses."""
    shared = tuple(s for s in SHARED_PARAMETERS if node in SHARED_USERS[s.name])
    return PARAMETERS[node] + shared


def default_parameters() -> dict[str, dict[str, Any]]:
    """Every node's parameter values from the code's defaults, node -> name -> value."""
    return {node: {s.name: s.default for s in specs_for(node)} for node in NODES}


def interface_rows() -> list[str]:
    """Return docs/INTERFACES.md's parameter rows: node, name, type, range, run-time rule."""
    def kind(spec: ParameterSpec) -> str:
        if isinstance(spec.default, list):
            sample = spec.default[0] if spec.default else 0.0
            if isinstance(sample, int) and not isinstance(sample, bool):
                return 'integer[]'
            return 'string[]' if isinstance(sample, str) else 'double[]'
        return {bool: 'bool', int: 'integer', float: 'double', str: 'string'}[
            type(spec.default)]

    def bounds(spec: ParameterSpec) -> str:
        if spec.low is None and spec.high is None:
            return ''
        low = '−∞' if spec.low is None else f'{spec.low:g}'
        high = '∞' if spec.high is None else f'{spec.high:g}'
        return f'{"(" if spec.low_exclusive else "["}{low}, {high}]'

    rows = []
    for node in NODES:
        for spec in specs_for(node):
            rule = ('read-only' if spec.read_only else 'only lower' if spec.tighten_only
                    else 'settable')
            rows.append(f'| `{node}` | `{spec.name}` | {kind(spec)} | {bounds(spec)} | {rule} |')
    return rows


def load_parameter_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read a ROS 2 parameter file and return node -> name -> value, defaults filled in.

    Values under ``/**`` go to every node that declares them. Unknown nodes or parameters
    and values of the wrong type or out of range raise :class:`BadInputError` naming them.
    """
    path = Path(path)
    if not path.is_file():
        raise BadInputError(f'parameter file not found: {path}')
    try:
        content = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise BadInputError(f'{path}: not valid YAML ({str(exc).splitlines()[0]})') from exc
    if not isinstance(content, dict):
        raise BadInputError(f'{path}: expected node sections, got {type(content).__name__}')
    values = default_parameters()
    for section, body in content.items():
        node = str(section).lstrip('/')
        params = (body or {}).get('ros__parameters') if isinstance(body, dict) else None
        if not isinstance(params, dict):
            raise BadInputError(f'{path}: section {section!r} has no ros__parameters mapping')
        targets = NODES if node == '**' else (node,)
        if node != '**' and node not in NODES:
            raise BadInputError(f'{path}: unknown node {section!r}; nodes are '
                                f'{", ".join(NODES)}')
        for name, value in params.items():
            if name == 'use_sim_time':
                continue
            users = [n for n in targets if any(s.name == name for s in specs_for(n))]
            if not users:
                where = 'any node' if node == '**' else node
                raise BadInputError(f'{path}: unknown parameter {name!r} for {where}')
            for user in users:
                spec = next(s for s in specs_for(user) if s.name == name)
                problem = spec.check(value)
                if problem:
                    raise BadInputError(f'{path}: {user}: {problem}')
                values[user][name] = value
    return values


def line_task_config(values: dict[str, Any]) -> LineTaskConfig:
    """Build the line task's configuration from ``nominal_trajectory``'s parameter values."""
    return LineTaskConfig(line_start=np.array(values['line_start'], dtype=float),
                          line_end=np.array(values['line_end'], dtype=float),
                          speed=float(values['speed']), kp=float(values['kp']),
                          kd=float(values['kd']), wait_error_m=float(values['wait_error']))


def obstacle_inputs(values: dict[str, Any],
                    topics_by_kind: dict[str, list[str]] | None = None) -> list[ObstacleInput]:
    """Build the tracker's inputs from ``obstacle_tracker``'s parameter values.

    ``topics_by_kind``: the topics to use instead of the parameters' (a bag's), with the
    parameters' radii (``input_radii`` then one value, or one per topic given).
    """
    if topics_by_kind is None:
        topics_by_kind = {TRANSFORM: list(values['input_topics']),
                          POSE_ARRAY: list(values['pose_array_topics']),
                          MARKER_ARRAY: list(values['marker_array_topics'])}
    return make_inputs(topics_by_kind, input_radii(values))


def tracker_config(values: dict[str, Any]) -> ObstacleTrackerConfig:
    """Build the tracker's configuration from ``obstacle_tracker``'s parameter values."""
    return ObstacleTrackerConfig(
        window=int(values['window']), polyorder=int(values['polyorder']),
        period_s=float(values['sample_period']),
        stale_timeout_s=float(values['stale_timeout']), max_speed=float(values['max_speed']),
        workspace_radius_m=float(values['workspace_radius']))


def filter_config(values: dict[str, Any]) -> ArmSafetyFilterConfig:
    """Build the eq. (18) filter's configuration from ``safety_filter``'s parameter values.

    Joint limits stay as given (one value for all joints, or one per joint); the filter
    checks their count against the robot.
    """
    return replace(
        ArmSafetyFilterConfig(), gamma=float(values['gamma']), a_max=float(values['a_max']),
        obstacle_radius=float(values['obstacle_radius']),
        safety_margin=float(values['safety_margin']),
        max_joint_velocity=_joint_values(values['max_joint_velocity']),
        max_joint_acceleration=_joint_values(values['max_joint_acceleration']),
        period_s=1.0 / float(values['rate']),
        settings=replace(ArmSafetyFilterConfig().settings, qp_solver=str(values['qp_solver'])))


def nominal_input(values: dict[str, Any]) -> str:
    """Return ``safety_filter``'s ``nominal_input``.

    Raises:
        ConfigError: Not one of :data:`NOMINAL_INPUTS`.
    """
    kind = str(values['nominal_input'])
    if kind not in NOMINAL_INPUTS:
        raise ConfigError(f'nominal_input must be one of {", ".join(NOMINAL_INPUTS)}, got '
                          f'{kind!r}')
    return kind


def joint_target_config(values: dict[str, Any]) -> JointTargetTrackerConfig:
    """Build the gains of the joint-target PD law from ``safety_filter``'s values."""
    return JointTargetTrackerConfig(stiffness=float(values['joint_target_stiffness']),
                                    damping=float(values['joint_target_damping']))


def supervisor_config(values: dict[str, Any]) -> SupervisorConfig:
    """Build the per-cycle supervisor's configuration from ``safety_filter``'s values."""
    return SupervisorConfig(delay_s=float(values['delay']),
                            obstacle_timeout_s=float(values['obstacle_timeout']),
                            obstacle_rows=method(values) == 'cbf', limbs=limbs(values))


def method(values: dict[str, Any]) -> str:
    """Return ``safety_filter``'s ``method``.

    Raises:
        ConfigError: Not one of ``cbf``, ``ssm``; or ``ssm`` with a ``nominal_input`` other
            than ``task`` (the speed scale slows the line task; a joint target has no
            speed to scale).
    """
    kind = str(values['method'])
    if kind not in METHODS:
        raise ConfigError(f'method must be one of {", ".join(METHODS)}, got {kind!r}')
    if kind == 'ssm' and nominal_input(values) != 'task':
        raise ConfigError(f"method 'ssm' needs nominal_input 'task' (it slows the line task), "
                          f'got {values["nominal_input"]!r}')
    return kind


def separation_config(values: dict[str, Any], delay_s: float | None = None
                      ) -> SeparationMonitorConfig:
    """Build the SSM parameters from ``safety_filter``'s values (README, "The SSM baseline").

    T_r = ``ssm_sensing_latency`` + 1/``rate`` + τ (``delay``, or ``delay_s``); T_s =
    q̇_max / q̈_max of the slowest-braking joint; the rest as given.
    """
    config = filter_config(values)
    delay = float(values['delay'] if delay_s is None else delay_s)
    return SeparationMonitorConfig.from_limits(
        delay, config.period_s, float(values['ssm_sensing_latency']),
        float(np.min(config.max_joint_velocity)), float(np.min(config.max_joint_acceleration)),
        intrusion_distance_m=float(values['ssm_intrusion_distance']),
        human_uncertainty_m=float(values['ssm_human_uncertainty']),
        robot_uncertainty_m=float(values['ssm_robot_uncertainty']),
        human_speed_m_s=float(values['ssm_human_speed']),
        human_speed_near_m_s=float(values['ssm_human_speed_near']),
        near_distance_m=float(values['ssm_near_distance']))


def tightened(spec: ParameterSpec, start: Any, value: Any) -> str | None:
    """Why a run-time ``value`` of a ``tighten_only`` limit is refused, or None.

    Each element must be at most the start value's (a single start value bounds every
    element; a single new value must be at most every start element).
    """
    if not spec.tighten_only:
        return None
    new = np.atleast_1d(np.asarray(value, dtype=float))
    old = np.atleast_1d(np.asarray(start, dtype=float))
    if new.size != old.size and 1 not in (new.size, old.size):
        return None  # a length mismatch is the filter's to refuse, with its own reason
    if np.any(new > old):
        return (f'{spec.name} may only be lowered at run time (a safety limit): '
                f'{_plain(value)} exceeds the start value {_plain(start)}')
    return None


def _plain(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(f'{float(v):g}' for v in value) + ']'
    return f'{float(value):g}'


def control_points(values: dict[str, Any]) -> tuple[ControlPoint, ...]:
    """Return the control points named by ``safety_filter``'s ``control_points``, radii."""
    names, radii = list(values['control_points']), list(values['control_point_radii'])
    if len(names) != len(radii):
        raise ConfigError(f'control_points ({len(names)}) and control_point_radii '
                          f'({len(radii)}) must have the same length')
    return tuple(ControlPoint(n, n, np.zeros(3), float(r)) for n, r in zip(names, radii))


def capsules(values: dict[str, Any]) -> tuple[Capsule, ...]:
    """Return the link capsules of ``safety_filter``'s ``capsule_*`` parameters.

    Raises:
        ConfigError: the three lists differ in length, or a radius is not valid.
    """
    starts = [name for name in values['capsule_starts'] if name]
    ends = [name for name in values['capsule_ends'] if name]
    radii = list(values['capsule_radii']) if starts else []
    if not (len(starts) == len(ends) == len(radii)):
        raise ConfigError(f'capsule_starts ({len(starts)}), capsule_ends ({len(ends)}) and '
                          f'capsule_radii ({len(radii)}) must have the same length')
    return tuple(Capsule(f'{a}-{b}', a, b, float(r)) for a, b, r in zip(starts, ends, radii))


def limbs(values: dict[str, Any]) -> tuple[Limb, ...]:
    """Return the limbs of ``safety_filter``'s ``limb_*`` parameters (none for ``[-1]``).

    ``limb_starts`` and ``limb_ends`` of ``[-1]`` (:data:`NO_LIMB`) mean no limbs (then
    ``limb_radii`` is ignored); otherwise limb i is (``limb_starts[i]``, ``limb_ends[i]``,
    ``limb_radii[i]``), e.g. ``[2, 3, 1, 1]``, ``[4, 5, 2, 3]``, ``[0.06, 0.06, 0.07,
    0.07]`` for the forearms and upper arms of the bundled person keypoints
    (:data:`~cbf_safety.core.person_limbs.PERSON_LIMBS`).

    Raises:
        ConfigError: the three lists differ in length, or a limb is not valid (an index
            outside 0-99, both ends alike).
    """
    starts, ends = list(values['limb_starts']), list(values['limb_ends'])
    if starts == [NO_LIMB] and ends == [NO_LIMB]:
        return ()
    radii = list(values['limb_radii'])
    if not (len(starts) == len(ends) == len(radii)):
        raise ConfigError(f'limb_starts ({len(starts)}), limb_ends ({len(ends)}) and '
                          f'limb_radii ({len(radii)}) must have the same length')
    return tuple(Limb(int(a), int(b), float(r)) for a, b, r in zip(starts, ends, radii))


def experiment_config(values: dict[str, dict[str, Any]], gamma: float | None = None,
                      delay_s: float | None = None, use_predictor: bool = True
                      ) -> ExperimentConfig:
    """Build the offline experiment's configuration from node parameter values."""
    sf, task = values['safety_filter'], values['nominal_trajectory']
    if sf['task_frame'] != task['task_frame']:
        raise ConfigError('safety_filter and nominal_trajectory must use the same task_frame')
    config = filter_config(sf)
    if gamma is not None:
        config = replace(config, gamma=float(gamma))
    delay = float(values['delay_predictor']['delay'] if delay_s is None else delay_s)
    return ExperimentConfig(
        robot_description=str(sf['robot_description']),
        control_points=control_points(sf),
        capsules=capsules(sf),
        limbs=limbs(sf),
        task_frame=str(sf['task_frame']),
        filter=config,
        task=line_task_config(task),
        tracker=tracker_config(values['obstacle_tracker']),
        delay_s=delay,
        use_predictor=use_predictor,
        predict_acceleration=bool(values['delay_predictor']['predict_acceleration']),
        obstacle_timeout_s=float(sf['obstacle_timeout']),
        method=method(sf),
        ssm=separation_config(sf, delay),
        input_radii=input_radii(values['obstacle_tracker']))


def input_radii(values: dict[str, Any]) -> dict[str, tuple[float, ...]]:
    """Return the obstacle points' radii by input kind from ``obstacle_tracker``'s values."""
    return {TRANSFORM: tuple(float(r) for r in values['input_radii']),
            POSE_ARRAY: tuple(float(r) for r in values['pose_array_radii']),
            MARKER_ARRAY: tuple(float(r) for r in values['marker_array_radii'])}


def _joint_values(values: list[float]) -> float | np.ndarray:
    return float(values[0]) if len(values) == 1 else np.array(values, dtype=float)


def write_parameter_file(path: Path, values: dict[str, dict[str, Any]]) -> None:
    """Write node sections (no ``/**``) so every value is explicit and wins."""
    content = {node: {'ros__parameters': params} for node, params in values.items()}
    path.write_text(yaml.safe_dump(content, sort_keys=False))
