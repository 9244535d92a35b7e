"""The cell's barriers (a table, a wall, a keep-out box) and the ArmBarrier protocol.

Eq. (17) on d = n·(p − p0) − r (plane) and d = dist(p, box) − r (box), with the filter's
a_max: the derivatives ḋ and d̈ = escape_lf + escape_lg·q̈ against finite differences, the
values against the geometry, and what a user cares about: in closed loop, a nominal that
pushes the flange into the table or through the box leaves every control point outside.
"""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from cbf_safety.core import (ArmBarrier, ArmSafetyFilter, ArmSafetyFilterConfig, BarrierRows,
                             BoxBarrier, ConfigError, FLANGE_DOWN, FilterStatus,
                             KinematicsSnapshot, ObstacleBarrier, ObstacleSet, PlaneBarrier,
                             RobotModel, distance_velocity_rows)
from support.arm import POINTS, five_point_arm, line_start_pose

CONFIG = ArmSafetyFilterConfig()
DT = CONFIG.period_s
FLANGE = 4  # index of the flange control point


@pytest.fixture(scope='module')
def robot() -> RobotModel:
    """The bundled arm with five control points and the task frame tool0."""
    return five_point_arm()


@pytest.fixture(scope='module')
def q0(robot: RobotModel) -> np.ndarray:
    """Flange at (0.8, −0.4, 0.5), pointing down."""
    return line_start_pose(robot)


def _point_snapshot(p, v) -> KinematicsSnapshot:
    """One control point whose joints are its x, y, z (J = I, J̇q̇ = 0)."""
    p, v = np.asarray(p, dtype=float), np.asarray(v, dtype=float)
    return KinematicsSnapshot(p.copy(), v.copy(), p[None].copy(), np.eye(3)[None].copy(),
                              np.zeros((1, 3)))


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


BOX = dict(center=[0.1, -0.2, 0.3], half_sizes=[0.2, 0.3, 0.4])
# Box-frame positions (m) in each region: beyond one face, two (an edge), three, none.
REGIONS = {'face': [0.5, 0.05, 0.1], 'edge': [0.45, -0.5, 0.1], 'corner': [0.5, 0.5, 0.7],
           'inside': [0.05, 0.1, -0.2]}


def _shapes() -> dict:
    kw = dict(radius_m=[0.05], a_max=2.0)
    return {'plane': PlaneBarrier([0.0, 0.0, 0.1], [0.3, 0.2, 1.0], **kw),
            'box': BoxBarrier(**BOX, **kw),
            'rotated box': BoxBarrier(**BOX, rotation=_rotation(1), **kw)}


def _world(barrier, local) -> np.ndarray:
    if isinstance(barrier, PlaneBarrier):
        return np.asarray(local, dtype=float)
    rotation = np.eye(3) if barrier.rotation is None else barrier.rotation
    return barrier.center + rotation @ np.asarray(local, dtype=float)


def _check_rates(rates, eps: float, qdd: np.ndarray, atol: float) -> None:
    """ḋ and d̈ at t = 0 against central differences of d and ḋ."""
    d, d_dot, gain, drift = rates(0.0)
    before, after = rates(-eps), rates(eps)
    np.testing.assert_allclose((after[0] - before[0]) / (2 * eps), d_dot, rtol=0, atol=atol)
    np.testing.assert_allclose((after[1] - before[1]) / (2 * eps), drift + gain @ qdd,
                               rtol=0, atol=atol)


@pytest.mark.parametrize('shape', ['plane', 'box', 'rotated box'])
@pytest.mark.parametrize('region', list(REGIONS))
def test_distance_rates_match_finite_differences(shape: str, region: str) -> None:
    """A point on a parabola p(t) = p0 + v0 t + ½at² (J = I): ḋ = d/dt d, d̈ = d/dt ḋ."""
    barrier = _shapes()[shape]
    p0 = _world(barrier, REGIONS[region])
    v0, acc = np.array([0.3, -0.4, 0.2]), np.array([0.5, 1.0, -0.7])

    def rates(t: float):
        return barrier.distance_rates(_point_snapshot(p0 + v0 * t + 0.5 * acc * t * t,
                                                      v0 + acc * t))
    _check_rates(rates, 1e-5, acc, 1e-8)
    # The rows are eq. (17) on these: ḣ = lf + lg·q̈ against the difference of h.
    eps = 1e-6
    h = [barrier.rows(_point_snapshot(p0 + v0 * t + 0.5 * acc * t * t, v0 + acc * t)).h
         for t in (-eps, eps)]
    rows = barrier.rows(_point_snapshot(p0, v0))
    np.testing.assert_allclose((h[1] - h[0]) / (2 * eps), rows.hdot(acc), rtol=0, atol=1e-6)


