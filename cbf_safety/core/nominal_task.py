"""The nominal task of the experiment (Section VII-B): the flange goes back and forth on a line.

A reference point moves along the segment ``line_start → line_end`` and back at ``speed``;
a Cartesian PD law turns the tracking error into the desired acceleration u_des of eq. (18)
(linear, plus an angular part that holds the flange's orientation).

When the safety filter holds the flange back (an obstacle sits on the line), a purely
time-based reference would run away and keep pulling the flange into the obstacle, a
deadlock at h ≈ 0 that noise turns into contact. Here the reference *waits*: it advances at
full speed while the flange is within ``wait_error_m / 2`` of it, slows linearly beyond, and
stops at ``wait_error_m``; beyond that it moves along the line to the flange's place (back,
or ahead when the flange was pushed along), so the PD law stops pulling the flange into what
blocks it. The task resumes from there once
the way is free, its speed ramping up over ``ramp_time_s`` rather than jumping (also after
the robot was stopped for stale data).
"""

from __future__ import annotations

import functools
import math

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import fields_positive, finite_vector

#: The task's orientation: flange pointing down (tool z along −z of the world), tool x along
#: +x of the world.
FLANGE_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class LineTaskConfig:
    """Parameters of the line task.

    Attributes:
        line_start: (3,) first end of the line in ``world``, m.
        line_end: (3,) second end, m.
        speed: speed of the reference along the line, m/s.
        kp: position gain of the PD law, 1/s².
        kd: velocity gain, 1/s.
        kp_rotation: orientation gain, 1/s².
        kd_rotation: angular velocity gain, 1/s.
        wait_error_m: tracking error at which the reference stops and waits, m.
        ramp_time_s: time the reference takes to go from waiting back to full speed, s.
    """

    line_start: np.ndarray = field(default_factory=lambda: np.array([0.8, -0.4, 0.5]))
    line_end: np.ndarray = field(default_factory=lambda: np.array([0.8, 0.4, 0.5]))
    speed: float = 0.25
    kp: float = 25.0
    kd: float = 10.0
    kp_rotation: float = 25.0
    kd_rotation: float = 10.0
    wait_error_m: float = 0.05
    ramp_time_s: float = 1.0

    def __post_init__(self) -> None:
        start = finite_vector('line_start', self.line_start, 3, 'x, y, z in m')
        end = finite_vector('line_end', self.line_end, 3, 'x, y, z in m')
        if np.linalg.norm(end - start) < 1e-3:
            raise ConfigError('line_start and line_end must be at least 1 mm apart')
        object.__setattr__(self, 'line_start', start)
        object.__setattr__(self, 'line_end', end)
        fields_positive(self, ('speed', 'kp', 'kd', 'kp_rotation', 'kd_rotation',
                               'wait_error_m', 'ramp_time_s'))

    @functools.cached_property
    def length_m(self) -> float:
        """Length of the line, m."""
        return float(np.linalg.norm(self.line_end - self.line_start))


