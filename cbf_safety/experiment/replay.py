"""``cbf_safety replay``: the experiment offline, in simulated time, on a recorded bag.

Runs :func:`cbf_safety.experiment.closed_loop.run_closed_loop` (the same core classes the nodes
wrap) and writes ``OUT/result/`` — a rosbag2 MCAP folder with the pipeline's topics, real
message types, readable by ``ros2 bag``, the ``mcap`` tools and Foxglove — and
``OUT/summary.json`` with the keys of docs/INTERFACES.md.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from cbf_safety.core.supervisor import STATUS_CODES, STATUS_LEVELS
from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.experiment.bag_io import (ObstacleRecording, ResultBagWriter, copy_messages,
                                          read_obstacles)
from cbf_safety.experiment.closed_loop import (ClosedLoopLog, ExperimentConfig,
                                               collisions_at_rest, run_closed_loop_samples,
                                               summarize)
from cbf_safety.experiment.marker_geometry import barrier_rgba, z_to
from cbf_safety.experiment.obstacle_samples import ObstacleSamples
from cbf_safety.experiment.parameters import (default_parameters, experiment_config,
                                              load_parameter_file)

STATUS_NAMES = {code: name for name, code in STATUS_CODES.items()}
#: The /diagnostics message of each status in the result bag.
STATUS_MESSAGES = {'optimal': 'ok', 'relaxed': 'QP infeasible: relaxed QP moves away',
                   'stop': 'strongest stop', 'stale': 'input data stale: stopping',
                   'uncertain': 'obstacle not confirmed: stopping',
                   'conflict': 'conflicting sources: stopping',
                   'protective_stop': 'SSM: a person within the protective separation '
                                      'distance: stopping'}
#: Markers are written at every MARKER_EVERY-th cycle (25 Hz at 125 Hz): enough to watch.
MARKER_EVERY = 5

TOPICS = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/joint_command': 'sensor_msgs/msg/JointState',
    '/obstacle/state': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
    '/predicted/obstacle_state': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
    '/safety_filter/barrier': 'std_msgs/msg/Float64MultiArray',
    '/nominal/accel': 'geometry_msgs/msg/AccelStamped',
    '/safety_filter/markers': 'visualization_msgs/msg/MarkerArray',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}


def build_config(params: Path | None, gamma: float | None, delay: float | None,
                 use_predictor: bool, method: str | None = None,
                 inputs: Sequence[str] | None = None) -> ExperimentConfig:
    """Build the experiment from a parameter file (or the defaults) and overrides.

    ``method``: ``cbf`` or ``ssm`` (:data:`~cbf_safety.experiment.closed_loop.METHODS`),
    None: the file's ``safety_filter.method``;
    ``inputs``: the bag's obstacle topics to use (None: all of them).
    """
    values = load_parameter_file(params) if params is not None else default_parameters()
    config = experiment_config(values, gamma=gamma, delay_s=delay, use_predictor=use_predictor)
    return replace(config, method=method or config.method,
                   inputs=tuple(inputs) if inputs else None)


def run_replay(bag: Path, out: Path, config: ExperimentConfig,
               progress: Callable[[int, int], None] | None = None
               ) -> tuple[dict[str, Any], ClosedLoopLog, ObstacleSamples]:
    """Replay one bag offline; write OUT/result/ and OUT/summary.json; return the summary."""
    samples, recording = read_obstacles(bag, config.inputs, config.input_radii)
    log = run_closed_loop_samples(config, samples, progress=progress)
    summary = summarize(log, config.filter.gamma)
    summary.update({'bag': str(bag), 'delay_s': config.delay_s,
                    'predictor': config.use_predictor, 'method': config.method,
                    'collision_samples_at_rest': collisions_at_rest(log),
                    'replay': 'offline', 'rejected_samples': log.rejected_samples})
    if recording is None:
        summary['obstacle_points'] = len(samples.point_names)
    out.mkdir(parents=True, exist_ok=True)
    write_result_bag(out / 'result', log, recording or bag, config,
                     samples.point_names[0], samples)
    (out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary, log, samples


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _header(writer: ResultBagWriter, t: float, frame: str = 'world') -> dict[str, Any]:
    sec = int(np.floor(t))
    return {'stamp': {'sec': sec, 'nanosec': int(round((t - sec) * 1e9)) % 1_000_000_000},
            'frame_id': frame}


def _obstacle_state(writer: ResultBagWriter, t: float, name: str, p: np.ndarray,
                    v: np.ndarray, a: np.ndarray) -> Any:
    vec = {'x': 0.0, 'y': 0.0, 'z': 0.0}
    return writer.message(
        'trajectory_msgs/msg/MultiDOFJointTrajectory', header=_header(writer, t),
        joint_names=[name],
        points=[{'transforms': [{'translation': dict(zip('xyz', map(float, p))),
                                 'rotation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}],
                 'velocities': [{'linear': dict(zip('xyz', map(float, v))), 'angular': vec}],
                 'accelerations': [{'linear': dict(zip('xyz', map(float, a))),
                                    'angular': vec}],
                 'time_from_start': {'sec': 0, 'nanosec': 0}}])


def _states(writer: ResultBagWriter, states: ObstacleStates) -> Any:
    """Return ``/obstacle/state`` of every point, as the tracker node publishes it."""
    vec = {'x': 0.0, 'y': 0.0, 'z': 0.0}
    radii = states.radii if states.radii is not None else np.zeros(len(states.names))
    ahead_ns = 0 if states.measured_s is None else _ns(states.stamp_s) - _ns(states.measured_s)
    sec, nanosec = divmod(ahead_ns, 1_000_000_000)
    return writer.message(
        'trajectory_msgs/msg/MultiDOFJointTrajectory', header=_header(writer, states.stamp_s),
        joint_names=list(states.names),
        points=[{'transforms': [{'translation': dict(zip('xyz', map(float, p))),
                                 'rotation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}
                                for p in states.positions],
                 'velocities': [{'linear': dict(zip('xyz', map(float, v))),
                                 'angular': {**vec, 'x': float(r)}}
                                for v, r in zip(states.velocities, radii)],
                 'accelerations': [{'linear': dict(zip('xyz', map(float, a))), 'angular': vec}
                                   for a in states.accelerations],
                 'time_from_start': {'sec': sec, 'nanosec': nanosec}}])


def _capsule(writer: ResultBagWriter, t: float, ns: str, index: int, a: np.ndarray,
             b: np.ndarray, radius_m: float, rgba: tuple[float, float, float, float]
             ) -> list[dict[str, Any]]:
    """Return a capsule's markers as the node draws them (``ros.markers.capsule_markers``)."""
    ends = [_sphere(writer, t, ns, 3 * index + k, p, 2 * radius_m, rgba)
            for k, p in ((1, a), (2, b))]
    span = b - a
    length = float(np.sqrt(span @ span))
    if length < 1e-6:
        return ends
    x, y, z, w = z_to(span)
    cylinder = _sphere(writer, t, ns, 3 * index, 0.5 * (a + b), 2 * radius_m, rgba)
    cylinder.update(type=3, scale={'x': 2 * radius_m, 'y': 2 * radius_m, 'z': length})
    cylinder['pose']['orientation'] = {'x': x, 'y': y, 'z': z, 'w': w}
    return [cylinder, *ends]


