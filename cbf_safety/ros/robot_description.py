"""The robot model of a node from its ``robot_description`` parameter."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from typing import Iterator

import numpy as np

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.robot_model import ControlPoint, RobotModel, bundled_urdf_path


def load_robot(robot_description: str, control_points: list[str] | None = None,
               radii: list[float] | None = None, task_frame: str | None = None) -> RobotModel:
    """Load the robot model: the URDF path of ``robot_description`` or the bundled arm.

    Raises:
        ConfigError: control_points and radii differ in length.
        ModelLoadError: The URDF does not load or a frame is unknown.
    """
    names = list(control_points or [])
    sizes = list(radii or [0.0] * len(names))
    if len(names) != len(sizes):
        raise ConfigError(f'control_points ({len(names)}) and control_point_radii '
                          f'({len(sizes)}) must have the same length')
    points = [ControlPoint(name, name, np.zeros(3), float(r)) for name, r in zip(names, sizes)]
    path = robot_description or bundled_urdf_path('fanuc_cr15ia_like')
    with _library_stderr() as printed:
        model = RobotModel(path, points, task_frame)
    if printed:  # a model that loads: keep what the URDF parser said (warnings)
        sys.stderr.write(printed[0])
    return model


@contextlib.contextmanager
def _library_stderr() -> Iterator[list[str]]:
    """Capture what C++ libraries print on file descriptor 2 (urdfdom's parse errors).

    A URDF that does not load makes urdfdom print its own lines before Pinocchio raises;
    the node's one FATAL line says the same, so on an exception the capture is dropped.
    Otherwise the captured text is in the yielded list.
    """
    printed: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as capture:
        os.dup2(capture.fileno(), 2)
        try:
            yield printed
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            text = capture.read().decode(errors='replace')
            if text:
                printed.append(text)


def urdf_text(robot_description: str) -> str:
    """Return the URDF text of ``robot_description``: URDF text, a path, or '' (bundled)."""
    if robot_description.lstrip().startswith('<'):
        return robot_description
    path = robot_description or bundled_urdf_path('fanuc_cr15ia_like')
    with open(path, encoding='utf-8') as handle:
        return handle.read()
