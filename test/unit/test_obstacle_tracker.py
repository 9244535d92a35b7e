"""The obstacle tracker (Section VII-A): validation, Savitzky-Golay estimates, staleness."""

import numpy as np
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.obstacle_tracker import (REJECTION_REASONS, ObstacleTracker,
                                              ObstacleTrackerConfig)

CONFIG = ObstacleTrackerConfig()  # 100 Hz, stale after 0.2 s, at most 3 m/s, 5 m workspace
PERIOD = CONFIG.period_s
T0 = 1_700_000_000.0
VELOCITY = np.array([-0.5, 0.2, 0.0])


def _position(t: float) -> np.ndarray:
    return np.array([1.2, -0.1, 0.8]) + VELOCITY * (t - T0)


def _fed(samples: int = 20) -> tuple[ObstacleTracker, float]:
    """A tracker fed ``samples`` samples of a box moving at 0.54 m/s; returns it, last stamp."""
    tracker = ObstacleTracker(CONFIG, ['box'])
    t = T0
    for i in range(samples):
        t = T0 + i * PERIOD
        assert tracker.add_sample('box', t, _position(t), now_s=t + 0.004) is None
    return tracker, t


def _same(a, b) -> None:
    assert a.stamp_s == b.stamp_s
    for field in ('position', 'velocity', 'acceleration'):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))


def test_clean_track_gives_position_and_velocity() -> None:
    """Accepted samples of a uniform motion: position and velocity estimates of it."""
    tracker, t = _fed()
    estimate = tracker.estimate('box', t + 0.004)
    assert estimate is not None and estimate.stamp_s == t
    np.testing.assert_allclose(estimate.position, _position(t), atol=1e-6)  # 1e9 s stamps
    np.testing.assert_allclose(estimate.velocity, VELOCITY, atol=1e-4)
    np.testing.assert_allclose(estimate.acceleration, 0.0, atol=1e-4)
    assert tracker.accepted == 20 and sum(tracker.rejected.values()) == 0
    assert tracker.rejection_rate == 0.0


def _bad_samples(t: float) -> list[tuple[str, float, object]]:
    """(reason, stamp, position) of one bad sample of each kind after a last sample at t."""
    nxt = t + PERIOD
    return [
        ('non_finite', nxt, [np.nan, 0.0, 1.0]),
        ('non_finite', nxt, [1.0, np.inf, 1.0]),
        ('non_finite', np.nan, _position(nxt)),
        ('non_finite', nxt, [1.0, 0.0]),
        ('out_of_workspace', nxt, [10.0, 0.0, 0.0]),
        ('jump', nxt, _position(nxt) + [0.0, 0.0, 0.1]),  # 10 m/s for one period
        ('stamp_not_increasing', t, _position(t) + 0.001),  # duplicate stamp
        ('stamp_not_increasing', t - 0.05, _position(t - 0.05)),  # backwards
        ('stamp_too_close', t + 1e-6, _position(t) + 0.005),  # a re-sent frame, 1 µs later
        ('stamp_in_future', t + 0.5, _position(t + 0.5)),
    ]


@pytest.mark.parametrize('index', range(10))
def test_each_rejection_is_counted_and_leaves_no_trace(index: int) -> None:
    """A rejected sample is counted by reason and changes neither the estimate nor the filter."""
    tracker, t = _fed()
    twin, _ = _fed()
    reason, stamp, position = _bad_samples(t)[index]
    before = tracker.estimate('box', t + 0.004)
    assert tracker.add_sample('box', stamp, position, now_s=t + 0.004) == reason
    assert dict(tracker.rejected) == {reason: 1}
    assert tracker.accepted == 20
    _same(tracker.estimate('box', t + 0.004), before)
    # The next good sample gives exactly what a tracker that never saw the bad one gives.
    nxt = t + PERIOD
    assert tracker.add_sample('box', nxt, _position(nxt), now_s=nxt + 0.004) is None
    twin.add_sample('box', nxt, _position(nxt), now_s=nxt + 0.004)
    _same(tracker.estimate('box', nxt), twin.estimate('box', nxt))


