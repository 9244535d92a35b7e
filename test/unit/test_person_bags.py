"""The bundled person bags: PoseArray format, 100 Hz, keypoints, occlusions, speeds, reach.

Read with ``rosbags`` directly (not with the package's obstacle reader), as a user's own
reader would: ``/poses`` ``geometry_msgs/msg/PoseArray`` in ``world``, six poses in the
order head, torso, left elbow, right elbow, left hand, right hand while someone is
tracked (an occluded keypoint's position NaN), zero poses while nobody is.
"""

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from scipy.signal import savgol_filter

ROOT = Path(__file__).resolve().parents[2]
BAGS = ROOT / 'bags'
TOPIC, POSE_ARRAY = '/poses', 'geometry_msgs/msg/PoseArray'
DURATIONS = {  # s, allowed range per bag
    'person_works_beside': (37.0, 43.0),
    'person_hands_over': (27.0, 33.0),
    'person_walks_past': (18.0, 22.0),
}
HEAD, TORSO, L_ELBOW, R_ELBOW, L_HAND, R_HAND = range(6)
HANDS, ELBOWS = [L_HAND, R_HAND], [L_ELBOW, R_ELBOW]
LINE_START, LINE_END = np.array([0.80, -0.40, 0.50]), np.array([0.80, 0.40, 0.50])
EPOCH_NS = 1_700_000_000 * 1_000_000_000
DT_NS = 10_000_000
DT = 0.01


@dataclass(frozen=True)
class PersonBag:
    """What a person bag holds, message by message (M messages)."""

    topics: dict  # topic -> message type
    frame_ids: set
    stamps_ns: np.ndarray  # (M,) header stamps
    log_ns: np.ndarray  # (M,) bag times
    counts: np.ndarray  # (M,) poses per message
    positions: np.ndarray  # (M, 6, 3), m; NaN where occluded and in empty messages
    orientations: np.ndarray  # (K, 4) x, y, z, w of every pose

    def grid(self):
        """Return the keypoints on the full 10 ms grid (N, 6, 3): NaN where not seen."""
        index = (self.stamps_ns - self.stamps_ns[0]) // DT_NS
        out = np.full((int(index[-1]) + 1, 6, 3), np.nan)
        out[index] = self.positions
        return out


def read_person_bag(path):
    """Read a person bag with rosbags (ROS 2 Jazzy type store)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    stamps, logs, counts, positions, orientations, frames = [], [], [], [], [], set()
    with Reader(path) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        for conn, log, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            frames.add(msg.header.frame_id)
            stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            logs.append(log)
            counts.append(len(msg.poses))
            p = np.full((6, 3), np.nan)
            for k, pose in enumerate(msg.poses[:6]):
                p[k] = pose.position.x, pose.position.y, pose.position.z
                q = pose.orientation
                orientations.append((q.x, q.y, q.z, q.w))
            positions.append(p)
    return PersonBag(topics, frames, np.array(stamps, dtype=np.int64),
                     np.array(logs, dtype=np.int64), np.array(counts), np.array(positions),
                     np.array(orientations).reshape(-1, 4))


@pytest.fixture(scope='module')
def bags():
    """Every bundled person bag, read once."""
    return {name: read_person_bag(BAGS / name) for name in DURATIONS}


def line_distance(p):
    """Return the distance of points (..., 3) to the flange line segment, m (NaN stays)."""
    d = LINE_END - LINE_START
    s = np.clip((p - LINE_START) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (LINE_START + s[..., None] * d), axis=-1)


def horizontal_line_distance(p):
    """Return the distance of points (..., 3) to the line segment in the horizontal plane."""
    return line_distance(np.concatenate([p[..., :2], np.full(p.shape[:-1] + (1,), 0.5)],
                                        axis=-1))


def runs(mask):
    """Return the (start, stop) index pairs of the runs where mask is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))


def held(x):
    """Return x with each NaN replaced by the last value before it (occlusions bridged)."""
    index = np.where(np.isfinite(x), np.arange(x.shape[0]), 0)
    return x[np.maximum.accumulate(index)]


def smoothed_velocity(track):
    """Return the SG-smoothed velocity (N, 3) of one keypoint on the grid; NaN where unknown.

    Gaps of up to 20 frames (occlusions, lost frames) are interpolated; stretches shorter
    than 0.6 s are left out.
    """
    v = np.full(track.shape, np.nan)
    seen = np.nonzero(np.isfinite(track[:, 0]))[0]
    if seen.size == 0:
        return v
    for chunk in np.split(seen, np.nonzero(np.diff(seen) > 20)[0] + 1):
        if chunk[-1] - chunk[0] < 60:
            continue
        idx = np.arange(chunk[0], chunk[-1] + 1)
        p = np.stack([np.interp(idx, chunk, track[chunk, i]) for i in range(3)], axis=1)
        v[idx] = savgol_filter(p, 31, 3, deriv=1, delta=DT, axis=0)
    return v


