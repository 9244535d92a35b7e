"""Tests of the causal Savitzky–Golay differentiator (paper Section VII-A)."""

import numpy as np
import pytest

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.savitzky_golay import KinematicEstimate, SavitzkyGolayDifferentiator

PERIOD = 0.01  # the 100 Hz of the motion-capture system, Section VII-A
AMP = np.array([0.3, 0.2, 0.1])            # m
OMEGA = 2.0 * np.pi * np.array([0.5, 0.3, 0.7])  # rad/s: a hand moving a box around


def _sine(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    phase = np.outer(t, OMEGA)
    return (AMP * np.sin(phase), AMP * OMEGA * np.cos(phase), -AMP * OMEGA ** 2 * np.sin(phase))


def _run(flt: SavitzkyGolayDifferentiator, t: np.ndarray,
         x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    est = [flt.update(ti, xi) for ti, xi in zip(t, x)]
    return (np.array([e.position for e in est]), np.array([e.velocity for e in est]),
            np.array([e.acceleration for e in est]))


def _rms(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(x ** 2, axis=0))


def _quadratic(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c0, c1, c2 = np.array([0.5, -0.2, 1.0]), np.array([0.3, 1.1, -0.4]), np.array([-2.0, 0.7, 3.0])
    tt = t[:, None]
    return c0 + c1 * tt + c2 * tt ** 2, c1 + 2 * c2 * tt + 0 * tt, 2 * c2 + 0 * tt


def test_noisy_sine_errors_are_bounded() -> None:
    """1 mm noise at 100 Hz, window 13, order 2: smoothing, and bounded derivative errors.

    Measured (seed 0): position error RMS 0.68-0.75 mm against 1.0 mm noise; velocity error
    RMS 0.026-0.030 m/s (max 0.095); acceleration error RMS 0.42-0.60 m/s² (max 1.7). The
    noise gains of the causal coefficients predict 0.72 mm, 0.028 m/s and 0.45 m/s².
    """
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 10.0, PERIOD)
    p, v, a = _sine(t)
    noise = rng.normal(0.0, 1e-3, p.shape)
    pe, ve, ae = _run(SavitzkyGolayDifferentiator(13, 2, 3, PERIOD), t, p + noise)
    full = slice(13, None)
    assert np.all(_rms(pe[full] - p[full]) < 0.85 * _rms(noise[full]))
    assert np.all(_rms(ve[full] - v[full]) < 0.04)
    assert np.all(np.abs(ve[full] - v[full]).max(axis=0) < 0.13)
    assert np.all(_rms(ae[full] - a[full]) < 0.8)
    assert np.all(np.abs(ae[full] - a[full]).max(axis=0) < 2.5)
    # Far better than a backward difference of the raw samples (noise RMS √2·σ/T ≈ 0.14 m/s).
    fd = np.diff(p + noise, axis=0) / PERIOD
    assert np.all(_rms(ve[full] - v[full]) < 0.4 * _rms(fd[full.start:] - v[full.start + 1:]))


def test_noiseless_quadratic_is_differentiated_exactly() -> None:
    """A second-order polynomial is reproduced exactly, acceleration included."""
    t = 2.0 + np.arange(40) * PERIOD
    p, v, a = _quadratic(t)
    flt = SavitzkyGolayDifferentiator(13, 2, 3, PERIOD)
    pe, ve, ae = _run(flt, t, p)
    # Exact from the third sample on: before the window is full a lower count is fitted at
    # full order as soon as there are polyorder + 1 samples.
    np.testing.assert_allclose(pe[2:], p[2:], atol=1e-9)
    np.testing.assert_allclose(ve[2:], v[2:], atol=1e-9)
    np.testing.assert_allclose(ae[2:], a[2:], atol=1e-9)
    assert flt.ready


def test_dropped_sample_still_gives_exact_derivatives() -> None:
    """An occluded frame (one 2-period gap in the window) is fitted on the actual stamps."""
    t_all = 1.0 + np.arange(30) * PERIOD
    t = np.delete(t_all, 24)  # frame 24 was not published; the newest is frame 29
    p, v, a = _quadratic(t)
    flt = SavitzkyGolayDifferentiator(13, 2, 3, PERIOD)
    pe, ve, ae = _run(flt, t, p)
    np.testing.assert_allclose(pe[-1], p[-1], atol=1e-9)
    np.testing.assert_allclose(ve[-1], v[-1], atol=1e-9)
    np.testing.assert_allclose(ae[-1], a[-1], atol=1e-9)
    # The uniform coefficients, applied as if no frame were missing, would be wrong: the test
    # above can fail.
    uniform = SavitzkyGolayDifferentiator(13, 2, 3, PERIOD)._coeffs[13] @ p[-13:]
    assert np.max(np.abs(uniform[1] - v[-1])) > 0.05
    assert np.max(np.abs(uniform[2] - a[-1])) > 0.5


def test_estimate_is_causal() -> None:
    """The estimate at a stamp depends on no later sample."""
    rng = np.random.default_rng(1)
    t = np.arange(50) * PERIOD
    x = rng.normal(size=(50, 3))
    flt = SavitzkyGolayDifferentiator(13, 2, 3, PERIOD)
    first = [flt.update(ti, xi) for ti, xi in zip(t[:30], x[:30])][-1]
    flt.reset()
    x_changed_future = x.copy()
    x_changed_future[30:] += 100.0
    again = [flt.update(ti, xi) for ti, xi in zip(t, x_changed_future)][29]
    for name in ('position', 'velocity', 'acceleration'):
        np.testing.assert_array_equal(getattr(first, name), getattr(again, name))
    assert first.stamp_s == again.stamp_s == t[29]


def test_startup_uses_what_there_is() -> None:
    """One sample: zero derivatives; two: a line; ready only once the window is full."""
    flt = SavitzkyGolayDifferentiator(5, 2, 2, PERIOD)
    e1 = flt.update(0.0, [1.0, 2.0])
    assert isinstance(e1, KinematicEstimate)
    np.testing.assert_array_equal(e1.position, [1.0, 2.0])
    np.testing.assert_array_equal(e1.velocity, [0.0, 0.0])
    np.testing.assert_array_equal(e1.acceleration, [0.0, 0.0])
    e2 = flt.update(PERIOD, [1.1, 1.8])
    np.testing.assert_allclose(e2.velocity, [10.0, -20.0])
    np.testing.assert_array_equal(e2.acceleration, [0.0, 0.0])
    for k in range(2, 4):
        flt.update(k * PERIOD, [0.0, 0.0])
        assert not flt.ready
    flt.update(4 * PERIOD, [0.0, 0.0])
    assert flt.ready
    flt.reset()
    assert not flt.ready


def test_first_order_filter_has_zero_acceleration() -> None:
    """polyorder 1 estimates a slope; acceleration stays zero."""
    t = np.arange(20) * PERIOD
    flt = SavitzkyGolayDifferentiator(7, 1, 1, PERIOD)
    for ti in t:
        est = flt.update(ti, [3.0 * ti ** 2])
    assert est.acceleration[0] == 0.0
    assert est.velocity[0] == pytest.approx(6.0 * t[-1], rel=0.2)


def test_bad_samples_raise_and_leave_state_unchanged() -> None:
    """Out-of-order stamps and non-finite samples raise ValueError and are not stored."""
    flt = SavitzkyGolayDifferentiator(5, 2, 3, PERIOD)
    flt.update(0.0, [0.0, 0.0, 0.0])
    flt.update(PERIOD, [1.0, 1.0, 1.0])
    with pytest.raises(ValueError):
        flt.update(PERIOD, [2.0, 2.0, 2.0])
    with pytest.raises(ValueError):
        flt.update(0.5 * PERIOD, [2.0, 2.0, 2.0])
    with pytest.raises(ValueError):
        flt.update(2 * PERIOD, [np.nan, 0.0, 0.0])
    with pytest.raises(ValueError):
        flt.update(2 * PERIOD, [0.0, 0.0])
    with pytest.raises(ValueError):
        flt.update(float('inf'), [0.0, 0.0, 0.0])
    est = flt.update(2 * PERIOD, [2.0, 2.0, 2.0])
    np.testing.assert_allclose(est.velocity, [100.0] * 3)
    np.testing.assert_allclose(est.acceleration, [0.0] * 3, atol=1e-9)


@pytest.mark.parametrize('kwargs', [
    {'window': 1}, {'window': 3, 'polyorder': 3}, {'polyorder': 0}, {'window': 5.0},
    {'dim': 0}, {'period_s': 0.0}, {'period_s': float('nan')}, {'spacing_tolerance': -0.1},
    {'spacing_tolerance': 1.0}, {'polyorder': True},
])
def test_bad_arguments_raise_config_error(kwargs: dict) -> None:
    """Each out-of-range constructor argument raises ConfigError naming it."""
    with pytest.raises(ConfigError, match=next(iter(kwargs))):
        SavitzkyGolayDifferentiator(**kwargs)
