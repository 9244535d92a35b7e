"""The arm of the capsule and limb tests: control points at its links' ends, capsules on them.

Also what both tests check against: a dense sampling of a segment and smooth trajectories
(parabolas for points, sines for the joints) to take finite differences along.
"""

from __future__ import annotations

import numpy as np

from cbf_safety.core import ControlPoint, RobotModel, bundled_urdf_path

#: Control points at the ends of the links (name, frame, offset m, radius m); 'side' is off
#: its frame's origin, so the capsule to it checks the offsets too.
POINTS = (('shoulder', 'link_2', (0.0, 0.0, 0.0), 0.10), ('elbow', 'elbow', (0.0, 0.0, 0.0), 0.10),
          ('wrist', 'wrist', (0.0, 0.0, 0.0), 0.10), ('flange', 'flange', (0.0, 0.0, 0.0), 0.08),
          ('side', 'link_4', (0.2, 0.1, 0.05), 0.05))
#: Capsules between them (name, start point, end point, radius m).
CAPSULES = (('upper_arm', 'shoulder', 'elbow', 0.10), ('forearm', 'elbow', 'wrist', 0.10),
            ('hand', 'wrist', 'flange', 0.08), ('side', 'side', 'flange', 0.05))
#: The joint positions the tests start from, rad.
Q0 = np.array([-0.46, 0.3, -0.3, 0.0, -1.3, 0.0])


def capsule_arm() -> RobotModel:
    """Return the bundled arm with the control points of ``POINTS``, task frame tool0."""
    points = [ControlPoint(name, frame, np.array(offset), radius)
              for name, frame, offset, radius in POINTS]
    return RobotModel(bundled_urdf_path('fanuc_cr15ia_like'), points, 'tool0')


def dense_distance(a, b, o, samples: int = 200_001) -> float:
    """Return min over s of ‖a + s(b − a) − o‖ on a dense grid of s."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return float(np.sqrt((((a + s * (b - a)) - o) ** 2).sum(axis=1)).min())


def parabola(p, v, a, t):
    """Return position and velocity at t from p with velocity v and acceleration a."""
    return p + v * t + 0.5 * a * t * t, v + a * t


def joint_path(t: float):
    """Return q(t) = q0 + A sin(ωt + φ), its q̇ and its q̈ (fixed A, ω, φ)."""
    rng = np.random.default_rng(4)
    amp, omega, phase = rng.uniform(0.1, 0.3, 6), rng.uniform(1.0, 3.0, 6), rng.uniform(0, 6, 6)
    q = Q0 + amp * np.sin(omega * t + phase)
    v = amp * omega * np.cos(omega * t + phase)
    return q, v, -amp * omega ** 2 * np.sin(omega * t + phase)
