"""Rigid-body model of the arm on Pinocchio: control points, Jacobians, dynamics.

The barriers of the paper need, for every control point p on the arm, its world position,
its translational Jacobian J(q) (eq. 10, ``p_dot = J q_dot``) and the drift term
``J_dot q_dot`` of the second-order kinematics (eq. 16, ``p_ddot = J q_ddot + J_dot q_dot``);
the dynamic barrier of Sec. VI needs the joint-space inertia D(q) and gravity G(q) of the
Euler-Lagrange model (eq. 13). :class:`RobotModel` computes all of them with Pinocchio.

Angles in rad, lengths in m, velocities in rad/s, torques in N m, inertias in kg m^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Sequence

import numpy as np
import pinocchio as pin

from cbf_safety.core.errors import BadInputError, ConfigError, ModelLoadError, one_line

_WORLD = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

BUNDLED_ROBOTS = ('fanuc_cr15ia_like', 'puma560')

# PUMA 560 motor rotor inertias Jm [kg m^2] and gear ratios G (signed), from P. Corke's
# Robotics Toolbox models/mdl_puma560.m (Corke & Armstrong-Helouvry, ICRA 1994).
_PUMA560_JM = np.array([200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6])
_PUMA560_GEAR = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])

PUMA560_ARMATURE: np.ndarray = _PUMA560_JM * _PUMA560_GEAR ** 2
"""Motor inertia reflected to the PUMA 560 joints, Jm G^2 [kg m^2] (URDF cannot hold it).

Approximately 0.784, 2.325, 0.577, 0.191, 0.171, 0.194; applied as Pinocchio armature,
i.e. added to the diagonal of D(q) in eq. (13).
"""
PUMA560_ARMATURE.setflags(write=False)


def _pose(*q: float) -> np.ndarray:
    pose = np.array(q, dtype=float)
    pose.setflags(write=False)
    return pose


PUMA560_POSES: dict[str, np.ndarray] = {
    'qz': _pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    'qr': _pose(0.0, np.pi / 2, -np.pi / 2, 0.0, 0.0, 0.0),
    'qs': _pose(0.0, 0.0, -np.pi / 2, 0.0, 0.0, 0.0),
    'qn': _pose(0.0, np.pi / 4, np.pi, 0.0, np.pi / 4, 0.0),
}
"""Named PUMA 560 poses of Corke's Robotics Toolbox [rad]: zero, ready, stretch, nominal.

