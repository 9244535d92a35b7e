"""Many obstacle points from the inputs people use: names, radii, appearing and vanishing points,
bags of TransformStamped, PoseArray and MarkerArray, and a person replayed offline."""

import numpy as np
import pytest

from cbf_safety.core.errors import BadInputError, ConfigError
from cbf_safety.core.obstacle_inputs import (MARKER_ARRAY, POSE_ARRAY, TRANSFORM, InputMonitor,
                                             make_inputs)
from cbf_safety.core.obstacle_states import CONFIRMED, point_status
from cbf_safety.core.obstacle_tracker import ObstacleTracker, ObstacleTrackerConfig
from cbf_safety.experiment.bag_io import ResultBagWriter, read_obstacle_samples, stamp_fields
from cbf_safety.experiment.closed_loop import (ExperimentConfig, run_closed_loop_samples,
                                               summarize)
from support.person import ENTERS_S, LEAVES_S, PA, T0_NS, pose_array, person_bag

MA = 'visualization_msgs/msg/MarkerArray'
TS = 'geometry_msgs/msg/TransformStamped'


def test_inputs_name_their_points_and_give_each_its_radius() -> None:
    """Topics become inputs named by their last segment; radii per topic or per keypoint."""
    inputs = make_inputs({TRANSFORM: ['/vicon/box/box', '/vicon/hand/hand'],
                          POSE_ARRAY: ['/poses'], MARKER_ARRAY: ['/body_tracking_data']},
                         {TRANSFORM: [0.05, 0.09], POSE_ARRAY: [0.12, 0.2, 0.07]})
    box, hand, poses, bodies = inputs
    assert (box.name, box.point_name(), box.point_radius()) == ('box', 'box', 0.05)
    assert (hand.point_name(), hand.point_radius()) == ('hand', 0.09)
    assert poses.point_name(4) == 'poses/4'
    assert [poses.point_radius(i) for i in (0, 1, 2, 30)] == [0.12, 0.2, 0.07, 0.2]
    assert bodies.point_name(203) == 'body_tracking_data/203'
    assert bodies.point_name(3, 'left') == 'body_tracking_data/left/3'
    assert bodies.point_radius(203) == 0.1  # the default for a joint nobody configured


@pytest.mark.parametrize('topics, radii, match', [
    ({TRANSFORM: ['']}, {}, 'no obstacle input'),
    ({TRANSFORM: ['/a'], POSE_ARRAY: ['/a']}, {}, 'twice'),
    ({TRANSFORM: ['/a', '/b', '/c']}, {TRANSFORM: [0.1, 0.2]}, '2 radii for 3'),
    ({POSE_ARRAY: ['/p']}, {POSE_ARRAY: [0.1, -0.2]}, r'radii must be in \[0, 2\]'),
    ({'kinect': ['/k']}, {}, 'unknown input kind'),
])
def test_unusable_inputs_are_refused_with_the_reason(topics, radii, match) -> None:
    """No input, a topic twice, radii that do not fit: ConfigError naming it."""
    with pytest.raises(ConfigError, match=match):
        make_inputs(topics, radii)


def test_the_monitor_names_a_silent_input() -> None:
    """An input never heard, or not for longer than the timeout, is silent; any message counts."""
    monitor = InputMonitor(['box', 'poses'])
    monitor.heard('poses', 10.0)
    assert monitor.silent(10.1, 0.2) == ['box']
    monitor.heard('box', 10.05)
    assert monitor.silent(10.2, 0.2) == []
    assert monitor.silent(10.22, 0.2) == ['poses']