def test_box_distance_is_the_distance_to_the_closest_point_and_curves_at_edges() -> None:
    """d + r = ‖x − clip(x, −e, e)‖ outside, −(depth to the nearest face) inside; the
    curvature term of d̈ is 0 at a face, ‖ṗ⊥‖²/ρ at an edge, (‖ṗ‖² − ḋ²)/ρ at a corner.
    """
    for rotation in (None, _rotation(2)):
        box = BoxBarrier(**BOX, rotation=rotation, radius_m=[0.05], a_max=2.0)
        rot = np.eye(3) if rotation is None else rotation
        e = np.array(BOX['half_sizes'])
        v_local = np.array([0.3, -0.4, 0.2])
        for region, local in REGIONS.items():
            local = np.array(local)
            p = _world(box, local)
            d, d_dot, gain, drift = box.distance_rates(_point_snapshot(p, rot @ v_local))
            offset = local - np.clip(local, -e, e)
            rho = np.linalg.norm(offset)
            if region == 'inside':
                assert d[0] == pytest.approx(-np.min(e - np.abs(local)) - 0.05, abs=1e-12)
                assert drift[0] == 0.0
                continue
            assert d[0] == pytest.approx(rho - 0.05, abs=1e-12)
            normal = offset / rho
            assert d_dot[0] == pytest.approx(normal @ v_local, abs=1e-12)
            np.testing.assert_allclose(gain[0], rot @ normal, atol=1e-12)
            beyond = np.abs(local) > e
            across = v_local[beyond]
            expected = (across @ across - (normal @ v_local) ** 2) / rho
            assert drift[0] == pytest.approx(expected, abs=1e-12)
            assert (expected == pytest.approx(0.0, abs=1e-12)) == (region == 'face')


def test_inside_the_box_escapes_through_the_nearest_face() -> None:
    """A point inside: h < 0, and the escape row's direction is the nearest face's normal."""
    box = BoxBarrier(**BOX, radius_m=[0.05], a_max=2.0)
    centre = np.array(BOX['center'])
    for axis, sign in ((0, 1.0), (1, -1.0), (2, 1.0)):
        local = np.zeros(3)
        local[axis] = sign * (np.array(BOX['half_sizes'])[axis] - 0.02)  # 2 cm from a face
        rows = box.rows(_point_snapshot(centre + local, np.zeros(3)))
        assert rows.h[0] == pytest.approx(-0.07)
        expected = np.zeros(3)
        expected[axis] = sign
        np.testing.assert_allclose(rows.escape_lg[0], expected)


def _robot_rates(robot, barrier, q0):
    """d, ḋ, ∂d̈/∂q̈ and d̈(q̈ = 0) along q(t) = q0 + A sin(ωt + φ), and q̈(0)."""
    rng = np.random.default_rng(4)
    amp, omega, phase = rng.uniform(0.1, 0.3, 6), rng.uniform(1.0, 3.0, 6), rng.uniform(0, 6, 6)

    def rates(t: float):
        q = q0 + amp * np.sin(omega * t + phase)
        v = amp * omega * np.cos(omega * t + phase)
        return barrier.distance_rates(robot.snapshot(q, v))
    return rates, -amp * omega ** 2 * np.sin(phase)


@pytest.mark.parametrize('shape', ['table', 'wall', 'box', 'rotated box'])
def test_distance_rates_on_the_arm_match_finite_differences(robot, q0, shape: str) -> None:
    """Every control point of the arm (J, J̇q̇ from Pinocchio, eq. (16)): ḋ and d̈ exact."""
    barriers = {
        'table': PlaneBarrier([0.0, 0.0, 0.3], [0.0, 0.0, 1.0], name='table'),
        'wall': PlaneBarrier([0.0, 0.3, 0.0], [0.1, -1.0, 0.0], name='wall'),
        'box': BoxBarrier([0.6, 0.1, 0.4], [0.1, 0.15, 0.2]),
        'rotated box': BoxBarrier([0.6, 0.1, 0.4], [0.1, 0.15, 0.2], rotation=_rotation(3)),
    }
    barrier = barriers[shape].bind(robot, CONFIG)
    assert barrier.a_max == CONFIG.a_max and barrier.margin_m == CONFIG.safety_margin
    np.testing.assert_array_equal(barrier.radius_m, [r for _, r in POINTS])
    rates, qdd = _robot_rates(robot, barrier, q0)
    _check_rates(rates, 1e-5, qdd, 1e-7)


