"""Link capsules: the segment–point (and segment–segment) distance, its rates, the barrier.

The distances against a brute-force dense sampling of the segments; ḋ and d̈ against finite
differences, of the pure functions along parabolas and of the barrier along a smooth joint
trajectory of the bundled arm (J, J̇q̇ from Pinocchio), in the interior and at the clipped
ends; ∂d̈/∂q̈ against finite differences in q̈; and in closed loop, a point driven at the
middle of the upper arm: the end spheres alone let it reach the link's axis, the capsule
keeps it outside.
"""

from dataclasses import replace

import numpy as np
import pytest

from cbf_safety.core import (ArmBarrier, ArmSafetyFilter, ArmSafetyFilterConfig, Capsule,
                             CapsuleBarrier, ConfigError, ObstacleBarrier, ObstacleSet,
                             RobotModel)
from cbf_safety.core.capsule_barrier import segment_point_distance, segment_segment_distance
from support.capsule_arm import (CAPSULES, POINTS, Q0, assert_gain_matches_second_differences,
                                 assert_rates_match_finite_differences, capsule_arm,
                                 dense_distance, joint_path, parabola)

CONFIG = ArmSafetyFilterConfig()

#: How far h may dip below 0 at Δt = 8 ms, m (see test_cell_barriers.DIP_M).
DIP_M = 2.5e-3


@pytest.fixture(scope='module')
def robot() -> RobotModel:
    """The bundled arm with control points at its links' ends and the task frame tool0."""
    return capsule_arm()


@pytest.fixture(scope='module')
def capsules(robot) -> CapsuleBarrier:
    """The four capsules, bound to the robot and the default filter config."""
    return CapsuleBarrier(CAPSULES).bind(robot, CONFIG)


# --------------------------------------------------------------------------- segment–point


