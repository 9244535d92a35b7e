"""Conversions between ROS messages and the core's numpy arrays and float seconds.

Times are float seconds of the node clock (ROS time, so ``use_sim_time`` is honoured) and
of the header stamps; positions are in :data:`~cbf_safety.ros.interface.WORLD_FRAME`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Transform, Twist
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.ros.interface import WORLD_FRAME

if TYPE_CHECKING:
    from cbf_safety.ros.spinning import CbfNode


def stamp_to_s(stamp: TimeMsg) -> float:
    """Return a ``builtin_interfaces/Time`` as seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: TimeMsg) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> TimeMsg:
    """Return integer nanoseconds as a ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return TimeMsg(sec=sec, nanosec=nanosec)


def s_to_stamp(seconds: float) -> TimeMsg:
    """Return seconds as a ``builtin_interfaces/Time`` (rounded to the nanosecond)."""
    return ns_to_stamp(round(seconds * 1e9))


def now_s(node: Node) -> float:
    """Return the node clock's time in seconds (sim time when ``use_sim_time``)."""
    return node.get_clock().now().nanoseconds * 1e-9


def joint_state_msg(stamp_s: float, names: list[str], q: np.ndarray,
                    v: np.ndarray) -> JointState:
    """Build a JointState (positions rad, velocities rad/s) in the given joint order."""
    msg = JointState()
    msg.header.stamp = s_to_stamp(stamp_s)
    msg.name = list(names)
    msg.position = [float(x) for x in q]
    msg.velocity = [float(x) for x in v]
    return msg