def test_every_reason_is_known_and_the_rate_counts_them_all() -> None:
    """All reasons of REJECTION_REASONS occur; rejection_rate = rejected / all samples."""
    tracker, t = _fed()
    for reason, stamp, position in _bad_samples(t):
        assert tracker.add_sample('box', stamp, position, now_s=t + 0.004) == reason
    assert set(tracker.rejected) == set(REJECTION_REASONS)
    assert sum(tracker.rejected.values()) == 10
    assert tracker.rejection_rate == pytest.approx(10 / 30)


def test_jump_limit_scales_with_the_time_since_the_last_sample() -> None:
    """0.25 m in 0.1 s (2.5 m/s, an occlusion) is a person moving; 0.25 m in 10 ms is not."""
    tracker, t = _fed()
    far = _position(t) + [0.0, 0.25, 0.0]
    assert tracker.add_sample('box', t + PERIOD, far) == 'jump'
    assert tracker.add_sample('box', t + 0.1, far) is None


def test_stale_after_timeout_and_restarted_by_fresh_samples() -> None:
    """No sample for stale_timeout: no estimate; samples after the gap start a new filter."""
    tracker, t = _fed()
    assert tracker.estimate('box', t + 0.9 * CONFIG.stale_timeout_s) is not None
    assert tracker.estimate('box', t + 1.1 * CONFIG.stale_timeout_s) is None
    assert tracker.estimates(t + 1.1 * CONFIG.stale_timeout_s) == {'box': None}
    # It reappears 1 m away after 0.5 s (too far for the jump test, but the old position is
    # stale) and stands still there: the estimates ignore the old window.
    fresh = ObstacleTracker(CONFIG, ['box'])
    start = t + 0.5
    here = np.array([0.5, 0.6, 1.0])
    for i in range(5):
        stamp = start + i * PERIOD
        assert tracker.add_sample('box', stamp, here, now_s=stamp) is None
        fresh.add_sample('box', stamp, here, now_s=stamp)
        estimate = tracker.estimate('box', stamp)
        _same(estimate, fresh.estimate('box', stamp))
        np.testing.assert_allclose(estimate.position, here, atol=1e-12)
        np.testing.assert_allclose(estimate.velocity, 0.0, atol=1e-9)


def test_obstacles_are_tracked_independently() -> None:
    """Two names: each has its own filter, staleness and jump reference."""
    tracker = ObstacleTracker(CONFIG, ['a', 'b'])
    for i in range(10):
        t = T0 + i * PERIOD
        tracker.add_sample('a', t, [1.0, 0.0, 1.0])
        if i < 3:
            tracker.add_sample('b', t, [-1.0, 0.0, 1.0])
    now = T0 + 9 * PERIOD + 0.15
    estimates = tracker.estimates(now)
    assert estimates['a'] is not None and estimates['b'] is None
    np.testing.assert_allclose(estimates['a'].position, [1.0, 0.0, 1.0])
    with pytest.raises(ConfigError, match='unknown obstacle'):
        tracker.add_sample('c', now, [0.0, 0.0, 1.0])


@pytest.mark.parametrize('kwargs, name', [
    ({'window': 1}, 'window'),
    ({'window': 5, 'polyorder': 5}, 'polyorder'),
    ({'stale_timeout_s': 0.0}, 'stale_timeout_s'),
    ({'max_speed': np.nan}, 'max_speed'),
    ({'workspace_radius_m': -1.0}, 'workspace_radius_m'),
    ({'period_s': np.inf}, 'period_s'),
])
def test_bad_config_raises(kwargs, name) -> None:
    """Bad tracker parameters raise ConfigError naming the value."""
    with pytest.raises(ConfigError, match=name):
        ObstacleTrackerConfig(**kwargs)


def test_bad_names_raise() -> None:
    """The obstacle names must be unique and not empty (a tracker may start with none)."""
    for names in (['a', 'a'], ['']):
        with pytest.raises(ConfigError, match='names'):
            ObstacleTracker(CONFIG, names)
    assert ObstacleTracker(CONFIG, []).report(1.0).names == []