def test_thirty_two_points_are_tracked_each_with_its_velocity_and_radius() -> None:
    """32 keypoints at 32 velocities (up to 3 m/s apart): each estimate has its own, as close
    as the Savitzky-Golay noise allows (1 mm noise: 0.028 m/s per axis, 1σ)."""
    rng = np.random.default_rng(3)
    tracker = ObstacleTracker(ObstacleTrackerConfig())
    velocity = rng.uniform(-1.5, 1.5, (32, 3))
    start = rng.uniform(-1.0, 1.0, (32, 3)) + [1.5, 0.0, 1.0]
    for j in range(32):
        tracker.add_point(f'poses/{j}', 0.05 + 0.005 * j)
    for k in range(40):
        t = 0.01 * k
        for j in range(32):
            tracker.add_sample(f'poses/{j}', t, start[j] + velocity[j] * t
                               + rng.normal(0.0, 0.001, 3), now_s=t)
    report = tracker.report(0.39)
    assert len(report.names) == 32 and set(report.statuses()) == {CONFIRMED}
    order = [int(name.split('/')[1]) for name in report.names]
    error = report.velocities - velocity[order]
    assert np.abs(error).max() < 0.12 and np.sqrt(np.mean(error ** 2)) < 0.04
    np.testing.assert_allclose(report.radii, 0.05 + 0.005 * np.array(order))


def test_a_keypoint_that_vanishes_and_comes_back_elsewhere_gets_no_made_up_velocity() -> None:
    """Occluded for 0.5 s, back 0.6 m away: out of the report while stale, then unconfirmed
    with a velocity from its new samples only (it stood still), never 0.6 m / 0.5 s."""
    tracker = ObstacleTracker(ObstacleTrackerConfig(), ['poses/4'], [0.08])
    for k in range(30):
        tracker.add_sample('poses/4', 0.01 * k, [1.2, 0.0, 0.8], now_s=0.01 * k)
    assert tracker.report(0.29).names == ['poses/4']
    assert tracker.report(0.29 + 0.25).names == []  # vanished: stale, left out
    back = 0.29 + 0.5
    tracker.add_sample('poses/4', back, [1.2, 0.6, 0.8], now_s=back)
    report = tracker.report(back)
    assert point_status(report.names[0])[1] != CONFIRMED
    assert np.linalg.norm(report.velocities[0]) < 1e-9
    for k in range(1, 12):
        tracker.add_sample('poses/4', back + 0.01 * k, [1.2, 0.6, 0.8], now_s=back + 0.01 * k)
    report = tracker.report(back + 0.11)
    assert report.names == ['poses/4'] and np.linalg.norm(report.velocities[0]) < 0.05


def test_points_long_gone_are_forgotten() -> None:
    """A body's joints that sent nothing for the forget time leave the tracker entirely."""
    tracker = ObstacleTracker(ObstacleTrackerConfig())
    tracker.add_point('bodies/101', 0.1)
    tracker.add_point('bodies/201', 0.1)
    tracker.add_sample('bodies/101', 0.0, [1.0, 0.0, 1.0])
    tracker.add_sample('bodies/201', 4.0, [1.0, 0.5, 1.0])
    assert tracker.forget(6.0, 5.0) == ['bodies/101']
    assert tracker.names == ['bodies/201']


