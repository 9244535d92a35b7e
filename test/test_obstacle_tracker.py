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
    """The obstacle names must be unique and there must be at least one."""
    for names in ([], ['a', 'a']):
        with pytest.raises(ConfigError, match='names'):
            ObstacleTracker(CONFIG, names)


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