def test_a_frame_resent_microseconds_later_cannot_fake_a_velocity() -> None:
    """Two samples in the window, the second 1 µs after the first and 5 mm away: refused, so
    the estimate never reads 5 km/s; the next frame a period later is used."""
    tracker = ObstacleTracker(CONFIG, ['box'])
    here = np.array([0.5, 0.6, 1.0])
    assert tracker.add_sample('box', 10.0, here) is None
    assert tracker.add_sample('box', 10.0 + 1e-6, here + 0.005) == 'stamp_too_close'
    assert np.linalg.norm(tracker.estimate('box', 10.001).velocity) == 0.0
    assert tracker.add_sample('box', 10.0 + PERIOD, here + 0.001) is None
    assert np.linalg.norm(tracker.estimate('box', 10.011).velocity) < 0.2


# --------------------------------------------------------------------------------------------
# Fast and reappearing obstacles, outliers, two sources, confirmation, the report
# --------------------------------------------------------------------------------------------

NOISE_M = 0.001
START = np.array([1.0, 0.0, 0.8])
AWAY = np.array([0.0, 1.0, 0.0])


def _standing(rng: np.random.Generator, samples: int = 30) -> tuple[ObstacleTracker, float]:
    """A tracker that has followed a box standing at START (1 mm noise); returns it, last t."""
    tracker = ObstacleTracker(CONFIG, ['box'])
    t = T0
    for i in range(samples):
        t = T0 + i * PERIOD
        assert tracker.add_sample('box', t, START + rng.normal(0.0, NOISE_M, 3), t) is None
    return tracker, t


def _points(report, status_name: str) -> list[int]:
    return [i for i, name in enumerate(report.names) if name == status_name]


def _mover(tracker, rng, t_first, speed, offset=0.0, samples=12):
    """Feed a mover along AWAY from START + offset·AWAY at ``speed``; yield per sample."""
    for k in range(1, samples + 1):
        t = t_first + (k - 1) * PERIOD
        truth = START + AWAY * (offset + speed * (t - t_first + PERIOD))
        reason = tracker.add_sample('box', t, truth + rng.normal(0.0, NOISE_M, 3), t)
        yield k, t, truth, reason, tracker.report(t)


@pytest.mark.parametrize('speed', [5.0, 10.0])
def test_a_mover_faster_than_max_speed_is_reacquired_at_its_third_sample(speed) -> None:
    """A standing box starts at 5 or 10 m/s (faster than max_speed, 3 m/s): the first two
    samples fail the gate and are reported as unconfirmed points where they are; the third
    restarts the track, confirmed from the 10th sample with the velocity within 0.15 m/s."""
    rng = np.random.default_rng(int(speed))
    tracker, t = _standing(rng)
    for k, stamp, truth, reason, report in _mover(tracker, rng, t + PERIOD, speed):
        assert report.names, 'never silence'
        assert report.stamp_s == stamp
        if k < 3:
            assert reason == 'jump' and tracker.reacquisitions == 0
            [i] = _points(report, 'box#unconfirmed')
            np.testing.assert_allclose(report.positions[i], truth, atol=0.005)
            assert not report.velocities[i].any() and not report.accelerations[i].any()
            assert _points(report, 'box'), 'the old track is still reported'
        elif k < CONFIG.confirm_samples:
            assert reason is None and tracker.reacquisitions == 1
            assert report.names == ['box#unconfirmed']
        else:
            assert report.names == ['box']
            np.testing.assert_allclose(report.positions[0], truth, atol=0.005)
            assert np.linalg.norm(report.velocities[0] - AWAY * speed) < 0.15
    assert tracker.rejected['jump'] == 2 and tracker.conflicts == 0


@pytest.mark.parametrize('speed', [2.0, 5.0, 10.0])
def test_a_mover_stepping_out_of_an_occlusion_is_reacquired(speed) -> None:
    """Hidden for 50 ms, the box reappears 0.5 m away moving at 2, 5 or 10 m/s: unconfirmed
    from its first sample, tracked again at the 3rd, confirmed at the 10th."""
    rng = np.random.default_rng(int(speed) + 100)
    tracker, t = _standing(rng)
    for k, stamp, truth, reason, report in _mover(tracker, rng, t + 0.05, speed, offset=0.5,
                                                  samples=30):
        assert report.names
        if k < 3:
            assert reason == 'jump' and 'box#unconfirmed' in report.names
        else:
            assert reason is None
            assert tracker.reacquisitions == 1
        if k >= CONFIG.confirm_samples:
            assert report.names == ['box']
            assert np.linalg.norm(report.velocities[0] - AWAY * speed) < 0.15
            np.testing.assert_allclose(report.positions[0], truth, atol=0.005)
    assert tracker.rejected['jump'] == 2  # the rest, 10 m/s included, passes the prediction


