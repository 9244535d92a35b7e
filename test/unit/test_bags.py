"""The bundled obstacle bags: format, rate, occlusions, noise, human speeds, the scenarios."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from scipy.signal import savgol_filter

from cbf_safety.experiment.bag_io import list_topics, read_obstacle_recording

ROOT = Path(__file__).resolve().parents[2]
BAGS = ROOT / 'bags'
TS = 'geometry_msgs/msg/TransformStamped'
DURATIONS = {  # s, allowed range per bag
    'walk_around': (45.0, 55.0),
    'approach_retreat': (27.0, 33.0),
    'cross_path': (22.0, 28.0),
    'static_block': (22.0, 28.0),
}
LINE_START, LINE_END = np.array([0.80, -0.40, 0.50]), np.array([0.80, 0.40, 0.50])
DT = 0.01


def load_make_bags():
    """Import bags/make_bags.py (a script, not a package module) without writing .pyc."""
    spec = importlib.util.spec_from_file_location('make_bags', BAGS / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    sys.modules['make_bags'] = module  # dataclasses look their module up there
    old, sys.dont_write_bytecode = sys.dont_write_bytecode, True
    try:
        spec.loader.exec_module(module)
    finally:
        sys.dont_write_bytecode = old
    return module


@pytest.fixture(scope='module')
def recs():
    """Every bundled bag, read once."""
    return {name: read_obstacle_recording(BAGS / name) for name in DURATIONS}


def smooth(rec):
    """Positions and velocities on the full 100 Hz grid (gaps interpolated), SG-smoothed."""
    t = np.arange(rec.stamps_s[0], rec.stamps_s[-1] + DT / 2, DT)
    p = np.stack([np.interp(t, rec.stamps_s, rec.positions[:, i]) for i in range(3)], axis=1)
    p_s = savgol_filter(p, 31, 3, axis=0)
    v = savgol_filter(p, 31, 3, deriv=1, delta=DT, axis=0)
    return t - t[0], p_s, v


def line_distance(p):
    """Distance of points (N, 3) to the nominal line segment, m."""
    d = LINE_END - LINE_START
    s = np.clip((p - LINE_START) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (LINE_START + s[:, None] * d), axis=1)


def episodes(mask):
    """(start, stop) index pairs of the runs where mask is True."""
    edges = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]))


def test_the_four_bags_are_bundled_and_small():
    """Each bag folder holds metadata.yaml and one .mcap; a few MB in all."""
    total = 0
    for name in DURATIONS:
        files = sorted(p.name for p in (BAGS / name).iterdir())
        assert files == sorted(['metadata.yaml', f'{name}.mcap'])
        total += sum(p.stat().st_size for p in (BAGS / name).iterdir())
    assert total < 3e6


@pytest.mark.parametrize('name', DURATIONS)
def test_topic_type_frames_and_orientation(name):
    """One /vicon/box/box TransformStamped topic, world -> vicon/box/box, unit quaternions."""
    assert list_topics(BAGS / name) == {'/vicon/box/box': TS}
    store = get_typestore(Stores.ROS2_JAZZY)
    norms = []
    with Reader(BAGS / name) as reader:
        for k, (conn, _, raw) in enumerate(reader.messages()):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            assert msg.header.frame_id == 'world' and msg.child_frame_id == 'vicon/box/box'
            r = msg.transform.rotation
            norms.append(np.sqrt(r.x**2 + r.y**2 + r.z**2 + r.w**2))
            if k >= 200:
                break
    np.testing.assert_allclose(norms, 1.0, atol=1e-9)


@pytest.mark.parametrize('name', DURATIONS)
def test_100hz_with_some_occluded_frames_and_duration(recs, name):
    """10 ms grid from 1.7e9 s, 1-3 % of frames missing, some bursts of 3-10 frames."""
    rec = recs[name]
    lo, hi = DURATIONS[name]
    assert lo <= rec.duration_s <= hi
    assert rec.stamps_s[0] == pytest.approx(1.7e9, abs=1e-6)
    steps = np.diff(rec.stamps_s) / DT
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)  # on the 100 Hz grid
    assert np.median(steps) == pytest.approx(1.0)
    frames = int(round(rec.duration_s / DT)) + 1
    assert 0.97 * frames <= len(rec) <= 0.995 * frames
    missing_runs = np.round(steps).astype(int) - 1
    assert (missing_runs == 1).sum() >= 5  # single drops
    assert 1 <= (missing_runs >= 3).sum() <= 8  # bursts
    assert missing_runs.max() <= 10
    latency = rec.log_stamps_s - rec.stamps_s
    assert latency.min() > 0.001 and latency.max() < 0.010
    assert np.all(np.diff(rec.log_stamps_s) > 0)


@pytest.mark.parametrize('name', DURATIONS)
def test_noise_is_about_one_millimetre(recs, name):
    """Second differences of consecutive frames: sigma = MAD-std / sqrt(6) ~ 1 mm per axis."""
    rec = recs[name]
    consecutive = np.nonzero(np.diff(np.round(rec.stamps_s / DT)) == 1)[0]
    triples = consecutive[np.isin(consecutive + 1, consecutive)]
    d2 = rec.positions[triples + 2] - 2 * rec.positions[triples + 1] + rec.positions[triples]
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    sigma = 1.4826 * mad / np.sqrt(6.0)
    assert np.all((sigma > 0.0008) & (sigma < 0.0012)), sigma


@pytest.mark.parametrize('name', DURATIONS)
def test_human_speeds_and_outside_the_base_cylinder(recs, name):
    """Peak speed <= 1.05 m/s (smoothed); every frame >= 0.45 m from the base axis."""
    rec = recs[name]
    _, _, v = smooth(rec)
    speed = np.linalg.norm(v, axis=1)
    assert 0.3 < speed.max() <= 1.05
    assert np.hypot(rec.positions[:, 0], rec.positions[:, 1]).min() >= 0.45
    assert 0.2 <= rec.positions[:, 2].min() and rec.positions[:, 2].max() <= 1.6
    assert np.all(np.isfinite(rec.positions)) and not np.any(np.all(rec.positions == 0, axis=1))


def test_static_block_holds_still_on_the_line(recs):
    """static_block: >= 9.5 s within 5 mm of one point near (0.80, 0, 0.50); noise only there."""
    rec = recs['static_block']
    near = np.linalg.norm(rec.positions - [0.80, 0.0, 0.50], axis=1) < 0.05
    centre = np.median(rec.positions[near], axis=0)
    assert np.linalg.norm(centre - [0.80, 0.0, 0.50]) < 0.03
    hold = np.linalg.norm(rec.positions - centre, axis=1) < 0.005
    start, stop = max(episodes(hold), key=lambda e: e[1] - e[0])
    assert rec.stamps_s[stop - 1] - rec.stamps_s[start] >= 9.5
    std = rec.positions[start:stop].std(axis=0)
    assert np.all((std > 0.0008) & (std < 0.0012)), std
    assert line_distance(centre[None])[0] < 0.05


def test_approach_retreat_reaches_the_line_at_increasing_speeds(recs):
    """approach_retreat: >= 5 approaches ending within 0.1 m of the line, 0.3 ... 1 m/s."""
    t, p, v = smooth(recs['approach_retreat'])
    dist = line_distance(p)
    close = episodes(dist < 0.1)
    assert len(close) >= 5
    assert np.all(dist[:100] > 0.4) and np.all(dist[-100:] > 0.4)  # starts and ends away
    closing = -np.gradient(dist, DT)  # speed toward the line
    peaks = [closing[max(0, a - 400):a].max() for a, _ in close]  # the approach before each
    assert min(peaks) < 0.4 and max(peaks) > 0.9
    assert max(peaks) <= np.linalg.norm(v, axis=1).max() + 0.01
    assert all(b - a > 20 for a, b in close)  # it stays there a moment, then retreats


def test_cross_path_crosses_the_line_region_repeatedly(recs):
    """cross_path: the box passes x = 0.80 inside the line's region (|y| <= 0.4, z 0.4-0.6)."""
    _, p, _ = smooth(recs['cross_path'])
    side = np.sign(p[:, 0] - 0.80)
    k = np.nonzero(side[1:] != side[:-1])[0]
    inside = (np.abs(p[k, 1]) <= 0.4) & (np.abs(p[k, 2] - 0.50) <= 0.1)
    assert inside.sum() >= 5


def test_walk_around_goes_around_the_front_and_to_the_arm(recs):
    """walk_around: azimuth from < -45 deg to > +45 deg; >= 3 approaches within 0.15 m."""
    _, p, _ = smooth(recs['walk_around'])
    azimuth = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    assert azimuth.min() < -45 and azimuth.max() > 45
    dist = line_distance(p)
    assert len(episodes(dist < 0.15)) >= 3
    assert len(episodes(dist > 0.5)) >= 4  # and away again in between


def test_script_rebuilds_identical_bags(recs, tmp_path):
    """`bags/make_bags.py` (seeded) writes the same stamps again, and the same positions to
    1e-12 m: numpy's vectorised sin/cos may round the last bit differently on another CPU
    (seen: 115 of 14754 coordinates 1 ulp apart on another machine of the same kind)."""
    make_bags = load_make_bags()
    for name in DURATIONS:
        make_bags.build(name, tmp_path)
        again = read_obstacle_recording(tmp_path / name)
        for field in ('stamps_s', 'log_stamps_s'):
            np.testing.assert_array_equal(getattr(again, field), getattr(recs[name], field))
        np.testing.assert_allclose(again.positions, recs[name].positions, rtol=0, atol=1e-12)
