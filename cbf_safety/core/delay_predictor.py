"""Compensation of the fixed command delay of a position-streamed robot (paper Section VII-B).

Section VII-B models the robot with its embedded controller as a pure delay between command
and motion, ``q_cur(t) = q_cmd(t − τ)``, and mitigates it with "a simple predictor [18]". A
command computed at time ``t`` takes effect at ``t + τ``; at that moment the robot will be at
``q_cmd(t)``, the last command already sent. The safety filter must therefore reason about the
robot (and the obstacle) at ``t + τ``, not at ``t``.

Robot prediction, in Smith-predictor form: instead of trusting the delay model alone, the
prediction is anchored on the measurement and only the motion still "in flight" is added::

    q_pred(t + τ) = q_meas(t) + (q_cmd(t) − q_cmd(t − τ)),
    v_pred(t + τ) = v_meas(t) + (v_cmd(t) − v_cmd(t − τ)).

If the delay model is exact, ``q_meas(t) = q_cmd(t − τ)`` and the prediction is ``q_cmd(t)``;
a constant offset between model and robot (tracking error, calibration) is carried through
instead of being ignored. ``q_cmd(t − τ)`` is interpolated linearly from a bounded history of
sent commands.

Obstacle prediction: an estimate (position, velocity, acceleration at its stamp, for example
from :class:`cbf_safety.core.savitzky_golay.SavitzkyGolayDifferentiator`) is extrapolated to
the stamp at which the command takes effect, at constant velocity or constant acceleration.
"""

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import ArrayLike

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import all_finite


@dataclass(frozen=True)
class DelayPredictorConfig:
    """Parameters of :class:`DelayPredictor`.

    Attributes:
        delay_s: The fixed delay τ between a command and the robot reaching it [s]
            (``q_cur(t) = q_cmd(t − τ)``, Section VII-B). 0 disables the robot prediction.
            FANUC's own servo configuration assumes 0.1 s command latency.
        use_acceleration: Extrapolate obstacles at constant acceleration (``p + v h + a h²/2``)
            instead of constant velocity. Acceleration estimates from 100 Hz positions are
            noisy, so the default is constant velocity.
        max_horizon_s: Longest obstacle extrapolation [s]; longer horizons are clipped (an
            old estimate is not extrapolated indefinitely).

    Raises:
        ConfigError: If a value is out of range.
    """

    delay_s: float = 0.1
    use_acceleration: bool = False
    max_horizon_s: float = 0.5

    def __post_init__(self) -> None:
        if not (isinstance(self.delay_s, (int, float)) and math.isfinite(self.delay_s)
                and self.delay_s >= 0.0):
            raise ConfigError(f'delay_s must be a non-negative number of seconds, '
                              f'got {self.delay_s!r}')
        if not isinstance(self.use_acceleration, (bool, np.bool_)):
            raise ConfigError(f'use_acceleration must be a bool, got {self.use_acceleration!r}')
        if not (isinstance(self.max_horizon_s, (int, float)) and math.isfinite(self.max_horizon_s)
                and self.max_horizon_s >= 0.0):
            raise ConfigError(f'max_horizon_s must be a non-negative number of seconds, '
                              f'got {self.max_horizon_s!r}')


#: Longest obstacle extrapolation beyond the delay, s: the default obstacle timeout of the
#: safety filter (older predictions stop the robot anyway).
EXTRA_HORIZON_S = 0.25


def pipeline_config(delay_s: float, use_acceleration: bool) -> DelayPredictorConfig:
    """Return the ``delay_predictor`` node's configuration (the offline loop's too).

    The horizon is max(0.5, τ + :data:`EXTRA_HORIZON_S`) s.
    """
    return DelayPredictorConfig(delay_s=float(delay_s), use_acceleration=bool(use_acceleration),
                                max_horizon_s=max(0.5, float(delay_s) + EXTRA_HORIZON_S))