def speeds(bag):
    """Return the smoothed speed of every keypoint on the grid (N, 6), m/s; NaN unknown."""
    grid = bag.grid()
    return np.stack([np.linalg.norm(smoothed_velocity(grid[:, k]), axis=1)
                     for k in range(6)], axis=1)


def test_the_person_bags_are_bundled_and_small():
    """Each person bag folder holds metadata.yaml and one .mcap, each bag under 1 MB."""
    for name in DURATIONS:
        files = sorted(p.name for p in (BAGS / name).iterdir())
        assert files == sorted(['metadata.yaml', f'{name}.mcap'])
        assert sum(p.stat().st_size for p in (BAGS / name).iterdir()) < 1e6


@pytest.mark.parametrize('name', DURATIONS)
def test_topic_type_frame_and_identity_orientation(bags, name):
    """One /poses PoseArray topic in frame 'world'; every pose's orientation is identity."""
    bag = bags[name]
    assert bag.topics == {TOPIC: POSE_ARRAY}
    assert bag.frame_ids == {'world'}
    np.testing.assert_array_equal(bag.orientations, np.tile([0.0, 0.0, 0.0, 1.0],
                                                            (len(bag.orientations), 1)))


@pytest.mark.parametrize('name', DURATIONS)
def test_100hz_grid_latency_and_six_or_zero_poses(bags, name):
    """Stamps on the exact 10 ms grid from 1.7e9 s, 1-3 % lost, log = stamp + 1-10 ms."""
    bag = bags[name]
    assert bag.stamps_ns[0] == EPOCH_NS
    steps = np.diff(bag.stamps_ns)
    assert np.all(steps % DT_NS == 0) and np.all(steps > 0)
    lo, hi = DURATIONS[name]
    assert lo <= (bag.stamps_ns[-1] - bag.stamps_ns[0]) / 1e9 <= hi
    frames = int((bag.stamps_ns[-1] - bag.stamps_ns[0]) // DT_NS) + 1
    assert 0.97 * frames <= len(bag.stamps_ns) <= 0.995 * frames
    assert (steps // DT_NS - 1).max() <= 10
    latency = bag.log_ns - bag.stamps_ns
    assert latency.min() > 1_000_000 and latency.max() < 10_000_000
    assert np.all(np.diff(bag.log_ns) > 0)
    assert set(np.unique(bag.counts)) == {0, 6}
    six = bag.counts == 6
    xyz_nan = np.isnan(bag.positions[six])
    assert np.all(xyz_nan == xyz_nan[..., :1])  # x, y and z are NaN together


@pytest.mark.parametrize('name', DURATIONS)
def test_empty_arrays_outside_and_keypoints_at_the_volume_edge(bags, name):
    """Empty arrays before and after (and between the passes); keypoints appear ~3 m out.

    While the person is in the tracked volume every message has six poses (no empty one
    in between), the keypoints still outside the volume NaN.
    """
    bag = bags[name]
    six = bag.counts == 6
    assert not six[:50].any() and not six[-50:].any()
    passes = runs(six)
    assert len(passes) == (2 if name == 'person_walks_past' else 1)
    assert all(b - a > 250 for a, b in passes)
    for a, b in passes:
        torso = bag.positions[a:b, TORSO]
        radius = np.hypot(torso[:, 0], torso[:, 1])
        seen = np.nonzero(np.isfinite(radius))[0]
        assert 2.6 < radius[seen[0]] <= 3.01 and 2.6 < radius[seen[-1]] <= 3.01
        first = bag.positions[a]  # the first keypoints to appear: the rest still outside
        assert np.isnan(first[:, 0]).any()
    p = bag.positions[six]
    r = np.hypot(p[..., 0], p[..., 1])
    assert np.nanmax(r) <= 3.01  # the tracked volume
    assert np.nanmin(r) >= 0.35  # nothing of the person near the base axis


@pytest.mark.parametrize('name', DURATIONS)
def test_occluded_keypoints_in_bursts_and_single_frames(bags, name):
    """Inside the volume some keypoints are NaN: hands more than the torso, bursts of 3-15."""
    grid = bags[name].grid()
    inner = np.hypot(grid[..., 0], grid[..., 1])  # NaN where not seen
    tracked = np.isfinite(grid[:, TORSO, 0])
    frames = np.nonzero(tracked)[0]
    for k, lo, hi in ((TORSO, 0.0, 0.02), (L_HAND, 0.002, 0.10), (R_HAND, 0.002, 0.10)):
        # frames in the middle of a pass (every keypoint well inside the volume)
        middle = frames[np.nanmax(inner[frames], axis=1) < 2.7]
        hidden = np.isnan(grid[middle, k, 0]) & np.isfinite(grid[middle, TORSO, 0])
        assert lo <= hidden.mean() <= hi, (k, hidden.mean())
    hand_hidden = np.isnan(grid[:, HANDS, 0]) & tracked[:, None]
    lengths = [b - a for h in hand_hidden.T for a, b in runs(h)]
    assert 1 in lengths  # single-frame dropouts
    assert any(3 <= n <= 15 for n in lengths)  # bursts
    assert max(lengths) <= 26  # a burst next to a lost frame or two at most


@pytest.mark.parametrize('name', DURATIONS)
def test_segment_lengths_and_body_heights(bags, name):
    """Elbow-hand 0.40 m and head-torso constant within 2 cm; adult heights."""
    p = bags[name].positions[bags[name].counts == 6]
    forearm = np.linalg.norm(p[:, HANDS] - p[:, ELBOWS], axis=2)
    assert np.nanmax(np.abs(forearm - 0.40)) < 0.02
    neck = np.linalg.norm(p[:, HEAD] - p[:, TORSO], axis=1)
    assert 0.33 < np.nanmedian(neck) < 0.40
    assert np.nanmax(np.abs(neck - np.nanmedian(neck))) < 0.02
    upper = np.linalg.norm(p[:, ELBOWS] - p[:, TORSO, None], axis=2)  # shoulder in between
    assert 0.05 < np.nanmin(upper) and np.nanmax(upper) < 0.56
    reach = np.linalg.norm(p[:, HANDS] - p[:, TORSO, None], axis=2)
    assert np.nanmax(reach) < 0.96  # shoulder offset + arm length
    assert 1.62 < np.nanmax(p[:, HEAD, 2]) < 1.75  # head centre standing
    assert 1.25 < np.nanmax(p[:, TORSO, 2]) < 1.36
    assert np.nanmin(p[..., 2]) > 0.3


@pytest.mark.parametrize('name', DURATIONS)
def test_speeds_within_the_limits(bags, name):
    """Smoothed speeds: every keypoint <= 2.0 m/s (+ 5 cm/s for noise); walking speeds."""
    v = speeds(bags[name])
    assert np.nanmax(v) <= 2.05
    torso = np.nanmax(v[:, TORSO])
    if name == 'person_walks_past':
        assert 1.6 <= torso <= 2.0  # brisk walking
    else:
        assert 1.0 <= torso <= 1.45  # normal walking
        assert 0.5 <= np.nanmax(v[:, HANDS]) <= 2.0


@pytest.mark.parametrize('name', ['person_works_beside', 'person_hands_over'])
def test_the_hands_reach_the_line_the_torso_stays_back(bags, name):
    """A hand comes within 0.1 m of the flange line; the torso stays >= 0.45 m from it."""
    p = bags[name].grid()
    left, right = line_distance(p[:, HANDS]).T
    assert min(np.nanmin(left), np.nanmin(right)) < 0.1
    close = runs(np.fmin(held(left), held(right)) < 0.12)  # the nearer hand, gaps bridged
    assert np.nanmin(horizontal_line_distance(p[:, TORSO])) >= 0.45 - 0.005
    if name == 'person_hands_over':
        holds = [(b - a) * DT for a, b in close]
        assert len(holds) == 3 and min(holds) >= 1.0  # the hand held at the flange
        y = np.where(held(left) <= held(right), held(p[:, L_HAND, 1]), held(p[:, R_HAND, 1]))
        assert max(np.median(np.abs(y[a:b])) for a, b in close) < 0.15  # the line's middle
    else:
        assert len(close) >= 3


def test_walks_past_in_front_of_the_line(bags):
    """person_walks_past: the torso passes the line's front 0.5-0.8 m from it, twice."""
    p = bags['person_walks_past'].grid()
    torso = p[:, TORSO]
    front = np.abs(held(torso[:, 1])) < 0.4
    passes = runs(front)
    assert len(passes) == 2
    for a, b in passes:
        d = horizontal_line_distance(torso[a:b])
        assert 0.5 <= np.nanmin(d) and np.nanmax(d) <= 0.8
    assert np.nanmin(line_distance(p[:, HANDS])) > 0.3  # no reaching on the way past


def test_script_rebuilds_identical_person_bags(bags, tmp_path):
    """`make_bags.py --out DIR --only <the person bags>` writes the same messages again.

    Stamps, log times, pose counts and the NaN pattern are equal; positions to 1e-12 m
    (numpy's vectorised sin/cos may round the last bit differently on another CPU).
    """
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get('PYTHONPATH')])]))
    subprocess.run([sys.executable, '-B', str(BAGS / 'make_bags.py'), '--out', str(tmp_path),
                    '--only', *DURATIONS], check=True, env=env, capture_output=True)
    for name in DURATIONS:
        again = read_person_bag(tmp_path / name)
        for field in ('stamps_ns', 'log_ns', 'counts'):
            np.testing.assert_array_equal(getattr(again, field), getattr(bags[name], field))
        np.testing.assert_array_equal(np.isnan(again.positions), np.isnan(bags[name].positions))
        np.testing.assert_allclose(again.positions, bags[name].positions, rtol=0, atol=1e-12)
