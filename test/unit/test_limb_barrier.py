"""A person's limbs as capsules between two keypoints: the distance, its rates, the barrier.

The distances against a brute-force sampling of the limb (and of the link capsule); ḋ and
d̈ = drift + gain·q̈ against finite differences along a smooth joint trajectory of the
bundled arm (J, J̇q̇ from Pinocchio) with the keypoints on parabolas, and the gain against
finite differences in q̈; a limb from a point to itself is the point barriers' sphere;
occluded keypoints give inactive rows; and in closed loop, a forearm swept across the
elbow: the keypoints' spheres alone let the limb's middle pass through the arm, the limb
barrier keeps it clear.
"""

from dataclasses import replace

import numpy as np
import pytest

from cbf_safety.core import (ArmBarrier, ArmSafetyFilter, ArmSafetyFilterConfig, BadInputError,
                             CapsuleBarrier, ConfigError, LimbBarrier, ObstacleBarrier,
                             ObstacleSet, RobotModel)
from cbf_safety.core.capsule_barrier import segment_point_distance, segment_segment_distance
from cbf_safety.core.limb_barrier import INACTIVE_DISTANCE_M
from support.capsule_arm import (CAPSULES, POINTS, Q0, assert_gain_matches_second_differences,
                                 assert_rates_match_finite_differences, capsule_arm,
                                 dense_distance, joint_path, parabola)

CONFIG = ArmSafetyFilterConfig()
#: How far h may dip below 0 at Δt = 8 ms, m (see test_cell_barriers.DIP_M).
DIP_M = 2.5e-3
NAMES = [p[0] for p in POINTS]
K, L = len(POINTS), len(CAPSULES)
E = K + L
#: The limbs (point i, point j) of the keypoints of _keypoints; the last, a point.
LIMBS = np.array([[0, 1], [2, 3], [4, 5], [6, 7], [1, 2], [8, 8]])
LIMB_RADII = np.array([0.0, 0.03, 0.05, 0.08, 0.12, 0.06])   # below and above the floor


@pytest.fixture(scope='module')
def robot() -> RobotModel:
    """The bundled arm with control points at its links' ends and the task frame tool0."""
    return capsule_arm()


@pytest.fixture(scope='module')
def limbs(robot) -> LimbBarrier:
    """Spheres and the four capsules against the limbs, bound to the default config."""
    return LimbBarrier(CAPSULES, max_limbs=len(LIMBS)).bind(robot, CONFIG)


def _keypoints(robot: RobotModel) -> np.ndarray:
    """Nine keypoints around the arm at q0: limbs across links' middles and past their ends."""
    p = robot.snapshot(Q0, np.zeros(6)).positions
    rng = np.random.default_rng(11)
    points = []
    for start, end, off in (('shoulder', 'elbow', 0.35), ('elbow', 'wrist', 0.3),
                            ('wrist', 'flange', 0.4), ('side', 'flange', 0.3)):
        a, b = p[NAMES.index(start)], p[NAMES.index(end)]
        axis = (b - a) / np.linalg.norm(b - a)
        across = np.cross(axis, rng.normal(size=3))
        across /= np.linalg.norm(across)
        other = np.cross(axis, across)
        middle = 0.5 * (a + b) + off * across
        points += [middle - 0.3 * other + 0.1 * axis, middle + 0.25 * other - 0.05 * axis]
    points.append(p[NAMES.index('flange')] + [0.2, -0.25, 0.1])
    return np.array(points)


def _motion(count: int) -> tuple[np.ndarray, np.ndarray]:
    """Each keypoint's own velocity (m/s) and acceleration (m/s²)."""
    rng = np.random.default_rng(5)
    return rng.normal(size=(count, 3)) * 0.3, rng.normal(size=(count, 3))


def _obstacles(points: np.ndarray, t: float, radii=LIMB_RADII, limbs=LIMBS) -> ObstacleSet:
    """The keypoints on their parabolas at t, with the limbs LIMBS."""
    velocity, accel = _motion(len(points))
    p, v = parabola(points, velocity, accel, t)
    return ObstacleSet(p, v, accel, segments=limbs, segment_radii=radii)