def test_bad_shapes_raise_config_errors_naming_the_value() -> None:
    bad = [
        (lambda: PlaneBarrier([0, 0, 0], [0, 0, 0]), 'normal must not be zero'),
        (lambda: PlaneBarrier([0, 0, np.nan], [0, 0, 1]), 'point must be 3 finite'),
        (lambda: PlaneBarrier([0, 0, 0], [0, 1]), 'normal must be 3 finite'),
        (lambda: PlaneBarrier([0, 0, 0], [0, 0, 1], name=''), 'name'),
        (lambda: PlaneBarrier([0, 0, 0], [0, 0, 1], margin_m=-0.1), 'margin_m'),
        (lambda: PlaneBarrier([0, 0, 0], [0, 0, 1], a_max=0.0), 'a_max'),
        (lambda: PlaneBarrier([0, 0, 0], [0, 0, 1], radius_m=0.1), 'one finite radius'),
        (lambda: BoxBarrier([0, 0, 0], [0.1, 0.0, 0.1]), 'half_sizes must be > 0'),
        (lambda: BoxBarrier([0, 0, 0], [0.1, np.inf, 0.1]), 'half_sizes must be 3 finite'),
        (lambda: BoxBarrier([0, 0], [0.1, 0.1, 0.1]), 'center'),
        (lambda: BoxBarrier([0, 0, 0], [0.1] * 3, rotation=2 * np.eye(3)), 'rotation matrix'),
        (lambda: BoxBarrier([0, 0, 0], [0.1] * 3, rotation=-np.eye(3)), 'det \\+1'),
        (lambda: BoxBarrier([0, 0, 0], [0.1] * 3, rotation=np.eye(2)), '3x3'),
    ]
    for build, message in bad:
        with pytest.raises(ConfigError, match=message):
            build()
    plane = PlaneBarrier([0, 0, 0.2], [0, 0, 2.0], name='table')
    np.testing.assert_allclose(plane.normal, [0, 0, 1])  # normalised
    with pytest.raises(ConfigError, match="'table' needs radius_m and a_max"):
        plane.rows(_point_snapshot([0, 0, 1], np.zeros(3)))


def test_the_shapes_follow_the_protocol_and_distance_velocity_rows_is_eq_17() -> None:
    for barrier in list(_shapes().values()) + [ObstacleBarrier(3.0, [0.1, 0.2])]:
        assert isinstance(barrier, ArmBarrier)
    d, d_dot = np.array([0.3, 0.3, -0.1]), np.array([-0.6, 0.6, 0.0])
    gain, drift = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), np.array([0.2, -0.1, 0.5])
    rows = distance_velocity_rows(d, d_dot, gain, drift, 2.0)
    np.testing.assert_allclose(rows.h, [0.3 - 0.36 / 4.0, 0.3, -0.1])
    np.testing.assert_allclose(rows.lf, [-0.6 + 0.3 * 0.2, 0.6, 0.0])
    np.testing.assert_allclose(rows.lg, [[0.3, 0.0], [0.0, 0.0], [0.0, 0.0]])
    assert rows.escape_lg is gain and rows.escape_lf is drift


# --------------------------------------------------------------------------- closed loop


def _nominal(robot: RobotModel, q, v, target) -> np.ndarray:
    """A Cartesian PD law pulling the flange to ``target``, pointing down (6-D u_des)."""
    snap = robot.snapshot(q, v)
    twist = snap.task_jacobian @ v
    linear = 25.0 * (target - snap.task_position) - 10.0 * twist[:3]
    angular = 25.0 * pin.log3(FLANGE_DOWN @ snap.task_rotation.T) - 10.0 * twist[3:]
    return np.concatenate([linear, angular])


