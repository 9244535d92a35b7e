"""Tests of the bundled URDFs and of RobotModel (kinematics of eqs. 10/16, dynamics of eq. 13)."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from cbf_safety.core.errors import BadInputError, ConfigError, ModelLoadError
from cbf_safety.core.robot_model import (BUNDLED_ROBOTS, ControlPoint, PUMA560_ARMATURE,
                                         PUMA560_POSES, RobotModel, bundled_urdf_path)

JOINTS = [f'joint_{i}' for i in range(1, 7)]
FANUC_POINTS = ('upper_arm_mid', 'elbow', 'forearm_mid', 'wrist', 'flange', 'tool0')


def _random_q(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """Draw a configuration inside the limits, away from the wide J6 range."""
    lower = np.maximum(model.position_lower, -np.pi)
    upper = np.minimum(model.position_upper, np.pi)
    return rng.uniform(lower, upper)


def _points(robot: str) -> list[ControlPoint]:
    if robot == 'puma560':
        return [ControlPoint('wc', 'wrist_center', radius=0.1),
                ControlPoint('tip', 'link_6', [0.02, -0.03, 0.1], 0.05)]
    return [ControlPoint(name, name, radius=0.1) for name in FANUC_POINTS[:-1]] + [
        ControlPoint('tool_tip', 'tool0', [0.01, 0.02, 0.15], 0.05)]


@pytest.fixture(params=BUNDLED_ROBOTS)
def robot(request: pytest.FixtureRequest) -> RobotModel:
    task = 'flange' if request.param == 'puma560' else 'tool0'
    return RobotModel.bundled(request.param, _points(request.param), task_frame=task)


@pytest.mark.parametrize('name', BUNDLED_ROBOTS)
def test_bundled_urdfs_load_as_six_axis_arms(name: str) -> None:
    model = RobotModel.bundled(name)
    assert model.n == 6
    assert model.joint_names == JOINTS
    assert np.all(model.position_lower < model.position_upper)
    assert np.all(model.velocity_limit > 0.0)
    assert bundled_urdf_path(name).name == f'{name}.urdf'


def test_fanuc_limits_are_the_written_ones() -> None:
    model = RobotModel.bundled('fanuc_cr15ia_like')
    np.testing.assert_allclose(np.rad2deg(model.position_lower),
                               [-185, -90, -90, -190, -180, -450], atol=1e-5)
    np.testing.assert_allclose(np.rad2deg(model.position_upper),
                               [185, 145, 222, 190, 180, 450], atol=1e-5)
    np.testing.assert_allclose(np.rad2deg(model.velocity_limit),
                               [120, 120, 180, 180, 180, 180], atol=1e-5)
    total_mass = sum(inertia.mass for inertia in model.model.inertias)
    assert 140.0 < total_mass < 150.0


def test_puma_limits_are_the_matlab_set() -> None:
    model = RobotModel.bundled('puma560')
    np.testing.assert_allclose(np.rad2deg(model.position_lower),
                               [-160, -45, -225, -110, -100, -266], atol=1e-5)
    np.testing.assert_allclose(np.rad2deg(model.position_upper),
                               [160, 225, 45, 170, 100, 266], atol=1e-5)


@pytest.mark.parametrize('pose, expected', [
    ('qz', (0.45210, -0.15005, 0.43180)),
    ('qr', (0.02030, -0.15005, 0.86360)),
    ('qs', (0.86360, -0.15005, -0.02030)),
    ('qn', (0.59630, -0.15005, -0.01435)),
])
def test_puma_wrist_centre_at_named_poses(pose: str, expected: tuple) -> None:
    model = RobotModel.bundled('puma560')
    position = model.frame_position(PUMA560_POSES[pose], 'wrist_center')
    np.testing.assert_allclose(position, expected, atol=1e-4)


def test_puma_flange_is_dh_frame_6_at_the_wrist_centre() -> None:
    model = RobotModel.bundled('puma560')
    q = PUMA560_POSES['qn']
    np.testing.assert_allclose(model.frame_position(q, 'flange'),
                               model.frame_position(q, 'wrist_center'), atol=1e-12)


def test_fanuc_frames_at_zero_match_link_lengths() -> None:
    j1_height, a1, a2, a3, d4, flange = 0.45, 0.075, 0.640, 0.195, 0.700, 0.075
    model = RobotModel.bundled('fanuc_cr15ia_like')
    q = np.zeros(6)
    expected = {
        'upper_arm_mid': (a1, 0.0, j1_height + a2 / 2),
        'elbow': (a1, 0.0, j1_height + a2),
        'forearm_mid': (a1 + d4 / 2, 0.0, j1_height + a2 + a3),
        'wrist': (a1 + d4, 0.0, j1_height + a2 + a3),
        'flange': (a1 + d4 + flange, 0.0, j1_height + a2 + a3),
        'tool0': (a1 + d4 + flange, 0.0, j1_height + a2 + a3),
    }
    for frame, position in expected.items():
        np.testing.assert_allclose(model.frame_position(q, frame), position, atol=1e-12,
                                   err_msg=frame)


def test_fanuc_flange_z_points_out_of_the_flange() -> None:
    model = RobotModel.bundled('fanuc_cr15ia_like', task_frame='flange')
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = _random_q(model, rng)
        snap = model.snapshot(q, np.zeros(6))
        out = model.frame_position(q, 'flange') - model.frame_position(q, 'wrist')
        np.testing.assert_allclose(snap.task_rotation[:, 2], out / np.linalg.norm(out),
                                   atol=1e-12)
    snap = model.snapshot(np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(snap.task_rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-12)


def test_fanuc_midpoint_frames_stay_midway_in_any_pose() -> None:
    model = RobotModel.bundled('fanuc_cr15ia_like')
    q = _random_q(model, np.random.default_rng(4))
    pos = {name: model.frame_position(q, name)
           for name in ('link_2', 'link_3', 'link_4', 'upper_arm_mid', 'forearm_mid', 'wrist')}
    np.testing.assert_allclose(pos['upper_arm_mid'], (pos['link_2'] + pos['link_3']) / 2,
                               atol=1e-12)
    np.testing.assert_allclose(pos['forearm_mid'], (pos['link_4'] + pos['wrist']) / 2,
                               atol=1e-12)


def test_fanuc_reach_is_about_1441_mm() -> None:
    model = RobotModel.bundled('fanuc_cr15ia_like')

    def minus_radius(x: np.ndarray) -> float:
        q = np.array([0.0, x[0], x[1], 0.0, 0.0, 0.0])
        return -float(np.hypot(*model.frame_position(q, 'wrist')[:2]))

    bounds = list(zip(model.position_lower[1:3], model.position_upper[1:3]))
    best = min(minimize(minus_radius, start, bounds=bounds).fun
               for start in ([0.5, 0.0], [1.5, -0.3], [1.0, 0.5]))
    assert -best == pytest.approx(0.075 + 0.640 + np.hypot(0.195, 0.700), abs=1e-4)
    assert -best == pytest.approx(1.441, abs=2e-3)


def test_jacobians_match_finite_differences_of_positions(robot: RobotModel) -> None:
    rng = np.random.default_rng(7)
    step = 1e-6
    for _ in range(3):
        q = _random_q(robot, rng)
        jac = robot.snapshot(q, np.zeros(6)).jacobians.copy()
        numeric = np.zeros_like(jac)
        for j in range(robot.n):
            dq = np.zeros(robot.n)
            dq[j] = step
            plus = robot.snapshot(q + dq, np.zeros(6)).positions.copy()
            minus = robot.snapshot(q - dq, np.zeros(6)).positions.copy()
            numeric[:, :, j] = (plus - minus) / (2 * step)
        np.testing.assert_allclose(jac, numeric, atol=1e-6)


def test_offset_point_moves_with_its_frame(robot: RobotModel) -> None:
    point = robot.control_points[-1]
    assert np.linalg.norm(point.offset) > 0.0
    q = _random_q(robot, np.random.default_rng(8))
    snap = robot.snapshot(q, np.zeros(6))
    placement = robot.data.oMf[robot.model.getFrameId(point.frame)]
    np.testing.assert_allclose(snap.positions[-1], placement.act(point.offset), atol=1e-12)
    assert np.linalg.norm(snap.positions[-1] - placement.translation) == pytest.approx(
        np.linalg.norm(point.offset))
    np.testing.assert_allclose(robot.frame_position(q, point.name), snap.positions[-1],
                               atol=1e-12)


def test_jdot_qdot_matches_finite_differences_of_jacobian(robot: RobotModel) -> None:
    rng = np.random.default_rng(11)
    dt = 1e-6
    for _ in range(3):
        q = _random_q(robot, rng)
        v = rng.uniform(-1.5, 1.5, robot.n)
        snap = robot.snapshot(q, v)
        drift = snap.jdot_qdot.copy()
        task_drift = snap.task_jdot_qdot.copy()
        plus = robot.snapshot(q + v * dt, v)
        jv_plus, tv_plus = plus.jacobians @ v, plus.task_jacobian @ v
        minus = robot.snapshot(q - v * dt, v)
        jv_minus, tv_minus = minus.jacobians @ v, minus.task_jacobian @ v
        np.testing.assert_allclose(drift, (jv_plus - jv_minus) / (2 * dt), atol=1e-5)
        np.testing.assert_allclose(task_drift, (tv_plus - tv_minus) / (2 * dt), atol=1e-5)


def test_task_jacobian_matches_finite_differences_of_pose(robot: RobotModel) -> None:
    rng = np.random.default_rng(13)
    step = 1e-6
    q = _random_q(robot, rng)
    jac = robot.snapshot(q, np.zeros(6)).task_jacobian.copy()
    assert jac.shape == (6, robot.n)
    for j in range(robot.n):
        dq = np.zeros(robot.n)
        dq[j] = step
        plus = robot.snapshot(q + dq, np.zeros(6))
        p_plus, r_plus = plus.task_position.copy(), plus.task_rotation.copy()
        minus = robot.snapshot(q - dq, np.zeros(6))
        linear = (p_plus - minus.task_position) / (2 * step)
        angular = pin.log3(r_plus @ minus.task_rotation.T) / (2 * step)
        np.testing.assert_allclose(jac[:3, j], linear, atol=1e-6)
        np.testing.assert_allclose(jac[3:, j], angular, atol=1e-6)


def test_snapshot_reused_reuses_its_arrays_and_copies_the_state(robot: RobotModel) -> None:
    q = np.zeros(6)
    first = robot.snapshot_reused(q, np.ones(6))
    positions = first.positions
    q[0] = 1.0
    assert first.q[0] == 0.0
    second = robot.snapshot_reused(q, np.ones(6))
    assert second is first and second.positions is positions
    assert second.q[0] == 1.0
    assert second.positions.shape == (len(robot.control_points), 3)


def test_snapshot_is_a_copy_of_snapshot_reused(robot: RobotModel) -> None:
    rng = np.random.default_rng(11)
    q, v = _random_q(robot, rng), rng.normal(size=6)
    fresh = robot.snapshot(q, v)
    shared = robot.snapshot_reused(q, v)
    for name, value in vars(shared).items():
        assert getattr(fresh, name) is not value, name
        np.testing.assert_array_equal(getattr(fresh, name), value, err_msg=name)
    robot.snapshot_reused(q + 0.1, v)
    assert not np.allclose(fresh.positions, shared.positions)  # only the reused one moved


def test_puma_armature_is_jm_times_gear_squared() -> None:
    np.testing.assert_allclose(PUMA560_ARMATURE, [0.784, 2.325, 0.577, 0.191, 0.171, 0.194],
                               atol=6e-4)


@pytest.mark.parametrize('name', BUNDLED_ROBOTS)
def test_mass_matrix_is_spd_and_forward_dynamics_solves_eq_13(name: str) -> None:
    model = RobotModel.bundled(name)
    rng = np.random.default_rng(17)
    data = model.model.createData()
    for _ in range(3):
        q = _random_q(model, rng)
        v = rng.uniform(-1.0, 1.0, 6)
        tau = rng.uniform(-20.0, 20.0, 6)
        mass = model.mass_matrix(q)
        np.testing.assert_array_equal(mass, mass.T)
        assert np.linalg.eigvalsh(mass).min() > 0.0
        qdd = model.forward_dynamics(q, v, tau)
        nle = pin.nonLinearEffects(model.model, data, q, v)
        np.testing.assert_allclose(mass @ qdd + nle, tau, atol=1e-8)
        np.testing.assert_allclose(model.forward_dynamics(q, np.zeros(6), model.gravity(q)),
                                   np.zeros(6), atol=1e-8)


def test_puma_mass_matrix_includes_armature() -> None:
    with_armature = RobotModel.bundled('puma560')
    without = RobotModel(bundled_urdf_path('puma560'))
    q = PUMA560_POSES['qn']
    np.testing.assert_allclose(np.diag(with_armature.mass_matrix(q) - without.mass_matrix(q)),
                               PUMA560_ARMATURE, atol=1e-12)
    tau = np.full(6, 5.0)
    assert not np.allclose(with_armature.forward_dynamics(q, np.zeros(6), tau),
                           without.forward_dynamics(q, np.zeros(6), tau))


@pytest.mark.parametrize('name', BUNDLED_ROBOTS)
def test_gravity_is_gradient_of_potential_energy_with_g_along_minus_z(name: str) -> None:
    model = RobotModel.bundled(name)
    data = model.model.createData()
    q = _random_q(model, np.random.default_rng(19))
    step = 1e-6
    numeric = np.zeros(6)
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = step
        numeric[j] = (pin.computePotentialEnergy(model.model, data, q + dq)
                      - pin.computePotentialEnergy(model.model, data, q - dq)) / (2 * step)
    np.testing.assert_allclose(model.gravity(q), numeric, atol=1e-5)
    np.testing.assert_allclose(model.model.gravity.linear, [0.0, 0.0, -9.81])


def test_clamp_to_limits() -> None:
    model = RobotModel.bundled('puma560')
    q = np.array([10.0, -10.0, 0.1, 0.0, 2.0, -5.0])
    clamped = model.clamp_to_limits(q)
    np.testing.assert_allclose(clamped, np.clip(q, model.position_lower, model.position_upper))
    assert clamped[0] == model.position_upper[0] and clamped[1] == model.position_lower[1]
    assert q[0] == 10.0


def test_unknown_control_point_frame_is_named_in_the_error() -> None:
    with pytest.raises(ModelLoadError, match="'no_such_link'.*known frames include: .*link_1"):
        RobotModel.bundled('puma560', [ControlPoint('p', 'no_such_link')])


def test_unknown_task_frame_is_named_in_the_error() -> None:
    with pytest.raises(ModelLoadError, match="'gripper'"):
        RobotModel.bundled('fanuc_cr15ia_like', task_frame='gripper')


def test_missing_urdf_file_is_named_in_the_error(tmp_path) -> None:
    path = tmp_path / 'absent.urdf'
    with pytest.raises(ModelLoadError, match='absent.urdf'):
        RobotModel(path)


def test_garbage_urdf_is_named_in_the_error(tmp_path) -> None:
    path = tmp_path / 'garbage.urdf'
    path.write_text('<robot name="x"><link name="a"></robot')
    with pytest.raises(ModelLoadError, match='garbage.urdf'):
        RobotModel(path)


def test_unknown_bundled_robot_lists_the_known_ones() -> None:
    with pytest.raises(ModelLoadError, match="'kuka'.*fanuc_cr15ia_like.*puma560"):
        RobotModel.bundled('kuka')


@pytest.mark.parametrize('kwargs', [
    {'offset': [0.0, 0.0]},
    {'offset': [0.0, np.nan, 0.0]},
    {'offset': 'abc'},
    {'radius': -0.1},
    {'radius': np.inf},
])
def test_bad_control_point_values_raise_config_error(kwargs: dict) -> None:
    with pytest.raises(ConfigError):
        ControlPoint('p', 'link_1', **kwargs)


def test_duplicate_control_point_names_and_bad_armature_raise_config_error() -> None:
    with pytest.raises(ConfigError, match="'p'"):
        RobotModel.bundled('puma560', [ControlPoint('p', 'link_1'), ControlPoint('p', 'link_2')])
    with pytest.raises(ConfigError, match='armature'):
        RobotModel(bundled_urdf_path('puma560'), armature=np.ones(5))


def test_snapshot_rejects_wrong_shapes_and_nan() -> None:
    model = RobotModel.bundled('puma560', [ControlPoint('wc', 'wrist_center')])
    with pytest.raises(BadInputError, match='q'):
        model.snapshot(np.zeros(5), np.zeros(6))
    with pytest.raises(BadInputError, match='v'):
        model.snapshot(np.zeros(6), np.full(6, np.nan))


def test_a_repeated_state_reuses_the_snapshot_and_a_new_one_recomputes(robot: RobotModel
                                                                       ) -> None:
    """The same (q, v) twice gives the same numbers; any change, even one ulp, recomputes."""
    rng = np.random.default_rng(7)
    q, v = _random_q(robot, rng), rng.normal(size=6)
    expected = robot.snapshot(q, v)
    reference = {name: getattr(expected, name).copy()
                 for name in ('positions', 'jacobians', 'jdot_qdot')}
    q2 = q.copy()
    q2[2] = np.nextafter(q2[2], np.inf) + 0.3
    moved = robot.snapshot(q2, v).positions.copy()
    assert not np.allclose(moved, reference['positions'])
    again = robot.snapshot(q.copy(), v.copy())  # equal values in other arrays
    for name, value in reference.items():
        np.testing.assert_array_equal(getattr(again, name), value)
    q2[:] = q
    np.testing.assert_array_equal(robot.snapshot(q2, v).positions, reference['positions'])


def test_positions_are_the_snapshots_without_jacobians(robot: RobotModel) -> None:
    """positions(q): the control points and task frame of snapshot(q, ·), as new arrays."""
    rng = np.random.default_rng(8)
    for _ in range(5):
        q = _random_q(robot, rng)
        points, task = robot.positions(q)
        snap = robot.snapshot(q, rng.normal(size=6))
        np.testing.assert_allclose(points, snap.positions, atol=1e-12)
        np.testing.assert_allclose(task, snap.task_position, atol=1e-12)
        assert points is not snap.positions
