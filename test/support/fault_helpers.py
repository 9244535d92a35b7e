"""What the fault-injection tests (test_faults.py) share: bags with faults, clearance, braking.

Obstacle bags are cut from the bundled ``walk_around`` recording with their stamps and log
times kept, so a gap between two pieces is a real pause of the mocap stream when
``bag_player`` plays them. Clearance is measured as in test_nodes.py: every control-point
sphere of the robot at its reported joint positions against the played obstacle sphere, no
margin; only where the obstacle position is known (between two played samples at most
``MAX_TRACK_GAP_S`` apart), never across a gap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from trajectory_msgs.msg import MultiDOFJointTrajectory

from cbf_safety.experiment.bag_io import ResultBagWriter, read_obstacle_recording
from cbf_safety.experiment.closed_loop import ExperimentConfig
from cbf_safety.experiment.parameters import load_parameter_file

ROOT = Path(__file__).resolve().parents[2]
WALK_AROUND = ROOT / 'bags' / 'walk_around'
OBSTACLE_TOPIC = '/vicon/box/box'
STAMP_TOLERANCE = 1e-4
"""Relative allowance on rates computed from two commands' stamps: the nodes' clock in float
seconds since the epoch resolves 0.24 µs, 3e-5 of an 8 ms period (the integration step and
the stamp's nanoseconds can differ by that much)."""
_FILTER = load_parameter_file(ROOT / 'config' / 'experiment.yaml')['safety_filter']
RATE_HZ = float(_FILTER['rate'])
TIMEOUT_S = float(_FILTER['obstacle_timeout'])
ACCEL_LIMIT = float(_FILTER['max_joint_acceleration'][0])  # rad/s², all joints
SPEED_LIMIT = float(_FILTER['max_joint_velocity'][0])  # rad/s
LATENCY_S = 0.15
"""Allowance for DDS hops, the filter's cycle phase and a loaded machine, s."""
MAX_TRACK_GAP_S = 0.2
"""Longest gap between two played samples that clearance interpolates across, s."""
DEEP = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                  reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
"""The probe's subscriptions: reliable and deep, so it sees every message in order."""


def start_tracker_with_publisher(processes: Any, probe: Any) -> tuple[Any, list, list]:
    """Start ``obstacle_tracker`` and a probe publisher on its input, matched both ways.

    Returns the publisher and the probe's records of /obstacle/state and /diagnostics.
    """
    processes.start('obstacle_tracker')
    states = probe.record('/obstacle/state', MultiDOFJointTrajectory, DEEP)
    diagnostics = probe.record('/diagnostics', DiagnosticArray, DEEP)
    publisher = probe.node.create_publisher(TransformStamped, OBSTACLE_TOPIC,
                                            qos_profile_sensor_data)
    probe.parameters('obstacle_tracker', timeout=30.0)
    assert probe.spin_until(lambda: publisher.get_subscription_count() > 0, 10.0)
    probe.spin_for(0.5)  # the tracker's side of the match
    return publisher, states, diagnostics


def stamp_s(msg: Any) -> float:
    """Header stamp of a message, s."""
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def write_pieces(folder: Path, pieces: Sequence[tuple[float, float]],
                 source: Path = WALK_AROUND, hold: tuple[float, float, float] | None = None
                 ) -> Path:
    """Copy the obstacle samples of ``source`` inside each (start, stop) window (s from its start).

    Stamps and log times are kept, so the time between two windows is a pause of the stream.
    With ``hold = (start, stop, seconds)``, the samples of that window (the box held still,
    only noise moving) are repeated after the last piece, back to back, for ``seconds`` more.
    """
    recording = read_obstacle_recording(source)
    t = recording.stamps_s - recording.stamps_s[0]
    keep = np.zeros(t.shape, dtype=bool)
    for start, stop in pieces:
        keep |= (t >= start) & (t <= stop)
    samples = list(zip(recording.stamps_s[keep], recording.log_stamps_s[keep],
                       recording.positions[keep]))
    if hold is not None:
        start, stop, seconds = hold
        window = (t >= start) & (t < stop)
        end = samples[-1][0]
        for k in range(1, int(np.ceil(seconds / (stop - start))) + 1):
            shift = end + (k - 1) * (stop - start) + 0.01 - recording.stamps_s[window][0]
            samples += [(s + shift, log + shift, p) for s, log, p in zip(
                recording.stamps_s[window], recording.log_stamps_s[window],
                recording.positions[window])]
    with ResultBagWriter(folder) as bag:
        bag.add_topic(OBSTACLE_TOPIC, 'geometry_msgs/msg/TransformStamped')
        for stamp, log, p in samples:
            bag.write_transform(OBSTACLE_TOPIC, round(log * 1e9), round(stamp * 1e9), p)
    return folder


def track(mocap: list[tuple[float, Any]]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps (s) and positions (m) of received TransformStamped samples, by stamp."""
    t = np.array([stamp_s(m) for _, m in mocap])
    p = np.array([[m.transform.translation.x, m.transform.translation.y,
                   m.transform.translation.z] for _, m in mocap]).reshape(-1, 3)
    order = np.argsort(t, kind='stable')
    return t[order], p[order]


def clearances(states: list[tuple[float, Any]], mocap: list[tuple[float, Any]],
               config: ExperimentConfig | None = None) -> np.ndarray:
    """Smallest sphere-to-sphere distance (m) of each reported joint state with a known obstacle.

    Control-point spheres (radii of the experiment) at ``/joint_states`` positions against
    the obstacle sphere (``obstacle_radius``) interpolated between played samples; states
    where the obstacle is not known (before, after, or in a gap) are left out.
    """
    config = config or ExperimentConfig()
    robot = config.robot()
    radii = np.array([p.radius for p in robot.control_points]) + config.filter.obstacle_radius
    track_t, track_p = track(mocap)
    out = []
    zero = np.zeros(robot.n)
    for _, msg in states:
        t = stamp_s(msg)
        k = int(np.searchsorted(track_t, t))
        if k == 0 or k == track_t.size or track_t[k] - track_t[k - 1] > MAX_TRACK_GAP_S:
            continue
        obstacle = np.array([np.interp(t, track_t, track_p[:, i]) for i in range(3)])
        points = robot.snapshot(np.array(msg.position), zero).positions
        out.append(float(np.min(np.linalg.norm(points - obstacle, axis=1) - radii)))
    return np.array(out)


Arrays = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def command_arrays(commands: list[tuple[float, Any]]) -> Arrays:
    """Receive times (monotonic s), stamps (s), positions (rad) and velocities (rad/s)."""
    received = np.array([t for t, _ in commands])
    stamps = np.array([stamp_s(m) for _, m in commands])
    q = np.array([m.position for _, m in commands])
    v = np.array([m.velocity for _, m in commands])
    return received, stamps, q, v


def diagnostics_of(received: list[tuple[float, Any]], name: str) -> list[dict[str, Any]]:
    """Key-values of every status of ``name``, plus 'level' (int), 'message' and 'received'."""
    out = []
    for t, array in received:
        for status in array.status:
            if status.name == name:
                entry: dict[str, Any] = {kv.key: kv.value for kv in status.values}
                entry.update(level=int.from_bytes(status.level, 'little'),
                             message=status.message, received=t)
                out.append(entry)
    return out


def rest_after(received: np.ndarray, v: np.ndarray, after: float) -> int:
    """Index of the first command received after ``after`` with every velocity exactly 0."""
    (index,) = np.flatnonzero((received > after) & np.all(v == 0.0, axis=1))[:1]
    return int(index)


def assert_within_joint_limits(v: np.ndarray, stamps: np.ndarray) -> float:
    """Every command: |q̇| within its limit, |q̈| (between two commands' stamps) within its
    limit (the filter integrates over the time since its last command, not the period)."""
    qdd = np.abs(np.diff(v, axis=0)) / np.diff(stamps)[:, None]
    assert np.abs(v).max() <= SPEED_LIMIT * (1 + 1e-9)
    assert qdd.max() <= ACCEL_LIMIT * (1 + STAMP_TOLERANCE), qdd.max()
    return float(qdd.max())


def assert_brakes_and_holds(received: np.ndarray, q: np.ndarray, v: np.ndarray,
                            lost: float, until: float) -> tuple[float, int]:
    """After data are lost at ``lost``: at rest in time, then the same position until ``until``.

    Returns the time from ``lost`` to rest (s) and the index of the first command at rest.
    """
    before = (received > lost - 0.5) & (received <= lost)
    speed = float(np.abs(v[before]).max())
    moved = received[np.any(v != 0.0, axis=1) & (received <= lost)]
    assert speed > 0.05, (f'the robot was not moving when the data stopped: |q̇| at most '
                          f'{speed:.3f} rad/s in the 0.5 s before, first moved '
                          f'{lost - moved[0] if moved.size else float("nan"):.2f} s before')
    first = rest_after(received, v, lost)
    stop_s = float(received[first] - lost)
    assert stop_s < TIMEOUT_S + speed / ACCEL_LIMIT + LATENCY_S, stop_s
    held = (received >= received[first]) & (received < until)
    assert np.count_nonzero(held) > 0.5 * RATE_HZ * (until - received[first])
    assert np.all(v[held] == 0.0)
    assert np.all(q[held] == q[first])
    return stop_s, first


def stale_reports(reports: list[dict[str, Any]], start: float, end: float
                  ) -> list[dict[str, Any]]:
    """Filter reports received in (start, end), which cover only cycles after ``start``."""
    return [r for r in reports if start + 0.12 < r['received'] < end]
