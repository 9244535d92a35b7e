"""A person's limbs as capsules: segments from the tracker's names, the supervisor, the
replay's clearance, SSM and the parameters.
"""

from __future__ import annotations

import numpy as np
import pytest

from cbf_safety.core.arm_safety_filter import ArmSafetyFilter
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.inverse_kinematics import solve_pose
from cbf_safety.core.limb_barrier import LimbBarrier
from cbf_safety.core.obstacle_inputs import PERSON_KEYPOINT_RADII_M, POSE_ARRAY, ObstacleInput
from cbf_safety.core.obstacle_states import ObstacleStates
from cbf_safety.core.person_limbs import (PERSON_LIMBS, Limb, arm_limb_distances,
                                          limb_segments)
from cbf_safety.core.separation_monitor import SeparationMonitor
from cbf_safety.core.supervisor import CycleSupervisor
from cbf_safety.experiment.closed_loop import (FLANGE_DOWN, ExperimentConfig, clearance,
                                               run_closed_loop_samples, summarize)
from cbf_safety.experiment.obstacle_samples import ObstacleSamples
from cbf_safety.experiment.parameters import default_parameters, experiment_config, limbs

EXPERIMENT = ExperimentConfig()


# ---------------------------------------------------------------- segments from names


def test_two_bodies_of_one_marker_array_get_their_own_limbs() -> None:
    """Grouped by (prefix, id // 100), paired by id % 100; another input is another body."""
    names = ['k4a/body/2', 'k4a/body/4', 'k4a/body/102', 'k4a/body/104', 'k4a/body/101',
             'box', 'poses/4', 'poses/2']
    segments, radii = limb_segments(names, (Limb(2, 4, 0.06), Limb(1, 2, 0.07)))
    assert segments.tolist() == [[0, 1], [2, 3], [4, 2], [7, 6]]
    np.testing.assert_array_equal(radii, [0.06, 0.06, 0.07, 0.06])
    assert not segments.flags.writeable


def test_an_occluded_end_gives_no_segment_and_a_conflict_twin_gives_both() -> None:
    """Hand 5 not reported: no right forearm; hand 4 twice (#conflict): two left forearms."""
    names = ['poses/0', 'poses/1', 'poses/2', 'poses/3', 'poses/4', 'poses/4#conflict']
    segments, radii = limb_segments(names, PERSON_LIMBS)
    assert segments.tolist() == [[2, 4], [2, 5], [1, 2], [1, 3]]
    np.testing.assert_array_equal(radii, [0.06, 0.06, 0.07, 0.07])
    none, none_radii = limb_segments(['poses/0', 'box'], PERSON_LIMBS)
    assert none.shape == (0, 2) and none_radii.shape == (0,)
    assert limb_segments(names, ())[0].shape == (0, 2)


@pytest.mark.parametrize('limb, message', [((2, 2, 0.1), 'two different'),
                                           ((-1, 2, 0.1), 'in 0 to 99'),
                                           ((1, 2, float('nan')), 'radius'),
                                           ((1.5, 2, 0.1), 'integers')])
def test_bad_limbs_are_refused(limb, message) -> None:
    with pytest.raises(ConfigError, match=message):
        Limb(*limb)


def test_arm_limb_distance_is_to_the_limbs_middle() -> None:
    """A sphere and a capsule beside the middle of a long limb: d to the centre line."""
    points = np.array([[0.0, 0.0, 0.3], [0.0, -0.2, 0.4], [0.0, 0.2, 0.4]])
    keypoints = np.array([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0], [np.nan, np.nan, np.nan]])
    d = arm_limb_distances(points, np.array([0.1, 0.0, 0.0]), np.array([[1, 2]]),
                           np.array([0.05]), keypoints, np.array([[0, 1], [0, 2]]),
                           np.array([0.06, 0.06]))
    np.testing.assert_allclose(d[:, 0], [0.3 - 0.16, np.hypot(0.2, 0.4) - 0.06,
                                         np.hypot(0.2, 0.4) - 0.06, 0.4 - 0.11])
    assert np.all(np.isinf(d[:, 1]))  # an absent end: no limb


# ---------------------------------------------------------------- the supervisor


def _states(stamp: float, names: list[str], positions: np.ndarray) -> ObstacleStates:
    k = len(names)
    return ObstacleStates(stamp, names, positions, np.full((k, 3), 0.1), np.zeros((k, 3)),
                          radii=np.full(k, 0.07))