def _marker(stamp_ns, marker_id, p, action=0, kind=2):
    return {'header': {'stamp': stamp_fields(stamp_ns), 'frame_id': 'world'}, 'ns': '',
            'id': marker_id, 'type': kind, 'action': action,
            'pose': {'position': dict(zip('xyz', map(float, p))),
                     'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}},
            'scale': {'x': 0.1, 'y': 0.1, 'z': 0.1},
            'color': {'r': 1.0, 'g': 0.0, 'b': 0.0, 'a': 1.0}}


def test_a_bag_of_all_three_input_types_is_read_as_the_tracker_takes_it(tmp_path) -> None:
    """TransformStamped, PoseArray (one keypoint occluded, one empty array) and MarkerArray
    (a DELETE and a line marker skipped) in one bag: every message, every usable sample,
    named and sized as the node names and sizes them."""
    with ResultBagWriter(tmp_path / 'mixed') as bag:
        for topic, msgtype in (('/vicon/box/box', TS), ('/poses', PA), ('/bodies', MA)):
            bag.add_topic(topic, msgtype)
        for k in range(5):
            stamp = T0_NS + k * 10_000_000
            bag.write_transform('/vicon/box/box', stamp + 2_000_000, stamp, (1.0, 0.0, 1.0))
            if k == 2:
                pose_array(bag, '/poses', stamp, [])
            else:
                pose_array(bag, '/poses', stamp, [(1.5, 0.0, 1.6), (1.5, 0.0, 1.3),
                                                  (np.nan, np.nan, np.nan)])
            markers = [_marker(stamp, 103, (1.4, 0.2, 1.0)),
                       _marker(stamp, 104, (1.4, 0.3, 1.0), action=2),
                       _marker(stamp, 199, (1.4, 0.3, 1.0), kind=5)]
            bag.write('/bodies', stamp + 6_000_000, bag.message(MA, markers=markers))
    samples = read_obstacle_samples(tmp_path / 'mixed', None,
                                    {POSE_ARRAY: [0.12, 0.2], MARKER_ARRAY: [0.1, 0.1, 0.1,
                                                                             0.06]})
    assert samples.messages == 15
    assert set(samples.point_names) == {'box', 'poses/0', 'poses/1', 'bodies/103'}
    radius = dict(zip(samples.point_names, samples.point_radii_m))
    assert radius == {'box': 0.05, 'poses/0': 0.12, 'poses/1': 0.2, 'bodies/103': 0.06}
    counts = {name: int(np.sum(samples.point == j)) for j, name in enumerate(samples.point_names)}
    assert counts == {'box': 5, 'poses/0': 4, 'poses/1': 4, 'bodies/103': 5}
    assert np.all(np.diff(samples.message_log_s) >= 0.0)
    only = read_obstacle_samples(tmp_path / 'mixed', ['/poses'])
    assert set(only.point_names) == {'poses/0', 'poses/1'}
    with pytest.raises(BadInputError, match='topic /x not in bag'):
        read_obstacle_samples(tmp_path / 'mixed', ['/vicon/box/box', '/poses', '/x'])


@pytest.fixture(scope='module')
def person(tmp_path_factory):
    """The person bag's samples, read once."""
    folder = person_bag(tmp_path_factory.mktemp('person') / 'person')
    return read_obstacle_samples(folder, None, ExperimentConfig().input_radii)


def test_a_person_reaching_onto_the_line_is_never_touched_and_the_arm_works_around(
        person) -> None:
    """The CBF filter keeps every keypoint's sphere clear (hand 8 cm, torso 20 cm) with its
    radius, and the arm works while nobody is there: before the person came (the empty
    arrays are fresh news, not stale data) and after the person left."""
    log = run_closed_loop_samples(ExperimentConfig(), person)
    summary = summarize(log, 5.0)
    assert summary['collision_samples'] == 0
    assert summary['min_distance_m'] > 0.0
    speed = np.linalg.norm(np.diff(log.flange_actual, axis=0), axis=1) / np.diff(log.t)
    t = log.t[1:] - log.t[0]
    assert speed[(t > 0.5) & (t < ENTERS_S - 0.1)].max() > 0.15  # nobody yet: task speed
    assert speed[t > LEAVES_S + 0.7].max() > 0.15        # gone again: back to work
    near = log.distance_actual.min(axis=1)
    held = ENTERS_S + 4.0  # the hand is on the line from 4 s to 5 s after the person came
    assert near[(log.t - log.t[0] > held) & (log.t - log.t[0] < held + 1.0)].min() < 0.15
    assert len(log.reports) > 500 and log.reports[-1][1].names == []


def test_points_appear_and_vanish_in_the_reports_without_a_false_velocity(person) -> None:
    """The replay's reports: none before the person enters, six keypoints (the first ones
    unconfirmed) while there, none after; no keypoint ever faster than the person moved."""
    log = run_closed_loop_samples(ExperimentConfig(), person)
    counts = [(t - log.t[0], len(report.names)) for t, report, _ in log.reports]
    assert all(n == 0 for t, n in counts if t < ENTERS_S - 0.01)
    assert max(n for t, n in counts if ENTERS_S + 0.5 < t < LEAVES_S - 0.5) == 6
    assert all(n == 0 for t, n in counts if t > LEAVES_S + 0.3)
    fastest = max(float(np.linalg.norm(report.velocities, axis=1).max(initial=0.0))
                  for _, report, _ in log.reports)
    assert fastest < 2.0  # the hand peaks at 1.1 m/s, walking 0.8 m/s
