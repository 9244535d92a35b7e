"""``/safety_filter/markers``: a capsule is a cylinder along its segment and two end spheres."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from builtin_interfaces.msg import Duration, Time
from visualization_msgs.msg import Marker

from cbf_safety.ros.markers import barrier_color, capsule_markers

STAMP, LIFETIME = Time(sec=5), Duration(nanosec=300_000_000)


def test_a_capsule_is_a_cylinder_between_its_ends_with_a_sphere_at_each():
    """Cylinder at the midpoint, as long as the segment, 2r wide, its z along the segment;
    spheres of radius r at both ends; ids 3i, 3i + 1, 3i + 2 in the capsule's namespace."""
    a, b, r = np.array([0.8, -0.2, 0.5]), np.array([0.5, 0.2, 0.9]), 0.1
    cylinder, first, second = capsule_markers('link_capsules', 2, a, b, r, barrier_color(0.1),
                                              STAMP, LIFETIME)
    assert (cylinder.type, first.type, second.type) == (Marker.CYLINDER, Marker.SPHERE,
                                                        Marker.SPHERE)
    assert [m.id for m in (cylinder, first, second)] == [6, 7, 8]
    assert {m.ns for m in (cylinder, first, second)} == {'link_capsules'}
    assert all(m.header.frame_id == 'world' and m.header.stamp == STAMP
               and m.lifetime == LIFETIME for m in (cylinder, first, second))
    p, q = cylinder.pose.position, cylinder.pose.orientation
    np.testing.assert_allclose([p.x, p.y, p.z], (a + b) / 2, atol=1e-12)
    axis = pin.Quaternion(q.w, q.x, q.y, q.z).toRotationMatrix() @ [0.0, 0.0, 1.0]
    np.testing.assert_allclose(axis, (b - a) / np.linalg.norm(b - a), atol=1e-12)
    assert cylinder.scale.z == pytest.approx(np.linalg.norm(b - a))
    assert cylinder.scale.x == cylinder.scale.y == pytest.approx(2 * r)
    for sphere, centre in ((first, a), (second, b)):
        c = sphere.pose.position
        np.testing.assert_allclose([c.x, c.y, c.z], centre)
        assert sphere.scale.x == pytest.approx(2 * r)
    assert cylinder.color.r == pytest.approx(1.0 - 0.1 / 0.3)  # h 0.1 m: two thirds red


def test_a_capsule_of_one_point_is_its_sphere():
    """Both ends at one point (a sphere-like capsule): no cylinder of length 0."""
    markers = capsule_markers('limbs', 0, np.zeros(3), np.zeros(3), 0.05,
                              barrier_color(1.0), STAMP, LIFETIME)
    assert [m.type for m in markers] == [Marker.SPHERE, Marker.SPHERE]