def test_the_supervisor_attaches_the_limbs_also_doubled_when_held() -> None:
    """Fresh: the segments of the names; held: each limb twice, the second on the moved-on
    points (offset N); computed once per list of names."""
    robot = EXPERIMENT.robot()
    q0 = solve_pose(robot, EXPERIMENT.task.line_start, FLANGE_DOWN,
                    np.array(EXPERIMENT.start_guess))
    config = ExperimentConfig(limbs=PERSON_LIMBS)
    sup = CycleSupervisor(ArmSafetyFilter(robot, config.filter, q0,
                                          barriers=config.barriers()), config.supervisor())
    names = [f'poses/{i}' for i in (0, 1, 2, 3, 4)]  # hand 5 occluded
    positions = np.arange(15.0).reshape(5, 3)
    sup.on_obstacles(_states(1.0, names, positions))
    fresh = sup.obstacles_at(1.0)
    assert fresh.segments.tolist() == [[2, 4], [1, 2], [1, 3]]
    np.testing.assert_array_equal(fresh.segment_radii, [0.06, 0.07, 0.07])
    held = sup.obstacles_at(1.2)  # 0.2 s old: held and moved on, 2N points
    assert held.count == 10
    assert held.segments.tolist() == [[2, 4], [1, 2], [1, 3], [7, 9], [6, 7], [6, 8]]
    np.testing.assert_array_equal(held.segment_radii, [0.06, 0.07, 0.07] * 2)
    sup.on_obstacles(_states(1.01, list(names), positions + 0.01))  # same names, new list
    assert sup.obstacles_at(1.01).segments is fresh.segments  # cached per names
    sup.on_obstacles(_states(1.02, names + ['poses/5'], np.vstack([positions, [[0, 0, 1]]])))
    assert sup.obstacles_at(1.02).segments.tolist() == [[2, 4], [3, 5], [1, 2], [1, 3]]
    without = CycleSupervisor(ArmSafetyFilter(robot, EXPERIMENT.filter, q0),
                              EXPERIMENT.supervisor())
    without.on_obstacles(_states(1.0, names, positions))
    assert without.obstacles_at(1.2).segments is None


def test_the_experiment_and_the_parameters_build_the_limb_barrier() -> None:
    """barriers(): the capsules, then a LimbBarrier with the same capsules; [-1]: none."""
    capsules, limb = ExperimentConfig(limbs=PERSON_LIMBS).barriers()
    assert isinstance(limb, LimbBarrier) and limb.capsules == capsules.capsules
    assert len(EXPERIMENT.barriers()) == 1
    values = default_parameters()
    assert limbs(values['safety_filter']) == ()
    values['safety_filter'].update(limb_starts=[2, 3], limb_ends=[4, 5],
                                   limb_radii=[0.06, 0.05])
    assert experiment_config(values).limbs == (Limb(2, 4, 0.06), Limb(3, 5, 0.05))
    values['safety_filter']['limb_ends'] = [4]
    with pytest.raises(ConfigError, match=r'limb_starts \(2\), limb_ends \(1\)'):
        limbs(values['safety_filter'])


# ---------------------------------------------------------------- a forearm across the line

# A person 0.7 m beyond the line holds the left forearm across it at the wrist's height:
# elbow and hand 0.3 m either side of the line (x = 0.8), the forearm's middle on it.
ELBOW, HAND = np.array([1.1, 0.0, 0.56]), np.array([0.5, 0.0, 0.56])
TORSO = np.array([1.55, 0.0, 0.95])
KEYPOINTS = np.array([TORSO + [0.0, 0.0, 0.35], TORSO, ELBOW, TORSO + [-0.05, 0.25, -0.3],
                      HAND, TORSO + [-0.1, 0.3, -0.55]])


def _forearm_samples(duration_s: float = 5.0) -> ObstacleSamples:
    """The still person of KEYPOINTS on /poses at 100 Hz, 1.5 mm noise (seeded)."""
    rate, rng = 100, np.random.default_rng(7)
    count = int(duration_s * rate)
    stamps = np.arange(count) / rate
    positions = KEYPOINTS[None] + rng.normal(0.0, 0.0015, (count, 6, 3))
    poses = ObstacleInput('/poses', POSE_ARRAY, 'poses', PERSON_KEYPOINT_RADII_M)
    return ObstacleSamples(
        (poses,), tuple(f'poses/{i}' for i in range(6)), np.array(PERSON_KEYPOINT_RADII_M),
        np.zeros(count, dtype=int), stamps, stamps + 0.004, np.arange(count + 1) * 6,
        np.tile(np.arange(6), count), np.repeat(stamps, 6), positions.reshape(-1, 3))