``qn`` is quoted as published: its q3 = pi lies outside the MATLAB limit set of the bundled
URDF (-225..45 deg); the equivalent angle -pi lies inside.
"""


@dataclass(frozen=True, eq=False)
class ControlPoint:
    """A sphere fixed on a link whose distance to obstacles the barriers keep positive.

    Attributes:
        name: Unique label of the point (used in logs and diagnostics).
        frame: Name of the URDF frame (link or fixed frame) the point is attached to.
        offset: Position of the sphere centre in ``frame`` [m], shape (3,).
        radius: Radius of the sphere around the centre [m], >= 0 (the R_w of eq. 9).
    """

    name: str
    frame: str
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f'control point name must be a non-empty string, got {self.name!r}')
        if not isinstance(self.frame, str) or not self.frame:
            raise ConfigError(f'control point {self.name!r}: frame must be a non-empty string, '
                              f'got {self.frame!r}')
        try:
            offset = np.array(self.offset, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'control point {self.name!r}: offset {self.offset!r} is not '
                              f'numeric') from exc
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ConfigError(f'control point {self.name!r}: offset must be 3 finite numbers '
                              f'[m], got {self.offset!r}')
        offset.setflags(write=False)
        object.__setattr__(self, 'offset', offset)
        try:
            radius = float(self.radius)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f'control point {self.name!r}: radius {self.radius!r} is not '
                              f'a number') from exc
        if not np.isfinite(radius) or radius < 0.0:
            raise ConfigError(f'control point {self.name!r}: radius must be finite and >= 0 '
                              f'[m], got {self.radius!r}')
        object.__setattr__(self, 'radius', radius)


@dataclass
class KinematicsSnapshot:
    """Kinematic quantities of one control cycle, as computed by :meth:`RobotModel.snapshot`.

    :meth:`RobotModel.snapshot` returns a new snapshot with its own arrays each call;
    :meth:`RobotModel.snapshot_reused` returns the model's one reused object, overwritten by
    its next call (the hot path of the filter). All vectors are expressed in the world frame
    (Pinocchio ``LOCAL_WORLD_ALIGNED``); k is the number of control points.

    Attributes:
        q: Joint positions [rad], shape (n,).
        v: Joint velocities [rad/s], shape (n,).
        positions: World positions of the control points [m], shape (k, 3).
        jacobians: Translational Jacobians J(q) of the control points, shape (k, 3, n),
            ``p_dot = J q_dot`` (eq. 10).
        jdot_qdot: ``J_dot q_dot`` of the control points [m/s^2], shape (k, 3): the classical
            acceleration of each point at q_ddot = 0 (eq. 16).
        task_position: Position of the task frame [m], shape (3,), or None without task frame.
        task_rotation: Orientation of the task frame, shape (3, 3), or None.
        task_jacobian: Task-frame Jacobian [linear; angular], shape (6, n), or None.
        task_jdot_qdot: Task-frame classical acceleration at q_ddot = 0, [linear; angular]
            [m/s^2; rad/s^2], shape (6,), or None.
        velocities: Velocities ``p_dot = J q_dot`` of the control points [m/s], shape (k, 3),
            or None (then :meth:`point_velocities` computes them).
    """

    q: np.ndarray
    v: np.ndarray
    positions: np.ndarray
    jacobians: np.ndarray
    jdot_qdot: np.ndarray
    task_position: np.ndarray | None = None
    task_rotation: np.ndarray | None = None
    task_jacobian: np.ndarray | None = None
    task_jdot_qdot: np.ndarray | None = None
    velocities: np.ndarray | None = None

    def copy(self) -> 'KinematicsSnapshot':
        """Return a snapshot with copies of all arrays (independent of this one)."""
        def dup(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a.copy()
        return KinematicsSnapshot(self.q.copy(), self.v.copy(), self.positions.copy(),
                                  self.jacobians.copy(), self.jdot_qdot.copy(),
                                  dup(self.task_position), dup(self.task_rotation),
                                  dup(self.task_jacobian), dup(self.task_jdot_qdot),
                                  dup(self.velocities))

    def point_velocities(self) -> np.ndarray:
        """Return the control points' velocities ṗ = J q̇ [m/s], shape (k, 3) (eq. 10).

        :attr:`velocities` when the snapshot holds them (a :class:`RobotModel` fills them
        in), else computed from :attr:`jacobians` and :attr:`v`.
        """
        if self.velocities is not None:
            return self.velocities
        return self.jacobians @ self.v


def bundled_urdf_path(name: str) -> Path:
    """Return the path of a URDF shipped with cbf_safety.

    Args:
        name: One of ``BUNDLED_ROBOTS`` ('fanuc_cr15ia_like', 'puma560').

    Returns:
        Path of ``cbf_safety/urdf/<name>.urdf`` inside the installed package.

    Raises:
        ModelLoadError: ``name`` is not a bundled robot, or its file is missing.
    """
    if name not in BUNDLED_ROBOTS:
        raise ModelLoadError(f'unknown bundled robot {name!r}; known: {", ".join(BUNDLED_ROBOTS)}')
    path = Path(str(resources.files('cbf_safety') / 'urdf' / f'{name}.urdf'))
    if not path.is_file():
        raise ModelLoadError(f'bundled URDF for {name!r} is missing from the installation: {path}')
    return path


def _is_urdf_text(source: object) -> bool:
    """Tell URDF XML text (a string whose first non-blank character is '<') from a path."""
    return isinstance(source, str) and source.lstrip().startswith('<')


class RobotModel:
    """Pinocchio model of a fixed-base arm with control points and an optional task frame.

    Every control point becomes a Pinocchio operational frame (``OP_FRAME``) placed at the
    parent frame's placement times the point's offset, so Pinocchio itself computes its
    Jacobian (eq. 10) and classical acceleration ``J_dot q_dot`` (eq. 16).

    Three sources: ``RobotModel(path, ...)`` loads a URDF file;
    :meth:`from_urdf_string` (or the constructor given a string that starts with '<', as the
    ROS ``robot_description`` carries it) parses URDF XML text; :meth:`from_model` takes a
    ready ``pinocchio.Model`` (copied, never modified).

    Attributes:
        model: The Pinocchio model (with the control-point frames and armature).
        data: The Pinocchio data filled by :meth:`snapshot` (other methods use their own).
        urdf_path: The URDF file loaded, or None for URDF text or a Pinocchio model.
        source: Short name of the source for messages: the file name, or the robot name.
        n: Number of joints (= nq = nv).
        joint_names: Joint names in configuration order.
        position_lower: Lower position limits from the URDF [rad], shape (n,).
        position_upper: Upper position limits from the URDF [rad], shape (n,).
        velocity_limit: Velocity limits from the URDF [rad/s], shape (n,).
        control_points: The control points, in the row order of the snapshot arrays.
        task_frame: Name of the task frame, or None.
    """

    def __init__(self, urdf_path: str | Path, control_points: Sequence[ControlPoint] = (),
                 task_frame: str | None = None, armature: np.ndarray | None = None) -> None:
        if _is_urdf_text(urdf_path):
            self._setup_text(str(urdf_path), control_points, task_frame, armature)
            return
        path = Path(urdf_path)
        if not path.is_file():
            raise ModelLoadError(f'URDF file not found: {path}')
        try:
            model = pin.buildModelFromUrdf(str(path))
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError on bad XML.
            raise ModelLoadError(f'cannot parse URDF {path}: {one_line(exc, 200)}') from exc
        self._setup(model, path, path.name, control_points, task_frame, armature)

    @classmethod
    def from_urdf_string(cls, urdf_xml: str, control_points: Sequence[ControlPoint] = (),
                         task_frame: str | None = None, armature: np.ndarray | None = None
                         ) -> 'RobotModel':
        """Load the arm from URDF XML text (e.g. the ROS ``robot_description``).

        Args:
            urdf_xml: The URDF document, parsed by Pinocchio's ``buildModelFromXML``.
            control_points: Control points to attach (see :class:`ControlPoint`).
            task_frame: Optional frame whose pose and 6-D Jacobian the snapshot reports.
            armature: Optional rotor inertia per joint [kg m^2], shape (n,).

        Returns:
            The loaded model; its ``urdf_path`` is None.

        Raises:
            ModelLoadError: The text is not a URDF, not a fixed-base arm, or a frame is
                unknown.
        """
        if not isinstance(urdf_xml, str):
            raise ModelLoadError(f'URDF text must be a string, got {type(urdf_xml).__name__}')
        robot = cls.__new__(cls)
        robot._setup_text(urdf_xml, control_points, task_frame, armature)
        return robot

    @classmethod
    def from_model(cls, model: pin.Model, control_points: Sequence[ControlPoint] = (),
                   task_frame: str | None = None, armature: np.ndarray | None = None
                   ) -> 'RobotModel':
        """Wrap a ready Pinocchio model (copied: the given one is not modified).

        Args:
            model: A fixed-base ``pinocchio.Model`` (nq = nv > 0). Gravity is set to
                9.81 m/s^2 along -z, as for a URDF.
            control_points: Control points to attach (see :class:`ControlPoint`).
            task_frame: Optional frame whose pose and 6-D Jacobian the snapshot reports.
            armature: Optional rotor inertia per joint [kg m^2], shape (n,); None keeps the
                model's own.

        Returns:
            The wrapped model; its ``urdf_path`` is None.

        Raises:
            ModelLoadError: Not a Pinocchio model, not a fixed-base arm, or an unknown frame.
        """
        if not isinstance(model, pin.Model):
            raise ModelLoadError(f'expected a pinocchio.Model, got {type(model).__name__}')
        own = pin.Model(model)
        robot = cls.__new__(cls)
        robot._setup(own, None, f'pinocchio model {own.name!r}', control_points, task_frame,
                     armature)
        return robot

    def _setup_text(self, urdf_xml: str, control_points: Sequence[ControlPoint],
                    task_frame: str | None, armature: np.ndarray | None) -> None:
        """Parse URDF XML text with Pinocchio and set up from it."""
        try:
            model = pin.buildModelFromXML(urdf_xml)
        except Exception as exc:  # Pinocchio raises ValueError/RuntimeError on bad XML.
            raise ModelLoadError(f'cannot parse URDF text: {one_line(exc, 200)}') from exc
        self._setup(model, None, f'URDF text of {model.name!r}', control_points, task_frame,
                    armature)

    def _setup(self, model: pin.Model, path: Path | None, source: str,
               control_points: Sequence[ControlPoint], task_frame: str | None,
               armature: np.ndarray | None) -> None:
        """Check the model, add the control-point frames and allocate the snapshot."""
        if model.nq != model.nv or model.nv == 0:
            raise ModelLoadError(f'{source} must describe a fixed-base arm of revolute or '
                                 f'prismatic joints (nq={model.nq}, nv={model.nv})')
        self.urdf_path = path
        self.source = source
        self.n = int(model.nv)
        self.joint_names = [str(name) for name in list(model.names)[1:]]
        self.position_lower = np.array(model.lowerPositionLimit, dtype=float)
        self.position_upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        model.gravity = pin.Motion(np.array([0.0, 0.0, -9.81]), np.zeros(3))

        if armature is not None:
            arm = np.array(armature, dtype=float)
            if arm.shape != (self.n,) or not np.all(np.isfinite(arm)) or np.any(arm < 0.0):
                raise ConfigError(f'armature must be {self.n} finite values >= 0 [kg m^2], '
                                  f'got {armature!r}')
            model.armature = arm

        urdf_frames = [str(f.name) for f in model.frames]
        self.control_points = tuple(control_points)
        self._cp_frame_ids: list[int] = []
        seen: set[str] = set()
        for point in self.control_points:
            if not isinstance(point, ControlPoint):
                raise ConfigError(f'control points must be ControlPoint, got {point!r}')
            if point.name in seen:
                raise ConfigError(f'control point name {point.name!r} is used twice')
            seen.add(point.name)
            parent_id = self._existing_frame(model, point.frame, source, urdf_frames,
                                             f'control point {point.name!r}')
            parent = model.frames[parent_id]
            placement = parent.placement * pin.SE3(np.eye(3), np.asarray(point.offset))
            frame = pin.Frame(f'cbf_cp/{point.name}', parent.parentJoint, parent_id,
                              placement, pin.FrameType.OP_FRAME)
            self._cp_frame_ids.append(int(model.addFrame(frame, False)))

        self.task_frame = task_frame
        self._task_id: int | None = None
        if task_frame is not None:
            self._task_id = self._existing_frame(model, task_frame, source, urdf_frames,
                                                 'task frame')

        self.model = model
        self.data = model.createData()
        self._aux_data = model.createData()

        k = len(self.control_points)
        # The frames read every cycle: the control points, then the task frame. Each
        # quantity of all of them is one array, filled in place; the snapshot's arrays are
        # views of it: the 6-D LWA frame Jacobians (f, 6, n), whose linear rows are the
        # points' (k, 3, n) Jacobians and whose last is the task's; the classical
        # accelerations at q_ddot = 0 (f, 6); the positions (f, 3); and the frames'
        # velocities J q_dot (f, 6), whose linear part is the points' velocities.
        ids = self._cp_frame_ids
        self._frame_ids = ids + ([] if self._task_id is None else [self._task_id])
        f = len(self._frame_ids)
        self._frame_jacobians = np.zeros((f, 6, self.n))
        self._frame_accelerations = np.zeros((f, 6))
        self._frame_positions = np.zeros((f, 3))
        self._frame_velocities = np.zeros((f, 6))
        self._frame_velocities_flat = self._frame_velocities.reshape(6 * f)
        self._frame_jacobians_flat = self._frame_jacobians.reshape(6 * f, self.n)
        self._snapshot = KinematicsSnapshot(
            q=np.zeros(self.n), v=np.zeros(self.n),
            positions=self._frame_positions[:k], jacobians=self._frame_jacobians[:k, :3, :],
            jdot_qdot=self._frame_accelerations[:k, :3],
            velocities=self._frame_velocities[:k, :3])
        if self._task_id is not None:
            self._snapshot.task_position = self._frame_positions[k]
            self._snapshot.task_rotation = np.eye(3)
            self._snapshot.task_jacobian = self._frame_jacobians[k]
            self._snapshot.task_jdot_qdot = self._frame_accelerations[k]
        self._zero_acc = np.zeros(self.n)
        self._snapshot_key = b''
        # The control-point frames were appended one after the other: one slice of data.oMf
        # (one call) holds their placements.
        self._cp_frame_range: tuple[int, int] | None = None
        if ids and ids == list(range(ids[0], ids[0] + len(ids))):
            self._cp_frame_range = (ids[0], ids[0] + len(ids))

    @staticmethod
    def _existing_frame(model: pin.Model, name: str, source: str, urdf_frames: list[str],
                        what: str) -> int:
        if not isinstance(name, str) or not model.existFrame(name):
            body = [f for f in urdf_frames if f != 'universe']
            known = ', '.join(body[:8]) + (', ...' if len(body) > 8 else '')
            raise ModelLoadError(f'{what} names unknown frame {name!r} in {source}; '
                                 f'known frames include: {known}')
        return int(model.getFrameId(name))

    @classmethod
    def bundled(cls, name: str, control_points: Sequence[ControlPoint] = (),
                task_frame: str | None = None) -> 'RobotModel':
        """Load one of the URDFs shipped with cbf_safety.

        Args:
            name: 'fanuc_cr15ia_like' or 'puma560'; the PUMA gets ``PUMA560_ARMATURE``.
            control_points: Control points to attach (see :class:`ControlPoint`).
            task_frame: Optional frame whose pose and 6-D Jacobian the snapshot reports.

        Returns:
            The loaded model.

        Raises:
            ModelLoadError: Unknown robot name or unknown frame.
        """
        armature = PUMA560_ARMATURE if name == 'puma560' else None
        return cls(bundled_urdf_path(name), control_points, task_frame, armature)

    def _vector(self, x: np.ndarray, what: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        # x·x is finite only if every entry is (and |x| < ~1e154): one BLAS call, no warning.
        if arr.shape != (self.n,) or not math.isfinite(np.dot(arr, arr)):
            raise BadInputError(f'{what} must be {self.n} finite numbers, got shape '
                                f'{arr.shape}: {x!r}')
        return arr

    def snapshot(self, q: np.ndarray, v: np.ndarray) -> KinematicsSnapshot:
        """Return a new, independent :class:`KinematicsSnapshot` at (q, v).

        The numbers of :meth:`snapshot_reused`, copied (about 2 us more): a snapshot kept by
        the caller is never changed by a later call.

        Args:
            q: Joint positions [rad], shape (n,).
            v: Joint velocities [rad/s], shape (n,).

        Returns:
            A snapshot with its own arrays.

        Raises:
            BadInputError: ``q`` or ``v`` has the wrong shape or is not finite.
        """
        return self.snapshot_reused(q, v).copy()

    def snapshot_reused(self, q: np.ndarray, v: np.ndarray) -> KinematicsSnapshot:
        """Compute control-point positions, Jacobians and ``J_dot q_dot`` for one cycle.

        One kinematics pass, ``forwardKinematics(q, v, 0)``, ``computeJointJacobians`` and
        ``updateFramePlacements`` (so ``data`` holds every frame's placement); then per
        control point and the task frame one ``getFrameJacobian`` (world-aligned, eq. 10)
        and one ``getFrameClassicalAcceleration`` at q_ddot = 0, which is the drift
        ``J_dot q_dot`` of eq. (16), and its placement. Each quantity of all these frames
        is written into its reused array at once (the snapshot's arrays are views of
        them); the points' velocities ``p_dot = J q_dot`` are one matrix-vector product
        over all of them.

        Args:
            q: Joint positions [rad], shape (n,).
            v: Joint velocities [rad/s], shape (n,).

        Returns:
            The model's one reused snapshot object: its arrays are overwritten by the next
            ``snapshot_reused`` (or ``snapshot``) call with another state. For the hot path
            (the filter step); use :meth:`snapshot` to keep the result.

        Raises:
            BadInputError: ``q`` or ``v`` has the wrong shape or is not finite.
        """
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        shape = (self.n,)
        # q·q + v·v is finite only if every entry is (and |x| < ~1e154): no FP warning.
        if q.shape != shape or v.shape != shape or not math.isfinite(q.dot(q) + v.dot(v)):
            self._vector(q, 'q')
            self._vector(v, 'v')
        model, data, snap = self.model, self.data, self._snapshot
        # The same state as the last call (e.g. the task and the filter of one cycle): the
        # arrays already hold it. Compared bit for bit, so only an exact repeat is reused.
        key = q.tobytes() + v.tobytes()
        if key == self._snapshot_key:
            return snap
        self._snapshot_key = key
        pin.forwardKinematics(model, data, q, v, self._zero_acc)
        pin.computeJointJacobians(model, data)
        pin.updateFramePlacements(model, data)
        snap.q[:] = q
        snap.v[:] = v
        ids, world = self._frame_ids, _WORLD
        if not ids:
            return snap
        jacobian, acceleration = pin.getFrameJacobian, pin.getFrameClassicalAcceleration
        oMf, span = data.oMf, self._cp_frame_range
        # The control points' and the task's placements: one slice of data.oMf, one index.
        frames = oMf[span[0]:span[1]].tolist() if span else [oMf[fid] for fid in
                                                             self._cp_frame_ids]
        if self._task_id is not None:
            frames.append(oMf[self._task_id])
            snap.task_rotation[...] = frames[-1].rotation
        self._frame_positions[...] = [placement.translation for placement in frames]
        self._frame_jacobians[...] = [jacobian(model, data, fid, world) for fid in ids]
        self._frame_accelerations[...] = [acceleration(model, data, fid, world).vector
                                          for fid in ids]
        np.dot(self._frame_jacobians_flat, v, out=self._frame_velocities_flat)
        return snap

    def positions(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Return the control points' and the task frame's world positions [m] at ``q``.

        Forward kinematics of positions only (no Jacobians): for reporting, e.g. the
        distance of the measured arm to an obstacle. Does not touch :meth:`snapshot_reused`'s data.

        Args:
            q: Joint positions [rad], shape (n,).

        Returns:
            New arrays: (k, 3) control-point positions, and the (3,) task-frame position
            (None without a task frame).
        """
        q = self._vector(q, 'q')
        model, data = self.model, self._aux_data
        pin.forwardKinematics(model, data, q)
        placement = pin.updateFramePlacement
        points = np.empty((len(self._cp_frame_ids), 3))
        for i, fid in enumerate(self._cp_frame_ids):
            points[i] = placement(model, data, fid).translation
        task = None
        if self._task_id is not None:
            task = placement(model, data, self._task_id).translation.copy()
        return points, task

    def frame_position(self, q: np.ndarray, frame: str) -> np.ndarray:
        """Return the world position [m] of a URDF frame or control point at ``q``.

        Args:
            q: Joint positions [rad], shape (n,).
            frame: A frame name of the URDF, or the name of a control point.

        Returns:
            A new array of shape (3,).

        Raises:
            ModelLoadError: ``frame`` is neither a frame nor a control point.
        """
        q = self._vector(q, 'q')
        names = [p.name for p in self.control_points]
        if frame in names and not self.model.existFrame(frame):
            fid = self._cp_frame_ids[names.index(frame)]
        else:
            fid = self._existing_frame(self.model, frame, self.source,
                                       [str(f.name) for f in self.model.frames], 'frame')
        pin.forwardKinematics(self.model, self._aux_data, q)
        return pin.updateFramePlacement(self.model, self._aux_data, fid).translation.copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Return the joint-space inertia D(q) of eq. (13), armature included [kg m^2].

        Args:
            q: Joint positions [rad], shape (n,).

        Returns:
            A new symmetric (n, n) array (Pinocchio's CRBA fills only the upper triangle).
        """
        q = self._vector(q, 'q')
        upper = np.triu(pin.crba(self.model, self._aux_data, q))
        return upper + np.triu(upper, 1).T

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Return the generalized gravity torques G(q) of eq. (13) [N m], gravity along -z.

        Args:
            q: Joint positions [rad], shape (n,).

        Returns:
            A new array of shape (n,).
        """
        q = self._vector(q, 'q')
        return pin.computeGeneralizedGravity(self.model, self._aux_data, q).copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Solve eq. (13) for the joint accelerations, armature included (Pinocchio ABA).

        Args:
            q: Joint positions [rad], shape (n,).
            v: Joint velocities [rad/s], shape (n,).
            tau: Joint torques [N m], shape (n,).

        Returns:
            q_ddot = D(q)^-1 (tau - C(q, v) v - G(q)) [rad/s^2], a new array of shape (n,).
        """
        q = self._vector(q, 'q')
        v = self._vector(v, 'v')
        tau = self._vector(tau, 'tau')
        return pin.aba(self.model, self._aux_data, q, v, tau).copy()

    def clamp_to_limits(self, q: np.ndarray) -> np.ndarray:
        """Return a copy of ``q`` clipped to the URDF position limits [rad]."""
        return np.clip(self._vector(q, 'q'), self.position_lower, self.position_upper)