def _sphere(writer: ResultBagWriter, t: float, ns: str, marker_id: int, p: np.ndarray,
            diameter: float, rgba: tuple[float, float, float, float]) -> dict[str, Any]:
    return {'header': _header(writer, t), 'ns': ns, 'id': marker_id, 'type': 2, 'action': 0,
            'pose': {'position': dict(zip('xyz', map(float, p))),
                     'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}},
            'scale': {'x': diameter, 'y': diameter, 'z': diameter},
            'color': dict(zip('rgba', rgba)), 'frame_locked': False}


def write_result_bag(folder: Path, log: ClosedLoopLog, recording: ObstacleRecording | Path,
                     config: ExperimentConfig, obstacle_name: str,
                     samples: ObstacleSamples | None = None) -> None:
    """Write the run as a rosbag2 MCAP folder with the topics of docs/INTERFACES.md.

    ``recording``: the one-point recording (its TransformStamped samples are written), or
    the source bag, whose input messages (``samples.inputs``' topics) are copied as they are;
    ``/obstacle/state`` and ``/predicted/obstacle_state`` then carry every reported point.
    """
    robot = config.robot()
    radii = np.array([p.radius for p in robot.control_points])
    names = ','.join(log.control_point_names)
    with ResultBagWriter(folder) as writer:
        writer.add_topic('/robot_description', 'std_msgs/msg/String', latched=True)
        if isinstance(recording, ObstacleRecording):
            writer.add_topic(recording.topic, 'geometry_msgs/msg/TransformStamped')
        else:
            assert samples is not None
            copy_messages(recording, [spec.topic for spec in samples.inputs], writer)
        for topic, msgtype in TOPICS.items():
            writer.add_topic(topic, msgtype)
        writer.write('/robot_description', _ns(log.t[0]),
                     writer.message('std_msgs/msg/String',
                                    data=(Path(robot.urdf_path).read_text()
                                          if robot.urdf_path is not None
                                          else config.robot_description)))
        points = zip(recording.stamps_s, recording.log_stamps_s, recording.positions) \
            if isinstance(recording, ObstacleRecording) else ()
        for stamp, log_stamp, p in points:
            writer.write(recording.topic, _ns(log_stamp), writer.message(
                'geometry_msgs/msg/TransformStamped', header=_header(writer, stamp,
                                                                     recording.frame_id),
                child_frame_id=recording.topic.strip('/'),
                transform={'translation': dict(zip('xyz', map(float, p))),
                           'rotation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}))
        next_report = 0
        for i, t in enumerate(log.t):
            ns = _ns(t)
            writer.write('/joint_states', ns, writer.message(
                'sensor_msgs/msg/JointState', header=_header(writer, t, ''),
                name=log.joint_names, position=log.q_actual[i], velocity=log.v_actual[i]))
            writer.write('/joint_command', ns, writer.message(
                'sensor_msgs/msg/JointState', header=_header(writer, t, ''),
                name=log.joint_names, position=log.q_cmd[i], velocity=log.v_cmd[i]))
            writer.write('/nominal/accel', ns, writer.message(
                'geometry_msgs/msg/AccelStamped', header=_header(writer, t),
                accel={'linear': dict(zip('xyz', map(float, log.u_des[i, :3]))),
                       'angular': dict(zip('xyz', map(float, log.u_des[i, 3:])))}))
            writer.write('/safety_filter/barrier', ns, writer.message(
                'std_msgs/msg/Float64MultiArray',
                layout={'dim': [{'label': names, 'size': len(log.control_point_names),
                                 'stride': len(log.control_point_names)}]},
                data=log.barrier[i]))
            if log.reports:
                pass  # every report, below
            elif np.all(np.isfinite(log.obstacle_estimate[i])):
                writer.write('/obstacle/state', ns, _obstacle_state(
                    writer, float(log.estimate_stamp[i]), obstacle_name,
                    log.obstacle_estimate[i], log.obstacle_velocity[i],
                    log.obstacle_acceleration[i]))
                writer.write('/predicted/obstacle_state', ns, _obstacle_state(
                    writer, t + config.delay_s, obstacle_name, log.obstacle_predicted[i],
                    log.obstacle_velocity[i], log.obstacle_acceleration[i]))
            writer.write('/diagnostics', ns, _diagnostics(writer, t, log, i, config))
            while next_report < len(log.reports) and log.reports[next_report][0] <= t:
                _, report, prediction = log.reports[next_report]
                writer.write('/obstacle/state', ns, _states(writer, report))
                writer.write('/predicted/obstacle_state', ns, _states(writer, prediction))
                next_report += 1
            if i % MARKER_EVERY == 0:
                writer.write('/safety_filter/markers', ns,
                             _markers(writer, t, log, i, robot, radii, config))


def _diagnostics(writer: ResultBagWriter, t: float, log: ClosedLoopLog, i: int,
                 config: ExperimentConfig) -> Any:
    status = STATUS_NAMES[int(log.status[i])]
    level = STATUS_LEVELS[status]
    finite = log.barrier[i][np.isfinite(log.barrier[i])]
    values = {'gamma': config.filter.gamma, 'fallback': status,
              'min_h': float(finite.min()) if finite.size else float('nan'),
              'solve_time_us': float(log.solve_us[i]), 'filter_step_us': float(log.step_us[i])}
    message = STATUS_MESSAGES[status]
    return writer.message(
        'diagnostic_msgs/msg/DiagnosticArray', header=_header(writer, t, ''),
        status=[{'level': level, 'name': 'safety_filter', 'message': message,
                 'hardware_id': 'cbf_safety',
                 'values': [{'key': k, 'value': str(v)} for k, v in values.items()]}])


def _markers(writer: ResultBagWriter, t: float, log: ClosedLoopLog, i: int, robot: Any,
             radii: np.ndarray, config: ExperimentConfig) -> Any:
    snap = robot.snapshot(log.q_actual[i], log.v_actual[i])
    markers = [_sphere(writer, t, 'control_points', j, snap.positions[j], 2 * radii[j],
                       barrier_rgba(float(log.barrier[i, j])))
               for j in range(len(radii))]
    # The link capsules, coloured by their surface distance to the obstacle (no h logged).
    index = {p.name: j for j, p in enumerate(robot.control_points)}
    for c, capsule in enumerate(config.capsules):
        a, b = snap.positions[index[capsule.start]], snap.positions[index[capsule.end]]
        rgba = barrier_rgba(float(log.capsule_distance[i, c]) if log.capsule_distance.size
                            else math.inf, 0.4)
        markers.extend(_capsule(writer, t, 'link_capsules', c, a, b, capsule.radius_m, rgba))
    obstacle_d = 2 * config.filter.obstacle_radius
    if np.all(np.isfinite(log.obstacle_recorded[i])):
        markers.append(_sphere(writer, t, 'obstacle', 0, log.obstacle_recorded[i], obstacle_d,
                               (0.2, 0.6, 1.0, 0.8)))
    if np.all(np.isfinite(log.obstacle_predicted[i])):
        markers.append(_sphere(writer, t, 'predicted_obstacle', 0, log.obstacle_predicted[i],
                               obstacle_d, (0.2, 0.6, 1.0, 0.3)))
    return writer.message('visualization_msgs/msg/MarkerArray', markers=markers)