def test_a_tracked_fast_mover_stays_tracked_through_the_prediction() -> None:
    """At 10 m/s each frame is 10 cm from the last (the last-sample test allows 4 cm): the
    constant-velocity prediction accepts it. The old tracker refused every one of them."""
    rng = np.random.default_rng(7)
    tracker, t = _standing(rng)
    reasons = [r for *_, r, _ in _mover(tracker, rng, t + PERIOD, 10.0, samples=40)]
    assert reasons[:2] == ['jump', 'jump'] and all(r is None for r in reasons[2:])


def test_a_box_reappearing_a_metre_away_replaces_the_old_track() -> None:
    """Hidden 0.1 s (within stale_timeout), it reappears 1 m away and stands there: three
    samples restart the track there; the old position is no longer reported."""
    rng = np.random.default_rng(3)
    tracker, t = _standing(rng)
    there = START + AWAY
    for k in range(1, 12):
        stamp = t + 0.1 + (k - 1) * PERIOD
        reason = tracker.add_sample('box', stamp, there + rng.normal(0.0, NOISE_M, 3), stamp)
        report = tracker.report(stamp)
        assert reason == ('jump' if k < 3 else None)
        if k >= 3:
            assert len(report.names) == 1
            np.testing.assert_allclose(report.positions[0], there, atol=0.003)
            assert np.linalg.norm(report.velocities[0]) < 0.15
    assert report.names == ['box'] and tracker.reacquisitions == 1


def test_an_isolated_outlier_is_refused_and_dismissed() -> None:
    """One frame 0.3 m off the track: refused (jump), reported as an unconfirmed point at rest
    for that frame and the next, dismissed after the track accepted 2 more; the estimates are
    those of a tracker that never saw it."""
    tracker, t = _fed()
    twin, _ = _fed()
    bad = t + PERIOD
    outlier = _position(bad) + [0.3, 0.0, 0.0]
    assert tracker.add_sample('box', bad, outlier, bad) == 'jump'
    report = tracker.report(bad)
    assert report.names == ['box', 'box#unconfirmed']
    np.testing.assert_allclose(report.positions[1], outlier)
    np.testing.assert_array_equal(report.velocities[1], 0.0)
    for k in range(2, 8):
        stamp = t + k * PERIOD
        assert tracker.add_sample('box', stamp, _position(stamp), stamp) is None
        twin.add_sample('box', stamp, _position(stamp), stamp)
        _same(tracker.estimate('box', stamp), twin.estimate('box', stamp))
        names = tracker.report(stamp).names
        assert names == (['box', 'box#unconfirmed'] if k == 2 else ['box']), k
    assert tracker.dismissed == 1 and tracker.reacquisitions == 0 and tracker.conflicts == 0
    assert tracker.rejected == {'jump': 1}


def test_two_outliers_or_three_scattered_ones_never_take_the_track() -> None:
    """Two bad frames in a row, or three that lie on no constant-velocity line: refused, the
    track goes on (a stream needs 3 candidates on a line within 1 cm)."""
    for offsets in ([[0.3, 0, 0], [0.3, 0.01, 0]],
                    [[0.3, 0, 0], [-0.2, 0.1, 0], [0.0, 0.3, 0.2]]):
        tracker, t = _fed()
        for k, offset in enumerate(offsets, start=1):
            stamp = t + k * PERIOD
            assert tracker.add_sample('box', stamp, _position(stamp) + offset, stamp) == 'jump'
        for k in range(len(offsets) + 1, len(offsets) + 5):
            stamp = t + k * PERIOD
            assert tracker.add_sample('box', stamp, _position(stamp), stamp) is None
        assert tracker.reacquisitions == 0 and tracker.conflicts == 0
        assert tracker.report(stamp).names == ['box']


