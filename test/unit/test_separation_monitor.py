"""ISO/TS 15066 speed and separation monitoring on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.separation_monitor import (SeparationMonitor, SeparationMonitorConfig,
                                                pair_separations, protective_separation,
                                                speed_scale)

# T_r 0.1 s, T_s 0.25 s, C 0, Z_d 0.02 m, Z_r 0.01 m: far from the robot (S ≥ 0.5 m)
# A = 1.6 · 0.35 + 0.03 = 0.59 m; near it A = 2.0 · 0.35 + 0.03 = 0.73 m; B = 0.1 + 0.125 s.
CONFIG = SeparationMonitorConfig(reaction_time_s=0.1, stopping_time_s=0.25)


def test_the_protective_separation_distance_adds_its_terms():
    """S_p = v_h (T_r + T_s) + v_r T_r + v_r T_s / 2 + C + Z_d + Z_r, v_h by ISO 13855."""
    assert protective_separation(CONFIG, 0.0, 1.0) == pytest.approx(0.59)
    assert protective_separation(CONFIG, 1.0, 1.0) == pytest.approx(0.59 + 0.1 + 0.125)
    assert protective_separation(CONFIG, 1.0, 0.4) == pytest.approx(0.73 + 0.225)
    assert protective_separation(CONFIG, -1.0, 1.0) == pytest.approx(0.59)  # moving apart
    with_c = SeparationMonitorConfig(0.1, 0.25, intrusion_distance_m=0.2)
    assert protective_separation(with_c, 0.0, 1.0) == pytest.approx(0.79)


@pytest.mark.parametrize('separation, speed, scale', [
    (1.0, 0.25, 1.0),             # S_p(0.25) = 0.646 m < 1 m: full speed
    (0.6, 1.0, 0.01 / 0.225),     # 1 cm of slack over B = 0.225 s: 4.4 % of 1 m/s
    (0.55, 0.0, 0.0),             # inside A = 0.59 m: protective stop even at rest
    (0.4, -1.0, 0.0),             # near (A = 0.73 m) and moving apart: still a stop
    (0.8, -0.5, 1.0),             # moving apart with S ≥ A: no limit
])
def test_the_speed_scale_keeps_the_separation(separation, speed, scale):
    """s = clip((S − A) / (B v_r), 0, 1) for one pair."""
    assert speed_scale(CONFIG, [separation], [speed]) == pytest.approx(scale)
    if 0.0 < scale < 1.0:  # at that speed the separation is exactly S_p
        assert protective_separation(CONFIG, scale * speed, separation) == \
            pytest.approx(separation)


def test_the_tightest_pair_sets_the_scale_and_no_pair_means_no_limit():
    assert speed_scale(CONFIG, [1.0, 0.7, 0.9], [1.0, 0.5, 2.0]) == pytest.approx(
        min(0.41 / 0.225, 0.11 / (0.225 * 0.5), 0.31 / (0.225 * 2.0), 1.0))
    assert speed_scale(CONFIG, [], []) == 1.0


def test_pairs_measure_surface_distance_and_the_speed_toward_the_person():
    """A robot point at the origin (r 0.1 m) moving +x at 1 m/s; person points (r 0.05 m)
    ahead, beside and behind it."""
    separation, speed = pair_separations(
        [[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [0.1],
        [[1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [-0.5, 0.0, 0.0]], [0.05, 0.05, 0.05])
    np.testing.assert_allclose(separation, [[0.85, 1.85, 0.35]])
    np.testing.assert_allclose(speed, [[1.0, 0.0, -1.0]], atol=1e-15)


def test_times_from_the_robots_limits():
    """T_r = sensing + one period + τ; T_s = q̇_max / q̈_max (the experiment's 2 / 8 rad/s²)."""
    config = SeparationMonitorConfig.from_limits(0.1, 0.008, 0.004, 2.0, 8.0)
    assert config.reaction_time_s == pytest.approx(0.112)
    assert config.stopping_time_s == pytest.approx(0.25)


@pytest.mark.parametrize('field', ['reaction_time_s', 'intrusion_distance_m',
                                   'human_speed_m_s'])
def test_a_negative_or_non_finite_parameter_is_refused_by_name(field):
    values = dict(reaction_time_s=0.1, stopping_time_s=0.25)
    for bad in (-0.1, float('nan')):
        with pytest.raises(ConfigError, match=field):
            SeparationMonitorConfig(**{**values, field: bad})


def test_a_link_capsule_is_measured_at_its_point_nearest_the_person():
    """Two 0.1 m spheres 1 m apart and the capsule between them; a person point 1 m off the
    link's middle, the link moving toward it at 1 m/s.

    Capsule: S = 1 − 0.2 = 0.8 m, v_r = 1 m/s, s = (0.8 − 0.59)/(0.225 · 1) = 0.9333.
    Spheres alone: S = √1.25 − 0.2 = 0.918 m, v_r = 1/√1.25 = 0.894 m/s, s = 1 (no limit).
    """
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    velocities = np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    person, radius = np.array([[0.5, 1.0, 0.0]]), [0.1]
    spheres = SeparationMonitor(CONFIG, [0.1, 0.1])
    capsule = SeparationMonitor(CONFIG, [0.1, 0.1], [[0, 1]], [0.1])
    assert spheres.scale(points, velocities, person, radius) == 1.0
    assert capsule.scale(points, velocities, person, radius) == pytest.approx(0.21 / 0.225)
    # Moving apart: no limit. At rest: S = 0.6 m ≥ A = 0.59 m moves, S = 0.55 m stops (the
    # spheres alone would see S = √0.8125 − 0.2 = 0.70 m and let it move).
    assert capsule.scale(points, -velocities, person, radius) == 1.0
    at_rest = np.zeros_like(velocities)
    assert capsule.scale(points, at_rest, [[0.5, 0.8, 0.0]], radius) == 1.0
    assert capsule.scale(points, at_rest, [[0.5, 0.75, 0.0]], radius) == 0.0
    assert spheres.scale(points, at_rest, [[0.5, 0.75, 0.0]], radius) == 1.0
    assert capsule.scale(points, velocities, np.zeros((0, 3)), []) == 1.0  # nobody in view