def test_segment_point_distance_is_that_of_a_dense_sampling() -> None:
    """ρ against the closest of 200001 points of the segment; s says which part is nearest."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b, o = rng.normal(size=(3, 3))
        result = segment_point_distance(a, b, o)
        assert float(result.distance) == pytest.approx(dense_distance(a, b, o), abs=1e-9)
        np.testing.assert_allclose(result.closest, a + result.s * (b - a), atol=1e-15)
        assert np.linalg.norm(result.closest - o) == pytest.approx(float(result.distance))
    a = np.array([0.1, 0.2, 0.3])
    # Broadcast: two segments (2, 1, 3) against three points (3, 3); a = b is a point.
    starts = np.array([[[0.0, 0.0, 0.0]], [a]])
    ends = np.array([[[1.0, 0.0, 0.0]], [a]])
    points = np.array([[0.5, 0.3, 0.0], [-0.4, 0.0, 0.3], [2.0, 0.0, 0.0]])
    result = segment_point_distance(starts, ends, points)
    assert result.distance.shape == (2, 3) and result.normal.shape == (2, 3, 3)
    np.testing.assert_allclose(result.distance[0], [0.3, 0.5, 1.0])
    np.testing.assert_allclose(result.s[0], [0.5, 0.0, 1.0])
    np.testing.assert_allclose(result.distance[1], np.linalg.norm(points - a, axis=1))
    np.testing.assert_array_equal(result.s[1], 0.0)
    # A point whose ends move apart: still the point now, s fixed at 0.
    moving = segment_point_distance(a, a, points[0], velocities=([0, 0, 0], [1, 0, 0],
                                                                 [0, 0, 0]))
    assert float(moving.s) == 0.0 and float(moving.s_rate) == 0.0


#: Segment (a, b) and point o for each region of the closest point.
SEGMENT_CASES = {
    'interior': ([0.0, 0.0, 0.0], [1.0, 0.2, -0.1], [0.4, 0.5, 0.3]),
    'before the start': ([0.0, 0.0, 0.0], [1.0, 0.2, -0.1], [-0.3, 0.2, 0.1]),
    'beyond the end': ([0.0, 0.0, 0.0], [1.0, 0.2, -0.1], [1.4, -0.1, 0.3]),
    'a point (a = b)': ([0.2, 0.1, 0.0], [0.2, 0.1, 0.0], [0.5, -0.2, 0.4]),
}


@pytest.mark.parametrize('case', list(SEGMENT_CASES))
def test_segment_point_rates_match_finite_differences(case: str) -> None:
    """a, b and o on parabolas: ρ̇ = d/dt ρ, ρ̈ = d/dt ρ̇ and ṡ = d/dt s, in every region."""
    ends = [np.array(x) for x in SEGMENT_CASES[case]]
    velocity = np.array([[0.3, -0.2, 0.5], [-0.4, 0.6, 0.1], [0.2, 0.3, -0.5]])
    accel = np.array([[1.0, 0.5, -0.3], [-0.7, 0.2, 0.9], [0.4, -1.1, 0.6]])
    if case.startswith('a point'):
        velocity[1], accel[1] = velocity[0], accel[0]   # b moves with a

    def at(t: float):
        moving = [parabola(ends[i], velocity[i], accel[i], t) for i in range(3)]
        return segment_point_distance(*(p for p, _ in moving), [v for _, v in moving], accel)
    eps = 1e-5
    now, before, after = at(0.0), at(-eps), at(eps)
    expected_s = {'interior': None, 'before the start': 0.0, 'beyond the end': 1.0,
                  'a point (a = b)': 0.0}[case]
    if expected_s is None:
        assert 0.1 < now.s < 0.9
    else:
        assert now.s == expected_s and now.s_rate == 0.0
    for value, rate in (('distance', 'rate'), ('rate', 'acceleration'), ('s', 's_rate')):
        difference = (getattr(after, value) - getattr(before, value)) / (2 * eps)
        assert difference == pytest.approx(float(getattr(now, rate)), abs=1e-8), (value, case)


def test_a_point_moving_along_a_fixed_segment_keeps_its_distance() -> None:
    """The sliding term: parallel to the segment, ρ̈ = 0 (not ‖w‖²/ρ, as for a point)."""
    result = segment_point_distance([0, 0, 0], [1, 0, 0], [0.5, 0.2, 0.0],
                                    velocities=([0, 0, 0], [0, 0, 0], [0.7, 0, 0]))
    assert float(result.rate) == 0.0 and float(result.s_rate) == pytest.approx(0.7)
    assert float(result.acceleration) == pytest.approx(0.0, abs=1e-15)


# --------------------------------------------------------------------------- segment–segment


#: Two segments (p0, p1, q0, q1) for each pair of regions of the closest points.
PAIR_CASES = {
    'both interior': ([0, 0, 0], [1, 0, 0], [0.4, -0.5, 0.3], [0.6, 0.5, 0.2]),
    'end against interior': ([0, 0, 0], [1, 0, 0], [1.3, -0.5, 0.3], [1.2, 0.5, 0.2]),
    'end against end': ([0, 0, 0], [1, 0, 0], [1.3, 0.4, 0.3], [1.8, 0.9, 0.5]),
    'a point': ([0, 0, 0], [1, 0.2, 0], [0.4, 0.5, 0.3], [0.4, 0.5, 0.3]),
}


@pytest.mark.parametrize('case', list(PAIR_CASES))
def test_segment_segment_distance_and_rates(case: str) -> None:
    """ρ against a dense sampling of the first segment (each sample's exact distance to the
    second); ρ̇, ρ̈, ṡ and ṫ against finite differences along parabolas; a segment of zero
    length is the segment–point case.
    """
    ends = [np.array(x, dtype=float) for x in PAIR_CASES[case]]
    result = segment_segment_distance(*ends)
    samples = np.linspace(0.0, 1.0, 200_001)[:, None]
    dense = segment_point_distance(ends[2], ends[3], ends[0] + samples * (ends[1] - ends[0]))
    assert float(result.distance) == pytest.approx(float(dense.distance.min()), abs=1e-9)
    gap = result.closest_first - result.closest_second
    assert np.linalg.norm(gap) == pytest.approx(float(result.distance))
    rng = np.random.default_rng(3)
    velocity, accel = rng.normal(size=(4, 3)) * 0.5, rng.normal(size=(4, 3))
    if case == 'a point':
        velocity[3], accel[3] = velocity[2], accel[2]
        point = segment_point_distance(ends[0], ends[1], ends[2], velocity[[0, 1, 2]],
                                       accel[[0, 1, 2]])
    free = {'both interior': (True, True), 'end against interior': (False, True),
            'end against end': (False, False), 'a point': (True, False)}[case]
    assert ((0 < result.s < 1), (0 < result.t < 1)) == free

    def at(t: float):
        moving = [parabola(ends[i], velocity[i], accel[i], t) for i in range(4)]
        return segment_segment_distance(*(p for p, _ in moving), [v for _, v in moving],
                                        accel)
    eps = 1e-5
    now, before, after = at(0.0), at(-eps), at(eps)
    for value, rate in (('distance', 'rate'), ('rate', 'acceleration'), ('s', 's_rate'),
                        ('t', 't_rate')):
        difference = (getattr(after, value) - getattr(before, value)) / (2 * eps)
        assert difference == pytest.approx(float(getattr(now, rate)), abs=1e-7), (value, case)
    if case == 'a point':
        for name in ('distance', 'rate', 'acceleration', 's'):
            assert float(getattr(now, name)) == pytest.approx(float(getattr(point, name)),
                                                              abs=1e-12)


# --------------------------------------------------------------------------- on the arm


def _obstacles_around(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """Per capsule three points: off its middle, before its start, beyond its end, m."""
    positions = robot.snapshot(q, np.zeros(robot.n)).positions
    names = [p[0] for p in POINTS]
    rng = np.random.default_rng(7)
    points = []
    for _, start, end, radius in CAPSULES:
        a, b = positions[names.index(start)], positions[names.index(end)]
        axis = (b - a) / np.linalg.norm(b - a)
        across = np.cross(axis, rng.normal(size=3))
        across /= np.linalg.norm(across)
        points += [0.5 * (a + b) + 0.3 * across, a - 0.2 * axis + 0.1 * across,
                   b + 0.2 * axis - 0.15 * across]
    return np.array(points)


OBSTACLE_VELOCITY = np.array([0.2, -0.1, 0.3])
OBSTACLE_ACCELERATION = np.array([0.5, 0.2, -0.4])


def _obstacles(points: np.ndarray, t: float, radii=None) -> ObstacleSet:
    """The points moving on one parabola each (all with the same velocity, acceleration)."""
    p, v = parabola(points, OBSTACLE_VELOCITY, OBSTACLE_ACCELERATION, t)
    return ObstacleSet(p, np.broadcast_to(v, p.shape).copy(),
                       np.broadcast_to(OBSTACLE_ACCELERATION, p.shape).copy(), radii)


def _regions(robot, capsules, q, points) -> np.ndarray:
    """s of every row (j·L + l) by the pure function, from the control points' positions."""
    positions = robot.snapshot(q, np.zeros(robot.n)).positions
    names = [p[0] for p in POINTS]
    starts = positions[[names.index(c.start) for c in capsules.capsules]]
    ends = positions[[names.index(c.end) for c in capsules.capsules]]
    return segment_point_distance(starts, ends, points[:, None, :]).s.reshape(-1)