def _two_sources(tracker, t_first, frames, second, rng, phase=0.005, twin=None):
    """The true box (VELOCITY track) and, ``phase`` later each frame, ``second(t)``.

    Yields the stamp of each frame's last sample; ``twin`` gets the true box's samples only.
    """
    for i in range(frames):
        t = t_first + i * PERIOD
        first = _position(t) + rng.normal(0, NOISE_M, 3)
        assert tracker.add_sample('box', t, first, t) is None
        if twin is not None:
            twin.add_sample('box', t, first, t)
        if second is None:
            yield t
            continue
        s = t + phase
        assert tracker.add_sample('box', s, second(s) + rng.normal(0, NOISE_M, 3), s) == 'jump'
        yield s


@pytest.mark.parametrize('moving', [False, True])
def test_an_interleaved_second_source_is_a_conflict_while_it_lasts(moving) -> None:
    """A second source 0.5 m away (standing, or walking at 1 m/s) interleaved with the true
    one: from its 3rd sample both are reported, it as ``box#conflict`` with its own motion (a
    line fit through its samples), and the track
    keeps following the first source exactly; 0.2 s after it stops, the conflict is over."""
    rng = np.random.default_rng(11)
    tracker, t = _fed()
    twin, _ = _fed()

    def second(s: float) -> np.ndarray:
        return np.array([1.2, 0.4, 0.8]) + (np.array([1.0, 0.0, 0.0]) * (s - t) if moving
                                            else 0.0)

    for i, now in enumerate(_two_sources(tracker, t + PERIOD, 30, second, rng, twin=twin)):
        report = tracker.report(now)
        if i < 2:
            assert report.names == ['box', 'box#unconfirmed'] and tracker.conflict('box', now) \
                is None
        else:
            assert report.names == ['box', 'box#conflict'], i
            assert tracker.conflict('box', now) == 'two inconsistent streams'
            np.testing.assert_allclose(report.positions[1], second(now), atol=0.005)
            # Its motion from a line through its samples: the walker's 1 m/s along x.
            expected = np.array([1.0, 0.0, 0.0]) if moving else np.zeros(3)
            np.testing.assert_allclose(report.velocities[1], expected, atol=0.35 if i < 5
                                       else 0.15)
        _same(tracker.estimate('box', now), twin.estimate('box', now))
        np.testing.assert_allclose(tracker.estimate('box', now).position,
                                   _position(now - 0.005), atol=0.003)
    assert tracker.conflicts == 1 and tracker.reacquisitions == 0
    # The second source stops; the first goes on. The conflict lasts stale_timeout more.
    last_second = now
    for now in _two_sources(tracker, now + PERIOD - 0.005, 30, None, rng):
        over = now - last_second > CONFIG.stale_timeout_s
        assert (tracker.conflict('box', now) is None) == over
        assert tracker.report(now).names == (['box'] if over else ['box', 'box#conflict'])
    assert tracker.report(now).names == ['box'] and tracker.conflicts == 1


def test_a_second_conflict_after_a_pause_is_a_new_episode() -> None:
    """Conflicts are counted by episode: the same second source back after 0.5 s: 2."""
    rng = np.random.default_rng(12)
    tracker, t = _fed()
    here = np.array([1.2, 0.4, 0.8])
    for now in _two_sources(tracker, t + PERIOD, 10, lambda s: here, rng):
        pass
    for now in _two_sources(tracker, now + PERIOD - 0.005, 50, None, rng):
        pass
    for now in _two_sources(tracker, now + PERIOD - 0.005, 10, lambda s: here, rng):
        pass
    assert tracker.conflicts == 2 and tracker.conflict('box', now) is not None


def test_when_the_first_source_stops_the_second_takes_the_track() -> None:
    """Two interleaved sources, then the tracked one falls silent: three samples of the other
    with nothing accepted meanwhile (here its last interleaved one and two more) re-acquire
    it, and the conflict is over."""
    rng = np.random.default_rng(13)
    tracker, t = _fed()
    here = np.array([1.2, 0.4, 0.8])
    for now in _two_sources(tracker, t + PERIOD, 10, lambda s: here, rng):
        pass
    assert tracker.conflict('box', now) is not None
    reasons = []
    for k in range(1, 6):
        stamp = now + k * PERIOD
        reasons.append(tracker.add_sample('box', stamp, here + rng.normal(0, NOISE_M, 3),
                                          stamp))
    assert reasons == ['jump', None, None, None, None]
    assert tracker.reacquisitions == 1 and tracker.conflict('box', stamp) is None
    report = tracker.report(stamp)
    assert report.names == ['box#unconfirmed']
    np.testing.assert_allclose(report.positions[0], here, atol=0.003)