def _brute_force(a, b, p, q, samples: int = 1001) -> float:
    """min over a grid of (s, t) of ‖(a + s(b − a)) − (p + t(q − p))‖."""
    grid = np.linspace(0.0, 1.0, samples)[:, None]
    first, second = a + grid * (b - a), p + grid * (q - p)
    best = np.inf
    for point in first:
        best = min(best, float(np.sqrt(((second - point) ** 2).sum(axis=1)).min()))
    return best


# --------------------------------------------------------------------------- the distance


def test_the_distance_is_that_of_a_brute_force_sampling_in_row_order(robot, limbs) -> None:
    """d of row m·E + e = dist(element e, limb m) − r_e − R_m − margin, R_m floored at the
    config's obstacle radius: the spheres against 200001 points of the limb, the capsules
    against a 1001 × 1001 grid of both segments. The rows carry d and d̈ as escape rows.
    """
    points = _keypoints(robot)
    snap = robot.snapshot(Q0, np.full(6, 0.1))
    obstacles = _obstacles(points, 0.0)
    d, d_dot, gain, drift = limbs.distance_rates(snap, obstacles)
    assert d.shape == (len(LIMBS) * E,) and gain.shape == (len(LIMBS) * E, 6)
    p = snap.positions
    for m, (i, j) in enumerate(LIMBS):
        floor = max(LIMB_RADII[m], CONFIG.obstacle_radius) + CONFIG.safety_margin
        for e, (_, _, _, radius) in enumerate(POINTS):
            expected = dense_distance(points[i], points[j], p[e]) - radius - floor
            assert d[m * E + e] == pytest.approx(expected, abs=1e-9), (m, e)
        for c, (_, start, end, radius) in enumerate(CAPSULES):
            a, b = p[NAMES.index(start)], p[NAMES.index(end)]
            expected = _brute_force(a, b, points[i], points[j]) - radius - floor
            assert d[m * E + K + c] == pytest.approx(expected, abs=1e-5), (m, c)
    rows = limbs.rows(snap, obstacles)
    np.testing.assert_array_equal(rows.distance, d)
    np.testing.assert_array_equal(rows.escape_lg, gain)
    np.testing.assert_array_equal(rows.escape_lf, drift)
    np.testing.assert_allclose(rows.h, np.where(d_dot <= 0.0, d - d_dot ** 2 / (2 * 3.0), d))
    without = limbs.distance_rates(snap, _obstacles(points, 0.0, radii=None))[0]
    np.testing.assert_allclose(
        d - without, -np.repeat(np.maximum(LIMB_RADII - CONFIG.obstacle_radius, 0.0), E))


def _regions(robot, points) -> tuple[np.ndarray, np.ndarray]:
    """t of every sphere pair (M, k); (s, t) of every capsule pair (2, M, L)."""
    p = robot.snapshot(Q0, np.zeros(6)).positions
    starts = p[[NAMES.index(c[1]) for c in CAPSULES]]
    ends = p[[NAMES.index(c[2]) for c in CAPSULES]]
    k_i, k_j = points[LIMBS[:, 0]][:, None], points[LIMBS[:, 1]][:, None]
    spheres = segment_point_distance(k_i, k_j, p).s
    pair = segment_segment_distance(starts, ends, k_i, k_j)
    return spheres, np.array([pair.s, pair.t])


# --------------------------------------------------------------------------- the rates


def test_the_rates_on_the_arm_match_finite_differences(robot, limbs) -> None:
    """Along a smooth joint trajectory, the keypoints on parabolas: ḋ = d/dt d and
    d̈ = drift + gain·q̈ = d/dt ḋ for every pair, the closest points in the limb's interior
    and at its ends, for the capsules with both, one and no parameter free; ḣ = d/dt h.
    """
    points = _keypoints(robot)
    spheres, (s, t) = _regions(robot, points)
    real = LIMBS[:, 0] != LIMBS[:, 1]
    assert np.any((spheres > 0.05) & (spheres < 0.95)) and np.any(spheres[real] == 0.0)
    free = ((s > 0) & (s < 1)).astype(int) + ((t > 0) & (t < 1))
    assert set(free[real].ravel()) == {0, 1, 2}, free
    assert_rates_match_finite_differences(limbs, robot, lambda t: _obstacles(points, t))