def _closed_loop(robot, q0, barriers, target, steps: int, v0=None, config=CONFIG):
    """Step the filter on its own command chain; return the d (with margin) of every point
    against every shape in ``barriers`` (bound), per cycle, and the commands.
    """
    safety = ArmSafetyFilter(robot, config, q0, barriers=barriers)
    safety.reset(q0, v0)
    probes = [b.bind(robot, config) for b in barriers if hasattr(b, 'distance_rates')]
    distances, commands = [], []
    for _ in range(steps):
        command = safety.step(safety.q, safety.v, ObstacleSet.empty(),
                              _nominal(robot, safety.q, safety.v, target))
        snap = robot.snapshot(safety.q, safety.v)
        distances.append([probe.distance_rates(snap)[0] for probe in probes])
        commands.append(command)
    return np.array(distances), commands, safety


def _unfiltered_distances(robot, q0, barriers, target, steps):
    """The same nominal without the cell barriers: the distances it would reach."""
    safety = ArmSafetyFilter(robot, CONFIG, q0)
    probes = [b.bind(robot, CONFIG) for b in barriers]
    distances = []
    for _ in range(steps):
        safety.step(safety.q, safety.v, ObstacleSet.empty(),
                    _nominal(robot, safety.q, safety.v, target))
        snap = robot.snapshot(safety.q, safety.v)
        distances.append([probe.distance_rates(snap)[0] for probe in probes])
    return np.array(distances)


#: How far h may dip below 0 at Δt = 8 ms, m: pressed at rest against a shape, eq. (17)'s
#: row has no grip at ḋ = 0 (barriers.DistanceVelocityBarrier), so the nominal gets one
#: period of push before the row (and the relaxed QP's escape row) takes it back. A
#: discretisation effect: it shrinks with Δt (measured: 1.2 mm at 8 ms, 0.24 mm at 2 ms,
#: 0.05 mm at 0.5 ms), well inside the 50 mm margin.
DIP_M = 2.5e-3


def test_closed_loop_the_table_stops_the_flange_pushed_into_it(robot, q0) -> None:
    """The nominal pulls the flange 0.4 m down through a table top 0.3 m below it: without
    the barrier the flange (and the wrist) cross it; with it every control point stays
    above, h ≥ 0 up to the discrete-time dip (DIP_M), which shrinks with Δt.
    """
    table = PlaneBarrier([0.0, 0.0, 0.2], [0.0, 0.0, 1.0], name='table')
    target = np.array([0.8, -0.4, 0.1])
    free = _unfiltered_distances(robot, q0, [table], target, 250)
    assert free[:, 0, FLANGE].min() < -0.2  # the flange would go 0.1 m into the table
    distances, commands, _ = _closed_loop(robot, q0, [table], target, 250)
    h = np.array([c.cell_barrier['table'] for c in commands])
    assert h.min() >= -DIP_M, h.min()
    assert distances.min() >= -DIP_M
    # Without the margin every point stays clear of the table top.
    assert distances.min() + CONFIG.safety_margin > 0.04
    # It is the table that stops the flange: it rests at the margin, not at the target.
    assert distances[-1, 0, FLANGE] == pytest.approx(0.0, abs=DIP_M)
    assert np.all(np.isinf(commands[-1].barrier))  # no obstacle: the person's h stays +inf
    # The dip is the discretisation's: at Δt = 2 ms it is less than a third.
    fine = replace(CONFIG, period_s=0.002)
    _, commands, _ = _closed_loop(robot, q0, [table], target, 1000, config=fine)
    h_fine = np.array([c.cell_barrier['table'] for c in commands])
    assert h_fine.min() > min(h.min(), 0.0) / 3.0


def test_closed_loop_the_box_keeps_the_arm_out(robot, q0) -> None:
    """The nominal pulls the flange along +y through a keep-out box: without the barrier it
    passes through; with it no control point enters the box's clearance (h ≥ 0 up to the
    discrete-time dip). Square to the path the box blocks the flange; rotated 30° about z
    the flange slides along its slanted face and around it, still outside.
    """
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    target = np.array([0.8, 0.4, 0.5])
    for rotation, blocked in ((None, True),
                              (np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), False)):
        box = BoxBarrier([0.8, 0.0, 0.35], [0.1, 0.05, 0.2], rotation=rotation)
        free = _unfiltered_distances(robot, q0, [box], target, 250)
        assert free[:, 0, FLANGE].min() < -0.15
        distances, commands, _ = _closed_loop(robot, q0, [box], target, 250)
        h = np.array([cmd.cell_barrier['box'] for cmd in commands])
        assert h.min() >= -DIP_M, h.min()
        assert distances.min() + CONFIG.safety_margin > 0.04
        flange_y = robot.snapshot(commands[-1].q, commands[-1].v).task_position[1]
        assert (flange_y < 0.0) == blocked, flange_y