def test_several_publishers_make_every_point_of_the_input_a_conflict() -> None:
    """The node says the input has 2 publishers: every point of it is ``#conflict`` until it
    says 1 again; each such episode is counted once."""
    tracker, t = _fed()
    tracker.set_publishers('box', 2)
    tracker.set_publishers('box', 2)
    assert tracker.report(t).names == ['box#conflict']
    assert tracker.conflict('box', t) == '2 publishers'
    assert tracker.add_sample('box', t + PERIOD, _position(t) + [0.3, 0, 0], t + PERIOD) \
        == 'jump'
    assert tracker.report(t + PERIOD).names == ['box#conflict', 'box#conflict']
    rng = np.random.default_rng(14)
    for now in _two_sources(tracker, t + 2 * PERIOD, 5, lambda s: _position(t) + [0.3, 0, 0],
                            rng):
        pass
    assert tracker.conflict_reasons('box', now) == ['2 publishers', 'two inconsistent streams']
    assert tracker.conflict('box', now) == '2 publishers; two inconsistent streams'
    tracker.set_publishers('box', 1)
    assert tracker.report(now).names == ['box', 'box#conflict']
    assert tracker.conflict('box', now + CONFIG.stale_timeout_s + 0.001) is None
    assert tracker.publisher_conflicts == 1


@pytest.mark.parametrize('gap', [0.0, 0.5])
def test_a_started_or_restarted_track_is_unconfirmed_until_it_has_ten_samples(gap) -> None:
    """First samples, or samples after a stale gap: ``box#unconfirmed`` for 9 samples with a
    straight-line velocity and no acceleration (the Savitzky-Golay acceleration of 3 samples
    at 1 mm noise is ±25 m/s²), then ``box`` with the Savitzky-Golay estimate."""
    rng = np.random.default_rng(5)
    tracker = ObstacleTracker(CONFIG, ['box'])
    start = T0
    if gap:
        tracker, t = _fed()
        start = t + gap
    for k in range(1, 16):
        t = start + (k - 1) * PERIOD
        assert tracker.add_sample('box', t, _position(t) + rng.normal(0, NOISE_M, 3), t) is None
        report = tracker.report(t)
        assert tracker.confirmed('box', t) == (k >= CONFIG.confirm_samples)
        if k < CONFIG.confirm_samples:
            assert report.names == ['box#unconfirmed']
            np.testing.assert_array_equal(report.accelerations[0], 0.0)
            if k >= 3:
                assert np.linalg.norm(report.velocities[0] - VELOCITY) < 0.25
        else:
            estimate = tracker.estimate('box', t)
            assert report.names == ['box']
            np.testing.assert_array_equal(report.velocities[0], estimate.velocity)
            np.testing.assert_array_equal(report.accelerations[0], estimate.acceleration)
            assert np.linalg.norm(estimate.velocity - VELOCITY) < 0.15


def test_stale_points_are_left_out_of_the_report() -> None:
    """Track, pending candidate and conflict point each leave the report stale_timeout after
    their stamp; with nothing fresh the report is empty and stamped now."""
    rng = np.random.default_rng(8)
    tracker, t = _fed()
    here = np.array([1.2, 0.4, 0.8])
    for now in _two_sources(tracker, t + PERIOD, 5, lambda s: here, rng):
        pass
    late = now + 0.01
    assert tracker.add_sample('box', late, [-1.0, -1.0, 0.5], late) == 'jump'
    assert tracker.report(late).names == ['box', 'box#unconfirmed', 'box#conflict']
    stale = CONFIG.stale_timeout_s
    track_stale = now - 0.005 + stale + 0.001  # the true box's last sample, 5 ms before
    assert tracker.report(track_stale).names == ['box#unconfirmed', 'box#conflict']
    assert tracker.report(now + stale + 0.001).names == ['box#unconfirmed']
    assert tracker.report(late + stale - 0.001).names == ['box#unconfirmed']
    report = tracker.report(late + stale + 0.001)
    assert report.names == [] and report.stamp_s == late + stale + 0.001
    assert report.positions.shape == report.velocities.shape == (0, 3)


