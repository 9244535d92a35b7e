"""The markers' shared geometry: a cylinder turned onto its capsule's segment, the h colours."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from cbf_safety.experiment.marker_geometry import H_GREEN_M, barrier_rgba, z_to

DIRECTIONS = [(0.0, 0.0, 1.0), (0.0, 0.0, -2.0), (1.0, 0.0, 0.0), (0.0, -3.0, 0.0),
              (0.3, -0.4, 0.5), (1e-12, 0.0, -1.0), *np.random.default_rng(5).normal(
                  size=(20, 3))]


@pytest.mark.parametrize('direction', DIRECTIONS)
def test_the_cylinders_axis_is_turned_onto_the_segment(direction):
    """The quaternion is unit and turns +z onto the segment's direction (Pinocchio's
    rotation of it, to 1e-12)."""
    x, y, z, w = z_to(direction)
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0, abs_tol=1e-12)
    rotation = pin.Quaternion(w, x, y, z).toRotationMatrix()
    d = np.asarray(direction, dtype=float)
    np.testing.assert_allclose(rotation @ [0.0, 0.0, 1.0], d / np.linalg.norm(d), atol=1e-12)


def test_colours_run_from_red_at_contact_to_green_and_grey_without_an_obstacle():
    """h ≤ 0 red, h ≥ H_GREEN_M green, half-way half each; a non-finite h grey."""
    assert barrier_rgba(-0.1) == barrier_rgba(0.0) == (1.0, 0.0, 0.0, 0.6)
    assert barrier_rgba(H_GREEN_M) == barrier_rgba(5.0) == (0.0, 1.0, 0.0, 0.6)
    assert barrier_rgba(H_GREEN_M / 2, 0.4) == pytest.approx((0.5, 0.5, 0.0, 0.4))
    assert barrier_rgba(math.inf)[:3] == barrier_rgba(math.nan)[:3] == (0.5, 0.5, 0.5)