def joint_arrays(msg: JointState, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Return (q, v) of a JointState in the order of ``names`` (the URDF's).

    A message without names is taken to be in URDF order; a missing velocity is zero.

    Raises:
        ValueError: A joint is missing, the sizes do not match, or a value is not finite.
    """
    n = len(names)
    position = np.asarray(msg.position, dtype=float)
    velocity = np.asarray(msg.velocity, dtype=float) if len(msg.velocity) else np.zeros(
        position.shape)
    if velocity.shape != position.shape:
        raise ValueError(f'{len(msg.velocity)} velocities for {len(msg.position)} positions')
    if len(msg.name):
        if len(msg.name) != position.shape[0]:
            raise ValueError(f'{len(msg.name)} names for {position.shape[0]} positions')
        index = {name: i for i, name in enumerate(msg.name)}
        missing = [name for name in names if name not in index]
        if missing:
            raise ValueError(f'joint(s) {", ".join(missing)} missing')
        order = [index[name] for name in names]
        position, velocity = position[order], velocity[order]
    elif position.shape != (n,):
        raise ValueError(f'expected {n} positions, got {position.shape[0]}')
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
        raise ValueError('non-finite joint value')
    return position, velocity


def joint_arrays_or_warn(node: CbfNode, msg: JointState, names: list[str], topic: str
                         ) -> tuple[np.ndarray, np.ndarray] | None:
    """Return :func:`joint_arrays` of ``msg``, or None after a throttled warning naming why."""
    try:
        return joint_arrays(msg, names)
    except ValueError as err:
        node.log_throttled(5.0, 'warn', f'{topic} ignored: {err}')
        return None


def obstacle_state_msg(states: ObstacleStates) -> MultiDOFJointTrajectory:
    """Build the ``/obstacle/state`` message: one point, obstacle k in slot k.

    The header stamp is ``stamp_s``, the time the states refer to; the point's
    ``time_from_start`` is how far they were extrapolated from the estimate behind them
    (``stamp_s − measured_s``: τ-ish for ``/predicted/obstacle_state``, negative for an
    estimate stamped after the prediction time, zero for the tracker's own estimates), so a
    reader recovers the measurement's stamp as header stamp − time_from_start. A point's
    sphere radius (``states.radii``, m) travels in ``velocities[k].angular.x`` (a point has
    no angular velocity; 0: the filter's ``obstacle_radius``).
    """
    msg = MultiDOFJointTrajectory()
    msg.header.stamp = s_to_stamp(states.stamp_s)
    msg.header.frame_id = WORLD_FRAME
    msg.joint_names = list(states.names)
    point = MultiDOFJointTrajectoryPoint()
    if states.measured_s is not None:
        ahead_ns = round(states.stamp_s * 1e9) - round(states.measured_s * 1e9)
        sec, nanosec = divmod(ahead_ns, 1_000_000_000)
        point.time_from_start = DurationMsg(sec=sec, nanosec=nanosec)
    radii = states.radii if states.radii is not None else np.zeros(len(states.names))
    for p, v, a, r in zip(states.positions, states.velocities, states.accelerations, radii):
        transform = Transform()
        transform.translation.x, transform.translation.y, transform.translation.z = (
            float(p[0]), float(p[1]), float(p[2]))
        transform.rotation.w = 1.0
        twist = Twist()
        twist.linear.x, twist.linear.y, twist.linear.z = float(v[0]), float(v[1]), float(v[2])
        twist.angular.x = float(r)
        accel = Twist()
        accel.linear.x, accel.linear.y, accel.linear.z = float(a[0]), float(a[1]), float(a[2])
        point.transforms.append(transform)
        point.velocities.append(twist)
        point.accelerations.append(accel)
    msg.points = [point]
    return msg


def obstacle_states(msg: MultiDOFJointTrajectory) -> ObstacleStates:
    """Read an ``/obstacle/state`` message (missing velocities/accelerations/radii are zero).

    Raises:
        ValueError: No point, sizes that do not match, a non-finite value, or a radius
            outside [0, 2] m.
    """
    if not msg.points:
        raise ValueError('obstacle state without a point')
    point = msg.points[0]
    k = len(point.transforms)
    if len(msg.joint_names) != k:
        raise ValueError(f'{len(msg.joint_names)} names for {k} obstacle transforms')
    if msg.header.frame_id not in ('', WORLD_FRAME):
        raise ValueError(f'obstacle frame {msg.header.frame_id!r} is not {WORLD_FRAME!r}')
    positions = np.array([[t.translation.x, t.translation.y, t.translation.z]
                          for t in point.transforms], dtype=float).reshape(k, 3)
    velocities = np.zeros((k, 3))
    accelerations = np.zeros((k, 3))
    radii = np.zeros(k)
    for i, twist in enumerate(point.velocities[:k]):
        velocities[i] = (twist.linear.x, twist.linear.y, twist.linear.z)
        radii[i] = twist.angular.x
    for i, twist in enumerate(point.accelerations[:k]):
        accelerations[i] = (twist.linear.x, twist.linear.y, twist.linear.z)
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))
            and np.all(np.isfinite(accelerations))):
        raise ValueError('non-finite obstacle state')
    if not (np.all(np.isfinite(radii)) and np.all(radii >= 0.0) and np.all(radii <= 2.0)):
        raise ValueError(f'obstacle radii (velocities[k].angular.x) must be in [0, 2] m, '
                         f'got {radii.tolist()}')
    stamp = stamp_to_s(msg.header.stamp)
    ahead = point.time_from_start
    measured = (stamp - (ahead.sec + ahead.nanosec * 1e-9)
                if ahead.sec or ahead.nanosec else None)
    return ObstacleStates(stamp, list(msg.joint_names), positions, velocities, accelerations,
                          measured, radii)


def status_name(node: Node, name: str) -> str:
    """Return the /diagnostics status name of a node: ``name``, or ``arm1/name`` in /arm1.

    /diagnostics stays one absolute topic for all arms, so a namespaced node's status says
    whose it is; in the root namespace it is ``name`` as always.
    """
    namespace = node.get_namespace().strip('/')
    return f'{namespace}/{name}' if namespace else name


def diagnostic_status(name: str, level: bytes, message: str,
                      values: dict[str, Any]) -> DiagnosticStatus:
    """Build a DiagnosticStatus with key-values (floats printed with 6 significant digits)."""
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=name)
    for key, value in values.items():
        text = f'{value:.6g}' if isinstance(value, float) else str(value)
        status.values.append(KeyValue(key=key, value=text))
    return status


def diagnostic_array(node: Node, name: str, level: bytes, message: str,
                     values: dict[str, Any], stamp_s: float | None = None) -> DiagnosticArray:
    """Build the node's /diagnostics message: one status named by :func:`status_name`.

    Args:
        node: the node reporting (its namespace names the status, its clock stamps it).
        name: the node's own name (``NODE``).
        level: ``DiagnosticStatus.OK``, ``WARN`` or ``ERROR``.
        message: one line.
        values: key-values (see :func:`diagnostic_status`).
        stamp_s: the header stamp, s (None: the node clock's now).
    """
    array = DiagnosticArray()
    array.header.stamp = (node.get_clock().now().to_msg() if stamp_s is None
                          else s_to_stamp(stamp_s))
    array.status = [diagnostic_status(status_name(node, name), level, message, values)]
    return array


def message_class(msgtype: str) -> Any:
    """Return the rclpy message class of ``pkg/msg/Type``, or None when it is not installed."""
    package, _, name = msgtype.rpartition('/')
    try:
        return getattr(importlib.import_module(package.replace('/', '.')), name)
    except (ImportError, AttributeError, ValueError):
        return None