def test_the_report_carries_every_point_to_the_newest_stamp() -> None:
    """Two obstacles: one stamp, the newest sample's; the other is moved on at its velocity
    (what the node's _align predictor did), its acceleration kept."""
    tracker = ObstacleTracker(CONFIG, ['a', 'b'])
    for i in range(20):
        t = T0 + i * PERIOD
        tracker.add_sample('a', t, _position(t), t)
        tracker.add_sample('b', t + 0.004, [0.5, 0.5, 1.0], t + 0.004)
    report = tracker.report(t + 0.004)
    assert report.names == ['a', 'b'] and report.stamp_s == t + 0.004
    a = tracker.estimate('a', t)
    np.testing.assert_allclose(report.positions[0], a.position + 0.004 * a.velocity,
                               atol=1e-6)  # 1e9 s stamps
    np.testing.assert_array_equal(report.velocities[0], a.velocity)
    np.testing.assert_array_equal(report.accelerations[0], a.acceleration)
    np.testing.assert_allclose(report.positions[1], [0.5, 0.5, 1.0], atol=1e-9)


def test_reported_says_whether_the_report_changed() -> None:
    """Accepted or a candidate: reported; refused outright or by its stamp: not."""
    tracker, t = _fed()
    assert tracker.reported
    assert tracker.add_sample('box', t, _position(t)) == 'stamp_not_increasing'
    assert not tracker.reported
    assert tracker.add_sample('box', t + PERIOD, [np.nan, 0, 0]) == 'non_finite'
    assert not tracker.reported
    assert tracker.add_sample('box', t + PERIOD, _position(t) + [0.3, 0, 0]) == 'jump'
    assert tracker.reported


@pytest.mark.parametrize('kwargs, name', [
    ({'reacquire_samples': 2}, 'reacquire_samples'),
    ({'reacquire_samples': 3.0}, 'reacquire_samples'),
    ({'confirm_samples': 0}, 'confirm_samples'),
    ({'confirm_samples': True}, 'confirm_samples'),
    ({'dismiss_after': 0}, 'dismiss_after'),
    ({'stream_tolerance_m': 0.0}, 'stream_tolerance_m'),
    ({'stream_tolerance_m': np.nan}, 'stream_tolerance_m'),
])
def test_bad_new_config_raises(kwargs, name) -> None:
    """The re-acquisition and confirmation settings are checked too."""
    with pytest.raises(ConfigError, match=name):
        ObstacleTrackerConfig(**kwargs)


@pytest.mark.filterwarnings('ignore::RuntimeWarning')
@pytest.mark.filterwarnings('ignore::numpy.exceptions.RankWarning')
def test_hostile_sequences_keep_the_report_finite_and_every_sample_counted() -> None:
    """Random mixes of plausible, jumping, repeated, backward and non-finite samples on two
    obstacles: no exception, every sample counted once, every reported number finite."""
    rng = np.random.default_rng(2024)
    wild = [np.nan, np.inf, -np.inf, 1e300, 0.0, 5e-324]
    for _ in range(40):
        tracker = ObstacleTracker(CONFIG, ['a', 'b'])
        stamp, position = 1.7e9, rng.uniform(-2, 2, 3)
        for count in range(1, 150):
            stamp += float(rng.choice([0.0, -0.01, 0.01, 0.01, 0.01, 0.002, 0.3, 1e-9]))
            position = position + rng.normal(0.0, rng.choice([0.001, 0.05, 0.5]), 3)
            sample = position if rng.random() < 0.9 else rng.choice(wild, 3)
            when = stamp if rng.random() < 0.95 else float(rng.choice(wild))
            name = 'a' if rng.random() < 0.7 else 'b'
            tracker.add_sample(name, when, sample, now_s=stamp)
            assert tracker.accepted + sum(tracker.rejected.values()) == count
            report = tracker.report(stamp)
            assert len(report.names) == report.positions.shape[0]
            for values in (report.positions, report.velocities, report.accelerations):
                assert np.isfinite(values).all()
            assert np.isfinite(report.stamp_s)
