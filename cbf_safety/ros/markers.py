"""RViz / Foxglove markers of what the safety filter keeps apart (``/safety_filter/markers``).

Spheres for the control points and the obstacle points, capsules (a cylinder between two
centres and a sphere at each end) for the arm's link capsules and a person's limbs, all in
the world frame, each coloured by how close its barrier h of eq. (17) is to 0 where it has
one: red at h ≤ 0, green from ``H_GREEN_M`` up (:mod:`cbf_safety.experiment.marker_geometry`,
which the offline replay's result bag uses too).
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

from cbf_safety.experiment.marker_geometry import barrier_rgba, z_to
from cbf_safety.ros.interface import WORLD_FRAME


def barrier_color(h: float, alpha: float = 0.6) -> ColorRGBA:
    """:func:`~cbf_safety.experiment.marker_geometry.barrier_rgba` as a ColorRGBA."""
    r, g, b, a = barrier_rgba(h, alpha)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _marker(ns: str, index: int, kind: int, stamp: TimeMsg, lifetime: DurationMsg,
            color: ColorRGBA) -> Marker:
    marker = Marker()
    marker.header.frame_id = WORLD_FRAME
    marker.header.stamp = stamp
    marker.ns, marker.id = ns, index
    marker.type, marker.action = kind, Marker.ADD
    marker.pose.orientation.w = 1.0
    marker.color = color
    marker.lifetime = lifetime
    return marker


def sphere_marker(ns: str, index: int, centre: np.ndarray, radius_m: float, color: ColorRGBA,
                  stamp: TimeMsg, lifetime: DurationMsg) -> Marker:
    """Return a sphere of ``radius_m`` (m) at ``centre`` (3,) m."""
    marker = _marker(ns, index, Marker.SPHERE, stamp, lifetime, color)
    p = marker.pose.position
    p.x, p.y, p.z = (float(c) for c in centre)
    marker.scale.x = marker.scale.y = marker.scale.z = 2.0 * float(radius_m)
    return marker


def capsule_markers(ns: str, index: int, start: np.ndarray, end: np.ndarray, radius_m: float,
                    color: ColorRGBA, stamp: TimeMsg, lifetime: DurationMsg) -> list[Marker]:
    """Return a capsule from ``start`` to ``end`` (3,) m of ``radius_m`` (m).

    A cylinder along the segment (id 3·index) and a sphere at each end (3·index + 1, + 2);
    ends closer than 1 µm give the two spheres only.
    """
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    markers = [sphere_marker(ns, 3 * index + 1, a, radius_m, color, stamp, lifetime),
               sphere_marker(ns, 3 * index + 2, b, radius_m, color, stamp, lifetime)]
    span = b - a
    length = math.sqrt(float(span @ span))
    if length < 1e-6:
        return markers
    cylinder = _marker(ns, 3 * index, Marker.CYLINDER, stamp, lifetime, color)
    p, q = cylinder.pose.position, cylinder.pose.orientation
    p.x, p.y, p.z = (float(c) for c in 0.5 * (a + b))
    q.x, q.y, q.z, q.w = z_to(span)
    cylinder.scale.x = cylinder.scale.y = 2.0 * float(radius_m)
    cylinder.scale.z = length
    return [cylinder, *markers]