def test_a_violated_table_row_relaxes_and_escapes_up(robot, q0) -> None:
    """Starting with the flange 2 cm inside the table's margin and the nominal pushing down:
    RELAXED, the flange accelerates up (the escape row), and the barrier recovers to h ≥ 0
    (up to the discrete-time dip, the nominal still pushing).
    """
    flange_z = robot.snapshot(q0, np.zeros(6)).positions[FLANGE, 2]
    clearance = POINTS[FLANGE][1] + CONFIG.safety_margin
    table = PlaneBarrier([0.0, 0.0, flange_z - clearance + 0.02], [0.0, 0.0, 1.0],
                         name='table')
    safety = ArmSafetyFilter(robot, CONFIG, q0, barriers=[table])
    target = np.array([0.8, -0.4, 0.0])
    command = safety.step(q0, np.zeros(6), ObstacleSet.empty(),
                          _nominal(robot, q0, np.zeros(6), target))
    assert command.cell_barrier['table'][FLANGE] == pytest.approx(-0.02)
    assert command.result.status is FilterStatus.RELAXED
    snap = robot.snapshot(q0, np.zeros(6))
    p_ddot = snap.jacobians[FLANGE] @ command.acceleration + snap.jdot_qdot[FLANGE]
    assert p_ddot[2] > 0.5
    for _ in range(100):
        command = safety.step(safety.q, safety.v, ObstacleSet.empty(),
                              _nominal(robot, safety.q, safety.v, target))
    assert command.cell_barrier['table'].min() >= -DIP_M


# --------------------------------------------------------------------------- the filter's API


def test_the_filter_stacks_obstacle_and_cell_rows(robot, q0, monkeypatch) -> None:
    """The QP gets the obstacle rows, then each extra barrier's k rows, in order; the
    person's barrier and distance are unchanged by the extra rows; cell_barrier has each h.
    """
    table = PlaneBarrier([0.0, 0.0, 0.2], [0.0, 0.0, 1.0], name='table')
    box = BoxBarrier([0.8, 0.0, 0.35], [0.1, 0.05, 0.2])
    obstacle = ObstacleSet(np.array([[1.1, -0.4, 0.6]]), np.zeros((1, 3)), np.zeros((1, 3)))
    v = np.full(6, 0.05)
    plain = ArmSafetyFilter(robot, CONFIG, q0)
    cell = ArmSafetyFilter(robot, CONFIG, q0, max_obstacles=1, barriers=(table, box))
    assert [b.name for b in cell.barriers] == ['obstacles', 'table', 'box']
    assert cell.qp.max_rows == 3 * len(POINTS)
    seen = []
    solve = cell.qp.solve

    def spy(hessian, gradient, a, b, *args, **kwargs):
        seen.append((np.array(a), np.array(b)))
        return solve(hessian, gradient, a, b, *args, **kwargs)
    monkeypatch.setattr(cell.qp, 'solve', spy)
    for safety in (plain, cell):
        safety.reset(q0, v)
    u_des = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    expected = plain.step(q0, v, obstacle, u_des)
    got = cell.step(q0, v, obstacle, u_des)
    np.testing.assert_array_equal(got.barrier, expected.barrier)
    np.testing.assert_array_equal(got.distance, expected.distance)
    assert expected.cell_barrier == {}
    a, b = seen[0]
    k = len(POINTS)
    assert a.shape == (3 * k, 6)
    snap = robot.snapshot(q0, v)
    for i, barrier in enumerate(cell.barriers):
        rows = barrier.rows(snap, obstacle)
        np.testing.assert_allclose(a[i * k:(i + 1) * k], rows.lg, atol=1e-15)
        np.testing.assert_allclose(b[i * k:(i + 1) * k], -CONFIG.gamma * rows.h - rows.lf,
                                   atol=1e-15)
        if i:
            np.testing.assert_array_equal(got.cell_barrier[barrier.name], rows.h)
    braked = cell.brake()
    assert set(braked.cell_barrier) == {'table', 'box'}
    assert all(np.isnan(h).all() and h.shape == (k,) for h in braked.cell_barrier.values())