def test_capsule_distance_is_that_of_a_dense_sampling_in_row_order(robot, capsules) -> None:
    """d of row j·L + l = dist(point j, segment l) − r_l − R_j − margin, R_j floored at the
    config's obstacle radius; the rows carry d as their distance and d̈ as escape rows.
    """
    points = _obstacles_around(robot, Q0)
    radii = np.linspace(0.0, 0.2, len(points))   # below and above the floor (0.05)
    snap = robot.snapshot(Q0, np.full(6, 0.1))
    d, d_dot, gain, drift = capsules.distance_rates(snap, _obstacles(points, 0.0, radii))
    count = len(CAPSULES)
    assert d.shape == (len(points) * count,) and gain.shape == (len(points) * count, 6)
    names = [p[0] for p in POINTS]
    for j, point in enumerate(points):
        for i, (_, start, end, radius) in enumerate(CAPSULES):
            a, b = snap.positions[names.index(start)], snap.positions[names.index(end)]
            expected = (dense_distance(a, b, point) - radius - max(radii[j], 0.05)
                        - CONFIG.safety_margin)
            assert d[j * count + i] == pytest.approx(expected, abs=1e-9), (j, i)
    rows = capsules.rows(snap, _obstacles(points, 0.0, radii))
    np.testing.assert_array_equal(rows.distance, d)
    np.testing.assert_array_equal(rows.escape_lg, gain)
    np.testing.assert_array_equal(rows.escape_lf, drift)
    approaching = d_dot <= 0.0
    np.testing.assert_allclose(rows.h, np.where(approaching, d - d_dot ** 2 / (2 * 3.0), d))
    without = capsules.distance_rates(snap, _obstacles(points, 0.0))[0]
    np.testing.assert_allclose(d - without, -np.repeat(np.maximum(radii - 0.05, 0.0), count))


def test_capsule_rates_on_the_arm_match_finite_differences(robot, capsules) -> None:
    """Along a smooth joint trajectory, the points moving too: ḋ = d/dt d and
    d̈ = drift + gain·q̈ = d/dt ḋ for every pair, closest points in the interior and at
    both clipped ends; and ḣ = lf + lg·q̈ = d/dt h.
    """
    points = _obstacles_around(robot, Q0)
    s = _regions(robot, capsules, joint_path(0.0)[0], points)
    assert np.any((s > 0.05) & (s < 0.95)) and np.any(s == 0.0) and np.any(s == 1.0)
    assert_rates_match_finite_differences(capsules, robot, lambda t: _obstacles(points, t))