def _limb_clearance(config: ExperimentConfig, log) -> np.ndarray:
    """(c,) the arm's spheres and capsules against the forearms and upper arms, m.

    Measured apart from the code under test: on the recorded keypoints (their noise
    included), each limb as 201 points along it, against the spheres and (point to
    segment) the capsules.
    """
    robot = config.robot()
    points = np.array([robot.positions(q)[0] for q in log.q_actual])   # (c, k, 3)
    index = {p.name: j for j, p in enumerate(robot.control_points)}
    truth = _forearm_samples().ground_truth(log.t)                     # (c, 6, 3)
    t = np.linspace(0.0, 1.0, 201)[None, :, None]
    nearest = np.full(log.cycles, np.inf)
    for limb in PERSON_LIMBS:
        start, end = truth[:, limb.start, None, :], truth[:, limb.end, None, :]
        chain = start + t * (end - start)                              # (c, 201, 3)
        radius = max(limb.radius_m, config.filter.obstacle_radius)
        for j, point in enumerate(robot.control_points):
            gap = np.linalg.norm(chain - points[:, j, None, :], axis=2).min(axis=1)
            nearest = np.minimum(nearest, gap - point.radius - radius)
        for capsule in config.capsules:
            a = points[:, index[capsule.start], None, :]
            b = points[:, index[capsule.end], None, :]
            u = b - a
            s = np.clip(np.sum((chain - a) * u, axis=2, keepdims=True)
                        / np.sum(u * u, axis=2, keepdims=True), 0.0, 1.0)
            gap = np.linalg.norm(chain - (a + s * u), axis=2).min(axis=1)
            nearest = np.minimum(nearest, gap - capsule.radius_m - radius)
    return nearest


@pytest.fixture(scope='module')
def forearm_runs():
    """The replay with the keypoint spheres only, and with the limbs."""
    samples = _forearm_samples()
    spheres = run_closed_loop_samples(EXPERIMENT, samples)
    with_limbs = ExperimentConfig(limbs=PERSON_LIMBS)
    return spheres, with_limbs, run_closed_loop_samples(with_limbs, samples)


def test_keypoint_spheres_alone_let_the_arm_into_the_forearms_middle(forearm_runs) -> None:
    """The case the limbs are for: the spheres' own clearance stays positive, the forearm's
    middle is hit (so the next test can fail)."""
    spheres, _, _ = forearm_runs
    assert clearance(spheres).min() > 0.0
    assert _limb_clearance(EXPERIMENT, spheres).min() < -0.05


def test_with_the_limbs_the_replay_counts_them_and_keeps_the_forearm_clear(forearm_runs) -> None:
    """Eq. (17) on the limbs: no contact with them, the summary's distance includes them."""
    _, config, log = forearm_runs
    assert log.limb_distance.shape == (log.cycles, 9)  # 5 spheres + 4 capsules
    np.testing.assert_allclose(log.limb_distance.min(axis=1),
                               _limb_clearance(config, log), atol=1e-4)
    summary = summarize(log, config.filter.gamma)
    assert summary['collision_samples'] == 0
    assert summary['min_distance_m'] == pytest.approx(
        min(_limb_clearance(config, log).min(), clearance(log).min()))
    assert 0.0 <= _limb_clearance(config, log).min()
    assert log.progress_m > 0.1  # it moved, up to the forearm


def test_ssm_measures_to_the_limbs_middle() -> None:
    """A 2 m limb under the wrist, its keypoints 1 m away: only its middle stops SSM."""
    monitor = SeparationMonitor(EXPERIMENT.ssm_config(), [0.1, 0.08], [[0, 1]], [0.08])
    arm = np.array([[0.8, 0.0, 0.75], [0.8, 0.0, 0.66]])
    moving = np.array([[0.0, 0.0, -0.2], [0.0, 0.0, -0.2]])
    persons = np.array([[1.8, 0.0, 0.56], [-0.2, 0.0, 0.56], [0.8, 3.0, 0.5], [0.8, 4.0, 0.5]])
    radii = np.full(4, 0.07)
    alone = monitor.scale(arm, moving, persons, radii)
    assert 0.0 < alone <= 1.0  # the keypoint spheres alone: far enough to move
    assert monitor.scale(arm, moving, persons, radii, np.array([[0, 1]]),
                         np.array([0.06])) == 0.0
    assert monitor.scale(arm, moving, persons, radii, np.array([[2, 3]]),
                         np.array([0.06])) == alone  # a limb 3 m away changes nothing