class DelayPredictor:
    """Predicts robot and obstacle states at the moment a command takes effect (Sec. VII-B).

    Call :meth:`record_command` with every command sent to the robot, and
    :meth:`predict_robot` with every joint measurement. The command history is a ring buffer
    allocated once, sized for ``delay_s`` at ``max_rate_hz`` (plus two bracketing entries):
    if commands come faster, the oldest are overwritten and ``q_cmd(t − τ)`` falls back to the
    oldest command still held.

    Args:
        config: Delay and obstacle extrapolation settings.
        n_joints: Number of joints of a command.
        max_rate_hz: Highest command rate the history must cover [Hz].

    Raises:
        ConfigError: If ``n_joints`` or ``max_rate_hz`` is out of range.
    """

    def __init__(self, config: DelayPredictorConfig, n_joints: int,
                 max_rate_hz: float = 1000.0) -> None:
        if not isinstance(config, DelayPredictorConfig):
            raise ConfigError(f'config must be a DelayPredictorConfig, got {config!r}')
        if isinstance(n_joints, bool) or not isinstance(n_joints, (int, np.integer)) \
                or n_joints < 1:
            raise ConfigError(f'n_joints must be a positive integer, got {n_joints!r}')
        if not (math.isfinite(max_rate_hz) and max_rate_hz > 0.0):
            raise ConfigError(f'max_rate_hz must be a positive rate, got {max_rate_hz!r}')
        self._config = config
        self._n = int(n_joints)
        self._capacity = int(math.ceil(config.delay_s * max_rate_hz)) + 2
        # Written twice (at i and i + capacity): the history is one contiguous, chronological
        # slice ending at head + capacity, so lookups need neither copies nor np.roll.
        self._stamps = np.zeros(2 * self._capacity)
        # q and v side by side in one row, so one interpolation serves both.
        self._qv = np.zeros((2 * self._capacity, 2 * self._n))
        self._head = 0
        self._count = 0
        self._last_stamp = -math.inf

    @property
    def config(self) -> DelayPredictorConfig:
        """The configuration given at construction."""
        return self._config

    @property
    def capacity(self) -> int:
        """Number of commands the history holds."""
        return self._capacity

    def reset(self) -> None:
        """Forget the command history (for example when the robot was re-enabled)."""
        self._head = 0
        self._count = 0
        self._last_stamp = -math.inf

    def record_command(self, stamp_s: float, q_cmd: ArrayLike, v_cmd: ArrayLike) -> None:
        """Store a command at the stamp it was sent.

        Args:
            stamp_s: Send time [s]; strictly after the previous command's.
            q_cmd: Commanded joint positions, shape ``(n_joints,)`` [rad].
            v_cmd: Commanded joint velocities, shape ``(n_joints,)`` [rad/s].

        Raises:
            ValueError: On a stamp not after the previous one, a wrong shape or a non-finite
                value; the history is then unchanged.
        """
        stamp = float(stamp_s)
        if not math.isfinite(stamp) or stamp <= self._last_stamp:
            raise ValueError(f'command stamp {stamp_s!r} s must be finite and after the '
                             f'previous one {self._last_stamp!r} s')
        q = self._vector(q_cmd, 'q_cmd')
        v = self._vector(v_cmd, 'v_cmd')
        c = self._capacity
        i = self._head
        self._stamps[i] = self._stamps[i + c] = stamp
        row = self._qv[i]
        row[:self._n] = q
        row[self._n:] = v
        self._qv[i + c] = row
        self._head = (i + 1) % c
        self._count = min(self._count + 1, c)
        self._last_stamp = stamp

    def predict_robot(self, stamp_s: float, q_meas: ArrayLike,
                      v_meas: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Predict the joint state at ``stamp_s + delay_s`` from a measurement at ``stamp_s``.

        ``q_pred = q_meas + q_cmd(t) − q_cmd(t − τ)`` and likewise for the velocity, with the
        command history interpolated linearly (and held at its ends).

        Args:
            stamp_s: Stamp of the measurement [s].
            q_meas: Measured joint positions, shape ``(n_joints,)`` [rad].
            v_meas: Measured (or estimated) joint velocities, shape ``(n_joints,)`` [rad/s].

        Returns:
            ``(q_pred, v_pred)`` [rad, rad/s]; the measurement itself while no command has
            been recorded.

        Raises:
            ValueError: On a wrong shape or a non-finite value.
        """
        q = self._vector(q_meas, 'q_meas')
        v = self._vector(v_meas, 'v_meas')
        stamp = float(stamp_s)
        if not math.isfinite(stamp):
            raise ValueError(f'measurement stamp must be finite, got {stamp_s!r}')
        if self._count == 0 or self._config.delay_s == 0.0:
            return q.copy(), v.copy()
        # [q | v] of the measurement plus the in-flight motion, both rows in one array.
        qv = np.concatenate((q, v))
        qv += self._command_at(stamp) - self._command_at(stamp - self._config.delay_s)
        return qv[:self._n], qv[self._n:]

    def predict_obstacle(self, stamp_s: float, position: ArrayLike, velocity: ArrayLike,
                         acceleration: ArrayLike,
                         target_stamp_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Extrapolate an obstacle estimate to ``target_stamp_s``.

        With ``h = clip(target_stamp_s − stamp_s, 0, max_horizon_s)``: constant velocity gives
        ``(p + v h, v, 0)``; with ``use_acceleration``, ``(p + v h + a h²/2, v + a h, a)``.

        Args:
            stamp_s: Stamp of the estimate [s].
            position: Obstacle position, shape ``(3,)`` or any shape [m].
            velocity: Obstacle velocity, same shape [m/s].
            acceleration: Obstacle acceleration, same shape [m/s²].
            target_stamp_s: Stamp to predict at [s], usually ``now + delay_s``.

        Returns:
            ``(position, velocity, acceleration)`` at the target stamp. The acceleration is
            zero under the constant-velocity model, consistent with the extrapolation.

        Raises:
            ValueError: On mismatched shapes or non-finite values.
        """
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        a = np.asarray(acceleration, dtype=float)
        if not (p.shape == v.shape == a.shape):
            raise ValueError(f'position, velocity and acceleration shapes differ: '
                             f'{p.shape}, {v.shape}, {a.shape}')
        if not (all_finite(p) and all_finite(v) and all_finite(a)
                and math.isfinite(stamp_s) and math.isfinite(target_stamp_s)):
            raise ValueError('obstacle estimate or stamps have a non-finite value')
        h = min(max(float(target_stamp_s) - float(stamp_s), 0.0), self._config.max_horizon_s)
        if self._config.use_acceleration:
            return p + v * h + 0.5 * a * h * h, v + a * h, a.copy()
        return p + v * h, v.copy(), np.zeros_like(a)

    def _vector(self, value: ArrayLike, name: str) -> np.ndarray:
        x = np.asarray(value, dtype=float)
        if x.shape != (self._n,):
            raise ValueError(f'{name} must have shape ({self._n},), got {x.shape}')
        if not all_finite(x):
            raise ValueError(f'{name} has a non-finite entry: {x}')
        return x

    def _command_at(self, stamp: float) -> np.ndarray:
        """Linearly interpolated command [q | v] at ``stamp``, held at the history's ends."""
        end = self._head + self._capacity
        start = end - self._count
        stamps = self._stamps[start:end]
        k = int(stamps.searchsorted(stamp, side='right'))
        qv = self._qv
        if k == 0:
            return qv[start]
        if k == self._count:
            return qv[end - 1]
        t0, t1 = stamps[k - 1], stamps[k]
        w = (stamp - t0) / (t1 - t0)
        i = start + k - 1
        return qv[i] + w * (qv[i + 1] - qv[i])
