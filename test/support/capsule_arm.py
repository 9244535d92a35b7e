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


def assert_rates_match_finite_differences(barrier, robot: RobotModel, obstacles_at) -> None:
    """Check ḋ = d/dt d, d̈ = drift + gain·q̈ = d/dt ḋ and ḣ = d/dt h along ``joint_path``.

    ``barrier`` has ``distance_rates`` and ``rows``; ``obstacles_at(t)`` is the ObstacleSet
    at time t, s. Central differences with a 10 µs step.
    """
    def at(t: float):
        q, v, _ = joint_path(t)
        snap = robot.snapshot(q, v)
        obstacles = obstacles_at(t)
        return barrier.distance_rates(snap, obstacles), barrier.rows(snap, obstacles)
    _, _, qdd = joint_path(0.0)
    eps = 1e-5
    (_, d_dot, gain, drift), rows = at(0.0)
    (before, rows_before), (after, rows_after) = at(-eps), at(eps)
    np.testing.assert_allclose((after[0] - before[0]) / (2 * eps), d_dot, rtol=0, atol=1e-8)
    np.testing.assert_allclose((after[1] - before[1]) / (2 * eps), drift + gain @ qdd,
                               rtol=0, atol=1e-7)
    np.testing.assert_allclose((rows_after.h - rows_before.h) / (2 * eps), rows.hdot(qdd),
                               rtol=0, atol=1e-7)


def assert_gain_matches_second_differences(barrier, robot: RobotModel, obstacles_at) -> None:
    """Check d̈ = drift + gain·q̈ from second differences of d alone (no analytic rate).

    Along q(t) = q0 + q̇0 t + ½q̈t², and the gain's column i as the change of that d̈ with
    q̈_i (a unit step each way; d̈ is affine in q̈, so the step's size does not matter).
    """
    v0 = np.array([0.3, -0.2, 0.4, 0.5, -0.3, 0.2])
    qdd0 = np.array([1.0, -0.5, 0.8, -1.2, 0.6, 0.3])
    eps = 1e-4

    def second_difference(qdd: np.ndarray) -> np.ndarray:
        d = [barrier.distance_rates(robot.snapshot(Q0 + v0 * t + 0.5 * qdd * t * t,
                                                   v0 + qdd * t), obstacles_at(t))[0]
             for t in (-eps, 0.0, eps)]
        return (d[2] - 2.0 * d[1] + d[0]) / eps ** 2
    _, _, gain, drift = barrier.distance_rates(robot.snapshot(Q0, v0), obstacles_at(0.0))
    np.testing.assert_allclose(second_difference(qdd0), drift + gain @ qdd0, rtol=0, atol=1e-5)
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = 1.0
        column = (second_difference(qdd0 + dq) - second_difference(qdd0 - dq)) / 2.0
        np.testing.assert_allclose(column, gain[:, i], rtol=0, atol=1e-5)