def test_the_gain_matches_finite_differences_in_qdd(robot, limbs) -> None:
    """d̈ from second differences of d along q(t) = q0 + q̇0 t + ½q̈t² (no analytic rate):
    it is drift + gain·q̈, and its change with each q̈_i is the gain's column i.
    """
    points = _keypoints(robot)
    assert_gain_matches_second_differences(limbs, robot, lambda t: _obstacles(points, t))


def test_a_limb_from_a_point_to_itself_is_the_point_barriers_sphere(robot, limbs) -> None:
    """Limb (j, j) with radius R: the obstacle barrier's rows for point j with radius R
    (spheres), the capsule barrier's (capsules).
    """
    points = _keypoints(robot)
    snap = robot.snapshot(*joint_path(0.3)[:2])
    j = 3
    radius = np.array([0.09])
    got = limbs.rows(snap, _obstacles(points, 0.0, radius, np.array([[j, j]])))
    point = _obstacles(points, 0.0)
    point = ObstacleSet(point.positions[j:j + 1], point.velocities[j:j + 1],
                        point.accelerations[j:j + 1], radius)
    spheres = ObstacleBarrier.from_config(robot, CONFIG).rows(snap, point)
    capsules = CapsuleBarrier(CAPSULES).bind(robot, CONFIG).rows(snap, point)
    for name in ('h', 'lg', 'lf', 'distance', 'escape_lg', 'escape_lf'):
        expected = np.concatenate([getattr(spheres, name), getattr(capsules, name)])
        np.testing.assert_allclose(getattr(got, name), expected, rtol=1e-12, atol=1e-12,
                                   err_msg=name)


# --------------------------------------------------------------------------- occlusion


@pytest.mark.parametrize('what', ['position', 'velocity', 'acceleration', 'radius'])
def test_an_occluded_keypoint_makes_its_limbs_rows_inactive(robot, limbs, what: str) -> None:
    """A NaN (or inf) at a keypoint: every limb ending there gets inactive rows (h = d =
    1 km, lg = lf = 0, escape rows 0), without a floating-point error; the other limbs'
    rows are those computed without the occluded limbs, bit for bit.
    """
    points = _keypoints(robot)
    snap = robot.snapshot(*joint_path(0.1)[:2])
    clean = _obstacles(points, 0.0)
    arrays = {'position': clean.positions.copy(), 'velocity': clean.velocities.copy(),
              'acceleration': clean.accelerations.copy()}
    radii = LIMB_RADII.copy()
    if what == 'radius':
        radii[[1, 4]] = np.nan
    else:
        arrays[what][2] = np.nan   # point 2 ends limbs 1 and 4
        arrays[what][7, 1] = np.inf   # point 7 ends limb 3
    occluded = ObstacleSet(arrays['position'], arrays['velocity'], arrays['acceleration'],
                           segments=LIMBS, segment_radii=radii)
    with np.errstate(all='raise'):
        rows = limbs.rows(snap, occluded)
    hidden = [1, 4] if what == 'radius' else [1, 3, 4]
    visible = [m for m in range(len(LIMBS)) if m not in hidden]
    inactive = np.zeros((len(LIMBS), E), dtype=bool)
    inactive[hidden] = True
    inactive = inactive.reshape(-1)
    np.testing.assert_array_equal(rows.h[inactive], INACTIVE_DISTANCE_M)
    np.testing.assert_array_equal(rows.distance[inactive], INACTIVE_DISTANCE_M)
    for name in ('lg', 'lf', 'escape_lg', 'escape_lf'):
        assert not np.any(getattr(rows, name)[inactive]), name
    reference = limbs.rows(snap, replace(clean, segments=LIMBS[visible],
                                         segment_radii=LIMB_RADII[visible]))
    for name in ('h', 'lg', 'lf', 'distance', 'escape_lg', 'escape_lf'):
        np.testing.assert_array_equal(getattr(rows, name)[~inactive], getattr(reference, name),
                                      err_msg=name)
    everything = np.full_like(clean.positions, np.nan)
    with np.errstate(all='raise'):
        blind = limbs.rows(snap, replace(clean, positions=everything))
    np.testing.assert_array_equal(blind.h, INACTIVE_DISTANCE_M)
    assert blind.count == len(LIMBS) * E