def test_the_gain_matches_finite_differences_in_qdd(robot, capsules) -> None:
    """d̈ from second differences of d along q(t) = q0 + q̇0 t + ½q̈t² (no analytic rate):
    it is drift + gain·q̈, and its change with each q̈_i is the gain's column i.
    """
    points = _obstacles_around(robot, Q0)
    assert_gain_matches_second_differences(capsules, robot, lambda t: _obstacles(points, t))


def test_a_capsule_from_a_point_to_itself_is_the_sphere_of_the_obstacle_barrier(robot) -> None:
    """Start = end: the same rows as the obstacle barrier's for that control point."""
    sphere = CapsuleBarrier([('elbow', 'elbow', 'elbow', 0.10)], name='sphere')
    sphere = sphere.bind(robot, CONFIG)
    points = _obstacles_around(robot, Q0)
    snap = robot.snapshot(*joint_path(0.3)[:2])
    obstacles = _obstacles(points, 0.0, np.linspace(0.0, 0.2, len(points)))
    got = sphere.rows(snap, obstacles)
    every = ObstacleBarrier.from_config(robot, CONFIG).rows(snap, obstacles)
    elbow = slice(1, None, len(POINTS))   # rows j·k + 1
    for name in ('h', 'lg', 'lf', 'distance', 'escape_lg', 'escape_lf'):
        np.testing.assert_allclose(getattr(got, name), getattr(every, name)[elbow],
                                   rtol=1e-12, atol=1e-12, err_msg=name)


def test_a_point_on_the_axis_is_pushed_across_the_link(robot, capsules) -> None:
    """ρ = 0 in the interior: h < 0, a finite escape row whose direction is across the
    segment, not along it: +z made orthogonal to it, or +x for a link along z (this one).
    """
    snap = robot.snapshot(Q0, np.zeros(6))
    a, b = snap.positions[0], snap.positions[1]
    middle = 0.5 * (a + b)
    rows = capsules.rows(snap, ObstacleSet(middle[None], np.zeros((1, 3)), np.zeros((1, 3))))
    assert np.all(np.isfinite(rows.h)) and np.all(np.isfinite(rows.escape_lg))
    assert rows.h[0] == pytest.approx(-(0.10 + CONFIG.obstacle_radius + CONFIG.safety_margin))
    result = segment_point_distance(a, b, middle)
    axis = (b - a) / np.linalg.norm(b - a)
    assert abs(axis[2]) > 0.9   # the upper arm stands nearly upright
    reference = np.array([1.0, 0.0, 0.0])
    expected = reference - (reference @ axis) * axis
    np.testing.assert_allclose(result.normal, expected / np.linalg.norm(expected), atol=1e-12)
    # The escape row is nᵀ((1 − s)J_a + sJ_b) with that n, s = ½.
    expected = result.normal @ (0.5 * snap.jacobians[0] + 0.5 * snap.jacobians[1])
    np.testing.assert_allclose(rows.escape_lg[0], expected, atol=1e-12)


# --------------------------------------------------------------------------- closed loop


def _approach(robot: RobotModel, barriers, steps: int = 300):
    """Hold q0 (a joint PD nominal) while a point comes at the middle of the upper arm at
    0.3 m/s across it (along the middle's motion for q̇2), stopping on the link's axis.

    Returns the minimum of the upper arm's true surface distance (without the margin, as
    ρ − r − R), of ρ itself, and of the capsules' h (inf without them), and the commands.
    """
    snap = robot.snapshot(Q0, np.zeros(6))
    a, b = snap.positions[0], snap.positions[1]
    middle = 0.5 * (a + b)
    across = snap.jacobians[1][:, 1].copy()   # the elbow's motion for q̇2: ⟂ the link
    across /= np.linalg.norm(across)
    start, speed, travel = middle - 0.45 * across, 0.3, 0.45
    safety = ArmSafetyFilter(robot, CONFIG, Q0, barriers=barriers)
    rho_min, h_min, commands = np.inf, np.inf, []
    for k in range(steps):
        t = k * CONFIG.period_s
        moving = t < travel / speed
        point = start + across * speed * min(t, travel / speed)
        velocity = across * speed if moving else np.zeros(3)
        obstacles = ObstacleSet(point[None], velocity[None], np.zeros((1, 3)))
        command = safety.step_joint(safety.q, safety.v, obstacles,
                                    -25.0 * (safety.q - Q0) - 10.0 * safety.v)
        commands.append(command)
        now = robot.snapshot(safety.q, safety.v).positions
        rho_min = min(rho_min, float(segment_point_distance(now[0], now[1], point).distance))
        if barriers:
            h_min = min(h_min, float(command.cell_barrier['capsules'].min()))
    return rho_min - 0.10 - CONFIG.obstacle_radius, rho_min, h_min, commands