class LineTask:
    """Back-and-forth line reference with a waiting reference and a Cartesian PD law."""

    def __init__(self, config: LineTaskConfig, orientation: ArrayLike) -> None:
        """Create the task.

        Args:
            config: the line and the gains.
            orientation: (3, 3) rotation the flange holds (its start orientation), world.
        """
        self.config = config
        self.orientation = np.array(orientation, dtype=float).reshape(3, 3)
        self._direction = (config.line_end - config.line_start) / config.length_m
        self.progress_m = 0.0
        self.rate = 1.0  # fraction of `speed` the reference moves at
        self._last_stamp: float | None = None

    def reset(self) -> None:
        """Put the reference back at line_start."""
        self.progress_m = 0.0
        self.rate = 1.0
        self._last_stamp = None

    def reference(self, progress_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return the reference position (m) and unit direction of motion at a progress."""
        s = self.progress_m if progress_m is None else progress_m
        length = self.config.length_m
        phase = s % (2.0 * length)
        if phase <= length:
            return self.config.line_start + phase * self._direction, self._direction
        return self.config.line_end - (phase - length) * self._direction, -self._direction

    def update(self, stamp_s: float, position: ArrayLike, rotation: ArrayLike,
               linear_velocity: ArrayLike, angular_velocity: ArrayLike,
               speed_scale: float = 1.0) -> np.ndarray:
        """Advance the reference to ``stamp_s`` and return u_des = (p̈_des, ω̇_des).

        Args:
            stamp_s: time of the state, s.
            position: (3,) flange position, m.
            rotation: (3, 3) flange orientation.
            linear_velocity: (3,) flange velocity, m/s.
            angular_velocity: (3,) flange angular velocity (world), rad/s.
            speed_scale: at most this share of the task's speed, in [0, 1] (a speed
                override, e.g. from speed and separation monitoring): lowered at once,
                raised over ``ramp_time_s`` like the rate itself; 0 (a protective stop)
                also moves the reference to the flange, which the PD law then brakes.

        Returns:
            (6,) desired flange acceleration [linear m/s²; angular rad/s²] of eq. (18).
        """
        cfg = self.config
        position = np.asarray(position, dtype=float)
        reference, direction = self.reference()
        offset = reference - position
        # Scalars with math, not 0-d numpy calls (norm as np.linalg.norm computes it).
        error = math.sqrt(offset.dot(offset))
        allowed = min(max(2.0 - 2.0 * error / cfg.wait_error_m, 0.0), 1.0, speed_scale)
        dt = max(stamp_s - self._last_stamp, 0.0) if self._last_stamp is not None else 0.0
        rate = min(allowed, self.rate + dt / cfg.ramp_time_s)  # slows at once, speeds up gently
        self.rate = rate
        self.progress_m += rate * cfg.speed * dt
        if error > cfg.wait_error_m or speed_scale <= 0.0:
            # Held back (or pushed ahead), or a protective stop (speed_scale 0: the flange
            # must come to rest where it is, not catch up with a reference ahead of it): put
            # the reference where the flange is along this leg, so the PD law stops pulling
            # and brakes; never beyond the leg's ends.
            along = float((position - reference) @ direction)
            leg_start = self.progress_m - self.progress_m % cfg.length_m
            leg_end = leg_start + cfg.length_m - 1e-9
            self.progress_m = min(max(self.progress_m + along, leg_start), leg_end)
        self._last_stamp = stamp_s
        reference, direction = self.reference()
        u_des = np.empty(6)
        linear, angular = u_des[:3], u_des[3:]
        # p̈_des = kp (p_ref − p) + kd (ṗ_ref − ṗ), with ṗ_ref = rate · speed · direction.
        np.multiply(cfg.kp, reference - position, out=linear)
        linear += cfg.kd * (rate * cfg.speed * direction
                            - np.asarray(linear_velocity, dtype=float))
        # ω̇_des = kp_rot log3(R_des Rᵀ) − kd_rot ω.
        rotation_error = pin.log3(self.orientation.dot(np.asarray(rotation, dtype=float).T))
        np.multiply(cfg.kp_rotation, rotation_error, out=angular)
        angular -= cfg.kd_rotation * np.asarray(angular_velocity, dtype=float)
        return u_des

    def line_distances(self, positions: ArrayLike) -> np.ndarray:
        """Distances (m) of points (c, 3) to the line segment: :meth:`line_distance` per row."""
        offset = np.asarray(positions, dtype=float).reshape(-1, 3) - self.config.line_start
        # Row sums of products, not a matrix product: the same rounding as the 3-vector dot.
        along = np.clip((offset * self._direction).sum(axis=1), 0.0, self.config.length_m)
        off_line = offset - along[:, None] * self._direction
        return np.sqrt((off_line * off_line).sum(axis=1))

    def line_distance(self, position: ArrayLike) -> float:
        """Distance (m) from a point to the line segment: the deviation from the task."""
        offset = np.asarray(position, dtype=float) - self.config.line_start
        along = min(max(float(offset @ self._direction), 0.0), self.config.length_m)
        off_line = offset - along * self._direction
        return math.sqrt(off_line.dot(off_line))