# --------------------------------------------------------------------------- closed loop


def _sweep(robot: RobotModel, barriers, steps: int = 300, half_length: float = 0.35):
    """Hold q0 (a joint PD nominal) while a forearm, keypoints ``half_length`` either side
    of its middle, comes at the elbow at 0.3 m/s across it (along the elbow's motion for
    q̇2), its middle stopping on the elbow's centre: the keypoints pass either side of it.

    Returns the minimum of the true surface distance of any control-point sphere to the
    limb (without the margin: ρ − r − R), of the limb barrier's h (inf without it) and of
    the point barriers' h, and the commands.
    """
    snap = robot.snapshot(Q0, np.zeros(6))
    elbow = snap.positions[NAMES.index('elbow')]
    across = snap.jacobians[NAMES.index('elbow')][:, 1].copy()
    across /= np.linalg.norm(across)
    along = np.cross(across, elbow - snap.positions[NAMES.index('shoulder')])
    along /= np.linalg.norm(along)
    start, speed, travel = elbow - 0.5 * across, 0.3, 0.5
    radii = np.array([p[3] for p in POINTS])
    safety = ArmSafetyFilter(robot, CONFIG, Q0, max_obstacles=2, barriers=barriers)
    clearance, h_min, point_h, commands = np.inf, np.inf, np.inf, []
    for k in range(steps):
        t = k * CONFIG.period_s
        moving = t < travel / speed
        middle = start + across * speed * min(t, travel / speed)
        keypoints = middle + np.outer([-half_length, half_length], along)
        velocity = np.tile(across * speed if moving else np.zeros(3), (2, 1))
        obstacles = ObstacleSet(keypoints, velocity, np.zeros((2, 3)),
                                segments=np.array([[0, 1]]))
        command = safety.step_joint(safety.q, safety.v, obstacles,
                                    -25.0 * (safety.q - Q0) - 10.0 * safety.v)
        commands.append(command)
        now = robot.snapshot(safety.q, safety.v).positions
        rho = segment_point_distance(keypoints[0], keypoints[1], now).distance
        clearance = min(clearance, float((rho - radii).min()) - CONFIG.obstacle_radius)
        point_h = min(point_h, float(command.barrier.min()))
        if barriers:
            h_min = min(h_min, float(command.cell_barrier['limbs'].min()))
    return clearance, h_min, point_h, commands


def test_closed_loop_the_limb_between_two_keypoints_is_covered(robot) -> None:
    """The keypoints' spheres alone let the forearm's middle sweep through the elbow (the
    limb reaches the elbow's centre) with their own h ≥ 0; the limb barrier keeps h ≥ 0
    (up to the discrete-time dip) and every sphere's true distance to the limb > 0, alone
    and with the link capsules.
    """
    clearance, _, point_h, _ = _sweep(robot, [])
    assert clearance < -0.1, clearance          # through the elbow sphere
    assert point_h > 0.1, point_h               # the point rows never knew
    for barrier in (LimbBarrier(), LimbBarrier(CAPSULES, max_limbs=1)):
        clearance, h, _, commands = _sweep(robot, [barrier])
        assert h >= -DIP_M, h
        assert clearance > 0.04, clearance      # the 5 cm margin, less the dip
        assert all(np.all(np.isfinite(c.acceleration)) for c in commands)


# --------------------------------------------------------------------------- the API