def test_closed_loop_the_capsule_keeps_a_point_off_mid_link(robot) -> None:
    """The end spheres alone let a point through the middle of the upper arm (to its axis:
    closer than the capsule's radius) with their own h ≥ 0; the capsule barrier keeps
    h ≥ 0 (up to the discrete-time dip) and the true capsule distance > 0.
    """
    _, rho, _, commands = _approach(robot, [])
    assert rho < 0.10, rho                                          # inside the capsule
    assert min(float(c.barrier.min()) for c in commands) > 0.0      # the spheres never knew
    clearance, rho, h, commands = _approach(robot, [CapsuleBarrier(CAPSULES)])
    assert h >= -DIP_M, h
    assert clearance > 0.04, clearance   # the 5 cm margin, less the dip
    assert all(np.all(np.isfinite(c.acceleration)) for c in commands)


# --------------------------------------------------------------------------- the API


def test_the_barrier_follows_the_protocol_and_the_filter_binds_it(robot) -> None:
    barrier = CapsuleBarrier([Capsule('upper_arm', 'shoulder', 'elbow', 0.1)] + list(CAPSULES[1:]))
    assert isinstance(barrier, ArmBarrier) and not barrier.bound and barrier.a_max is None
    assert barrier.max_rows(3) == 12
    assert all(isinstance(c, Capsule) for c in barrier.capsules)
    safety = ArmSafetyFilter(robot, CONFIG, Q0, max_obstacles=2, barriers=[barrier])
    assert safety.qp.max_rows == 2 * len(POINTS) + 2 * len(CAPSULES)
    bound = safety.barriers[1]
    assert bound.bound and bound.a_max == CONFIG.a_max
    assert bound.margin_m == CONFIG.safety_margin
    assert bound.obstacle_radius_m == CONFIG.obstacle_radius
    assert not barrier.bound   # bind returns a copy
    safety.configure(replace(CONFIG, a_max=1.5, safety_margin=0.1, obstacle_radius=0.02))
    bound = safety.barriers[1]
    assert (bound.a_max, bound.margin_m, bound.obstacle_radius_m) == (1.5, 0.1, 0.02)
    snap = robot.snapshot(Q0, np.zeros(6))
    empty = bound.rows(snap, ObstacleSet.empty())
    assert empty.count == 0 and empty.lg.shape == (0, 6)
    command = safety.step_joint(Q0, np.zeros(6), ObstacleSet.empty(), np.zeros(6))
    assert command.cell_barrier['capsules'].shape == (0,)


def test_unknown_names_and_bad_capsules_are_refused(robot) -> None:
    with pytest.raises(ConfigError, match=r"unknown control points 'knee' \(capsule 'leg'\)"
                                          r".*the robot has: shoulder, elbow"):
        CapsuleBarrier([('leg', 'shoulder', 'knee', 0.1)]).bind(robot, CONFIG)
    with pytest.raises(ConfigError, match='unknown control points'):
        ArmSafetyFilter(robot, CONFIG, Q0, barriers=[CapsuleBarrier([('x', 'hip', 'elbow', 0.1)])])
    bad = [
        (lambda: CapsuleBarrier([]), 'at least one capsule'),
        (lambda: CapsuleBarrier([('a', 'shoulder', 'elbow', 0.1)] * 2), 'a used twice'),
        (lambda: CapsuleBarrier([('a', 'shoulder', 'elbow')]), 'Capsule or \\(name'),
        (lambda: CapsuleBarrier([('a', 'shoulder', 'elbow', -0.1)]), 'radius_m must be'),
        (lambda: CapsuleBarrier([('a', 'shoulder', 'elbow', 'wide')]), 'not a number'),
        (lambda: CapsuleBarrier([('a', '', 'elbow', 0.1)]), 'start must be'),
        (lambda: CapsuleBarrier([('a', 'shoulder', 'elbow', 0.1)], name=''), 'name'),
        (lambda: CapsuleBarrier(Capsule('a', 'shoulder', 'elbow', 0.1)), 'a sequence'),
    ]
    for build, message in bad:
        with pytest.raises(ConfigError, match=message):
            build()
    with pytest.raises(ConfigError, match="'capsules' is not bound"):
        CapsuleBarrier(CAPSULES).rows(robot.snapshot(Q0, np.zeros(6)), ObstacleSet.empty())