def test_configure_rebinds_the_cell_barriers(robot, q0) -> None:
    """A new a_max or margin reaches the cell barriers; a barrier's own margin is kept."""
    safety = ArmSafetyFilter(robot, CONFIG, q0, barriers=[
        PlaneBarrier([0, 0, 0.2], [0, 0, 1], name='table'),
        PlaneBarrier([0, 0.3, 0], [0, -1, 0], name='wall', margin_m=0.0)])
    safety.configure(replace(CONFIG, a_max=1.5, safety_margin=0.1))
    table, wall = safety.barriers[1:]
    assert table.a_max == wall.a_max == 1.5
    assert table.margin_m == 0.1 and wall.margin_m == 0.0
    assert safety.barriers[0].a_max == 1.5


class _Ceiling:
    """A user's barrier: the flange's height below z_max (h = z_max − z, no escape rows)."""

    name = 'ceiling'

    def __init__(self, z_max: float, index: int = FLANGE) -> None:
        self.z_max, self.index = z_max, index

    def bind(self, robot, config):
        return self

    def max_rows(self, obstacle_count: int) -> int:
        return 1

    def rows(self, snapshot, obstacles) -> BarrierRows:
        # A first-order barrier in q̈ needs relative degree 1: h = −ż + γ(z_max − z) is the
        # simplest (ḣ = −z̈ − γż); γ = 5 1/s.
        i = self.index
        z_dot = snapshot.jacobians[i, 2] @ snapshot.v
        h = -z_dot + 5.0 * (self.z_max - snapshot.positions[i, 2])
        lg = -snapshot.jacobians[i, 2][None].copy()
        lf = np.array([-snapshot.jdot_qdot[i, 2] - 5.0 * z_dot])
        return BarrierRows(np.array([h]), lg, lf)


def test_a_user_barrier_following_the_protocol_is_enforced(robot, q0) -> None:
    """Any ArmBarrier joins the QP: a ceiling 5 cm above the flange holds it below."""
    z0 = robot.snapshot(q0, np.zeros(6)).task_position[2]
    ceiling = _Ceiling(z0 + 0.05)
    assert isinstance(ceiling, ArmBarrier)
    _, commands, safety = _closed_loop(robot, q0, [ceiling], np.array([0.8, -0.4, 0.9]), 250)
    z = robot.snapshot(safety.q, safety.v).positions[FLANGE, 2]
    assert z <= z0 + 0.05 + 1e-4
    assert z > z0 + 0.04  # it went up to the ceiling
    assert min(c.cell_barrier['ceiling'][0] for c in commands) >= -1e-6
    # Violated (the ceiling 1 cm below the flange), without escape rows: its own row,
    # which keeps its grip here, brings the flange down.
    low = ArmSafetyFilter(robot, CONFIG, q0, barriers=[_Ceiling(z0 - 0.01)])
    command = low.step(q0, np.zeros(6), ObstacleSet.empty(), np.zeros(6))
    assert command.cell_barrier['ceiling'][0] == pytest.approx(-0.05)
    snap = robot.snapshot(q0, np.zeros(6))
    assert (snap.jacobians[FLANGE] @ command.acceleration + snap.jdot_qdot[FLANGE])[2] < -0.1


def test_bad_barrier_lists_raise_config_errors(robot, q0) -> None:
    table = PlaneBarrier([0, 0, 0.2], [0, 0, 1], name='table')
    with pytest.raises(ConfigError, match='its own name'):
        ArmSafetyFilter(robot, CONFIG, q0, barriers=[table, replace(table, point=[0, 0, 0])])
    with pytest.raises(ConfigError, match='its own name'):
        ArmSafetyFilter(robot, CONFIG, q0, barriers=[replace(table, name='obstacles')])
    with pytest.raises(ConfigError, match='ArmBarrier protocol'):
        ArmSafetyFilter(robot, CONFIG, q0, barriers=['table'])
    single = ArmSafetyFilter(robot, CONFIG, q0, barriers=table)  # one, not in a list
    assert [b.name for b in single.barriers] == ['obstacles', 'table']
