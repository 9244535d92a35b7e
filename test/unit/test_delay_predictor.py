"""Tests of the delay predictor (paper Section VII-B, q_cur(t) = q_cmd(t − τ))."""

import numpy as np
import pytest

from cbf_safety.core.delay_predictor import DelayPredictor, DelayPredictorConfig
from cbf_safety.core.errors import ConfigError

TAU = 0.1       # s, the delay FANUC's servo configuration assumes
RATE = 125.0    # Hz: one command per 8 ms controller cycle
N = 6
PHASE = np.linspace(0.0, 1.5, N)
FREQ = np.linspace(0.5, 1.5, N)  # rad/s


def _q_cmd(t: float) -> np.ndarray:
    return np.sin(FREQ * t + PHASE)


def _v_cmd(t: float) -> np.ndarray:
    return FREQ * np.cos(FREQ * t + PHASE)


def _run_delayed(offset: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Predict a robot that is the command delayed by TAU (plus offset); return errors."""
    pred = DelayPredictor(DelayPredictorConfig(delay_s=TAU), N, max_rate_hz=RATE)
    errs_q, errs_v, raw_q, model_only = [], [], [], []
    for k in range(int(5.0 * RATE)):
        t = k / RATE
        pred.record_command(t, _q_cmd(t), _v_cmd(t))
        if t < TAU:
            continue  # the robot has not started to follow yet
        q_meas = _q_cmd(t - TAU) + offset
        v_meas = _v_cmd(t - TAU)
        q_pred, v_pred = pred.predict_robot(t, q_meas, v_meas)
        # At t + τ the robot is at the command sent at t (plus its offset).
        truth_q = _q_cmd(t) + offset
        errs_q.append(q_pred - truth_q)
        errs_v.append(v_pred - _v_cmd(t))
        raw_q.append(q_meas - truth_q)
        model_only.append(_q_cmd(t) - truth_q)
    return np.array(errs_q), np.array(errs_v), np.array(raw_q), np.array(model_only)


def test_prediction_matches_command_in_effect_after_delay() -> None:
    """The prediction is the position τ later to interpolation error, unlike the measurement.

    τ = 12.5 command periods, so q_cmd(t − τ) is interpolated midway between two commands:
    error ≈ (8 ms)²/8 · |q̈| ≈ 1e-5 rad. The raw measurement lags by up to ≈ τ·|q̇| = 0.15 rad.
    """
    err_q, err_v, raw, _ = _run_delayed(np.zeros(N))
    assert np.max(np.abs(err_q)) < 1e-3
    assert np.max(np.abs(err_v)) < 1e-3
    assert np.max(np.abs(raw)) > 0.1
    assert np.sqrt(np.mean(err_q ** 2)) < 0.01 * np.sqrt(np.mean(raw ** 2))


def test_offset_between_model_and_measurement_is_corrected() -> None:
    """A constant offset of the robot from the delay model is carried into the prediction."""
    offset = np.array([0.02, -0.01, 0.0, 0.05, 0.0, -0.03])
    err_q, _, _, model_only = _run_delayed(offset)
    assert np.max(np.abs(err_q)) < 1e-3
    # The pure model (q_pred = q_cmd(t)) would miss the offset entirely.
    np.testing.assert_allclose(np.abs(model_only).max(axis=0), np.abs(offset), atol=1e-12)


def test_without_history_the_measurement_is_returned() -> None:
    """No command yet (or zero delay): the prediction is the measurement."""
    pred = DelayPredictor(DelayPredictorConfig(delay_s=TAU), 2)
    q, v = pred.predict_robot(1.0, [0.1, 0.2], [0.3, 0.4])
    np.testing.assert_array_equal(q, [0.1, 0.2])
    np.testing.assert_array_equal(v, [0.3, 0.4])
    no_delay = DelayPredictor(DelayPredictorConfig(delay_s=0.0), 2)
    no_delay.record_command(0.0, [0.0, 0.0], [0.0, 0.0])
    no_delay.record_command(0.5, [1.0, 1.0], [1.0, 1.0])
    q, _ = no_delay.predict_robot(0.5, [0.1, 0.2], [0.3, 0.4])
    np.testing.assert_array_equal(q, [0.1, 0.2])
    pred.record_command(0.0, [1.0, 1.0], [0.0, 0.0])
    pred.reset()
    q, _ = pred.predict_robot(1.0, [0.1, 0.2], [0.3, 0.4])
    np.testing.assert_array_equal(q, [0.1, 0.2])


def test_history_wraps_without_losing_order() -> None:
    """After many more commands than the buffer holds, lookups still use the right ones."""
    pred = DelayPredictor(DelayPredictorConfig(delay_s=0.05), 1, max_rate_hz=100.0)
    assert pred.capacity == 7
    for k in range(1000):
        t = 0.01 * k
        pred.record_command(t, [t], [1.0])
    t = 9.99
    # Robot at the ramp delayed by 0.05 s: prediction = now.
    q, v = pred.predict_robot(t, [t - 0.05], [1.0])
    assert q[0] == pytest.approx(t, abs=1e-12)
    assert v[0] == pytest.approx(1.0, abs=1e-12)


def test_constant_velocity_obstacle_is_predicted_exactly() -> None:
    """p + v·h is the true position of a constant-velocity obstacle; a is reported as 0."""
    pred = DelayPredictor(DelayPredictorConfig(delay_s=TAU), N)
    p0, v0 = np.array([0.5, -0.2, 1.0]), np.array([0.3, 0.1, -0.4])
    p, v, a = pred.predict_obstacle(2.0, p0, v0, np.array([5.0, 5.0, 5.0]), 2.0 + TAU)
    np.testing.assert_allclose(p, p0 + v0 * TAU, atol=1e-15)
    np.testing.assert_array_equal(v, v0)
    np.testing.assert_array_equal(a, np.zeros(3))


def test_constant_acceleration_obstacle_is_predicted_exactly() -> None:
    """With use_acceleration the constant-acceleration model is exact; without, it is not."""
    p0, v0, a0 = np.array([0.5, -0.2, 1.0]), np.array([0.3, 0.1, -0.4]), np.array([2., 0, -1])
    h = 0.12
    truth_p, truth_v = p0 + v0 * h + 0.5 * a0 * h ** 2, v0 + a0 * h
    acc = DelayPredictor(DelayPredictorConfig(use_acceleration=True), N)
    p, v, a = acc.predict_obstacle(1.0, p0, v0, a0, 1.0 + h)
    np.testing.assert_allclose(p, truth_p, atol=1e-14)
    np.testing.assert_allclose(v, truth_v, atol=1e-14)
    np.testing.assert_array_equal(a, a0)
    cv = DelayPredictor(DelayPredictorConfig(use_acceleration=False), N)
    p, _, _ = cv.predict_obstacle(1.0, p0, v0, a0, 1.0 + h)
    assert np.max(np.abs(p - truth_p)) > 0.01


def test_obstacle_horizon_is_clipped() -> None:
    """Negative horizons do not extrapolate backwards; long ones stop at max_horizon_s."""
    pred = DelayPredictor(DelayPredictorConfig(max_horizon_s=0.2), N)
    p0, v0 = np.zeros(3), np.array([1.0, 0.0, 0.0])
    p, _, _ = pred.predict_obstacle(1.0, p0, v0, np.zeros(3), 0.5)
    np.testing.assert_array_equal(p, p0)
    p, _, _ = pred.predict_obstacle(1.0, p0, v0, np.zeros(3), 3.0)
    np.testing.assert_allclose(p, [0.2, 0.0, 0.0])


def test_bad_inputs_raise() -> None:
    """Out-of-order commands, wrong shapes and NaN raise ValueError."""
    pred = DelayPredictor(DelayPredictorConfig(), 2)
    pred.record_command(0.0, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        pred.record_command(0.0, [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        pred.record_command(1.0, [0.0, 0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        pred.record_command(1.0, [np.nan, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        pred.predict_robot(1.0, [0.0], [0.0, 0.0])
    with pytest.raises(ValueError):
        pred.predict_obstacle(1.0, np.zeros(3), np.zeros(2), np.zeros(3), 1.1)


@pytest.mark.parametrize('kwargs, name', [
    ({'delay_s': -0.1}, 'delay_s'), ({'delay_s': float('nan')}, 'delay_s'),
    ({'max_horizon_s': -1.0}, 'max_horizon_s'), ({'use_acceleration': 'yes'}, 'use_acceleration'),
])
def test_bad_config_raises(kwargs: dict, name: str) -> None:
    """Out-of-range configuration values raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=name):
        DelayPredictorConfig(**kwargs)


@pytest.mark.parametrize('n_joints, rate, name', [
    (0, 100.0, 'n_joints'), (2.5, 100.0, 'n_joints'), (6, 0.0, 'max_rate_hz'),
])
def test_bad_constructor_arguments_raise(n_joints: int, rate: float, name: str) -> None:
    """n_joints and max_rate_hz are checked at construction."""
    with pytest.raises(ConfigError, match=name):
        DelayPredictor(DelayPredictorConfig(), n_joints, max_rate_hz=rate)
