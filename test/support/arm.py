"""The arm the core's tests use: the bundled CR-15iA-like URDF with the experiment's points."""

from __future__ import annotations

import numpy as np

from cbf_safety.core import (FLANGE_DOWN, ControlPoint, RobotModel, bundled_urdf_path,
                             solve_pose)

#: The experiment's control points on the CR-15iA-like arm: (frame, radius m).
POINTS = (('upper_arm_mid', 0.12), ('elbow', 0.12), ('forearm_mid', 0.10), ('wrist', 0.10),
          ('flange', 0.08))


def five_point_arm() -> RobotModel:
    """The bundled arm with the five control points and the task frame tool0."""
    points = [ControlPoint(name, name, np.zeros(3), radius) for name, radius in POINTS]
    return RobotModel(bundled_urdf_path('fanuc_cr15ia_like'), points, 'tool0')


def line_start_pose(robot: RobotModel) -> np.ndarray:
    """Joint positions with the flange at (0.8, −0.4, 0.5) m, pointing down."""
    return solve_pose(robot, np.array([0.8, -0.4, 0.5]), FLANGE_DOWN,
                      np.array([-0.46, 0.3, -0.3, 0.0, -1.3, 0.0]))