def test_the_barrier_follows_the_protocol_and_the_filter_binds_it(robot) -> None:
    barrier = LimbBarrier(CAPSULES, max_limbs=3)
    assert isinstance(barrier, ArmBarrier) and barrier.name == 'limbs'
    assert not barrier.bound and barrier.a_max is None and barrier.element_count is None
    with pytest.raises(ConfigError, match="'limbs' is not bound"):
        barrier.max_rows(2)
    safety = ArmSafetyFilter(robot, CONFIG, Q0, max_obstacles=2, barriers=[barrier])
    assert safety.qp.max_rows == 2 * K + 3 * E   # E·max_limbs, not E·N
    bound = safety.barriers[1]
    assert bound.bound and bound.element_count == E and not barrier.bound
    assert (bound.max_rows(2), bound.max_rows(50), bound.max_rows(0)) == (3 * E, 3 * E, 0)
    assert (bound.a_max, bound.margin_m, bound.obstacle_radius_m) == (3.0, 0.05, 0.05)
    safety.configure(replace(CONFIG, a_max=1.5, safety_margin=0.1, obstacle_radius=0.02))
    bound = safety.barriers[1]
    assert (bound.a_max, bound.margin_m, bound.obstacle_radius_m) == (1.5, 0.1, 0.02)
    assert LimbBarrier().bind(robot, CONFIG).element_count == K
    snap = robot.snapshot(Q0, np.zeros(6))
    points = _keypoints(robot)
    for obstacles in (ObstacleSet.empty(), _obstacles(points, 0.0, None, None),
                      _obstacles(points, 0.0, None, np.zeros((0, 2), dtype=int))):
        empty = bound.rows(snap, obstacles)
        assert empty.count == 0 and empty.lg.shape == (0, 6)
        command = safety.step_joint(Q0, np.zeros(6), obstacles, np.zeros(6))
        assert command.cell_barrier['limbs'].shape == (0,)
    assert ObstacleSet.empty().segment_count == 0
    assert _obstacles(points, 0.0).segment_count == len(LIMBS)
    # More limbs than max_limbs: all their rows (the QP grows, once).
    command = safety.step_joint(Q0, np.zeros(6), _obstacles(points, 0.0), np.zeros(6))
    assert command.cell_barrier['limbs'].shape == (len(LIMBS) * E,)


def test_bad_arguments_and_bad_limbs_are_refused(robot) -> None:
    with pytest.raises(ConfigError, match=r"limb barrier 'limbs' names unknown control "
                                          r"points 'knee' \(capsule 'leg'\)"):
        LimbBarrier([('leg', 'shoulder', 'knee', 0.1)]).bind(robot, CONFIG)
    bad = [
        (lambda: LimbBarrier(max_limbs=0), 'max_limbs must be >= 1'),
        (lambda: LimbBarrier(max_limbs=2.5), 'max_limbs must be an integer'),
        (lambda: LimbBarrier(max_limbs=True), 'max_limbs must be an integer'),
        (lambda: LimbBarrier(name=''), 'name'),
        (lambda: LimbBarrier([('a', 'shoulder', 'elbow', -0.1)]), 'radius_m must be'),
        (lambda: LimbBarrier([('a', 'shoulder', 'elbow', 0.1)] * 2), 'a used twice'),
        (lambda: LimbBarrier(('a', 'shoulder', 'elbow', 0.1)), 'Capsule or \\(name'),
    ]
    for build, message in bad:
        with pytest.raises(ConfigError, match=message):
            build()
    snap = robot.snapshot(Q0, np.zeros(6))
    with pytest.raises(ConfigError, match="'limbs' is not bound"):
        LimbBarrier().rows(snap, ObstacleSet.empty())
    bound = LimbBarrier().bind(robot, CONFIG)
    points = _keypoints(robot)
    for limbs, radii, message in (
            (np.array([[0, 9]]), None, 'index points 0 to 8, got 0 to 9'),
            (np.array([[-1, 2]]), None, 'got -1 to 2'),
            (np.array([[0.0, 1.0]]), None, r'integer point indices, got float64 \(1, 2\)'),
            (np.array([0, 1, 2]), None, r'\(M, 2\)'),
            (np.array([[0, 1]]), np.array([0.1, 0.2]), r'one per limb, got \(2,\)')):
        with pytest.raises(BadInputError, match=message):
            bound.rows(snap, _obstacles(points, 0.0, radii, limbs))
