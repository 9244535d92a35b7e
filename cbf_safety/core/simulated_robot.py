"""Simulated robots: a pure delay line (Section VII-B) and Lagrangian dynamics (Section VI-A).

:class:`DelayLineRobot` is the idealised industrial position interface of Section VII-B: the
embedded controller tracks the streamed joint positions perfectly, but late,
``q_cur(t) = q_cmd(t − τ)``.

:class:`DynamicRobot` is the simulation of Section VI-A: the full Euler–Lagrange dynamics of
eq. (13), ``D(q) q̈ + C(q, q̇) q̇ + G(q) = u``, computed with Pinocchio, driven by the
proportional velocity loop of Section VI-B, ``u = −K_vel (q̇ − q̇_d)``, that an embedded
controller is assumed to run. By default the loop also compensates gravity,
``u = −K_vel (q̇ − q̇_d) + G(q)``, as industrial controllers do. Then the closed loop is
``D q̈ + C q̇ = −K_vel (q̇ − q̇_d)`` and the time derivative of the energy barrier of eq. (14)
loses its gravity term: the constraint of eq. (15) must be used *without* ``Gᵀ q̇``. Without
gravity compensation eq. (15) applies as printed, and the robot sags by ``K_vel⁻¹ G(q)`` in
velocity.
"""

import math
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
import scipy.linalg

from cbf_safety.core.errors import ConfigError
from cbf_safety.core.validation import all_finite

_STAMP_TOLERANCE_S = 1e-9  # float rounding of t − τ must not hide a command due exactly then


def _vector(value: ArrayLike, n: int, name: str, copy: bool = True) -> np.ndarray:
    x = np.array(value, dtype=float) if copy else np.asarray(value, dtype=float)
    if x.shape != (n,):
        raise ValueError(f'{name} must have shape ({n},), got {x.shape}')
    if not all_finite(x):
        raise ValueError(f'{name} has a non-finite entry: {x}')
    return x


class DelayLineRobot:
    """A robot whose joints are the streamed command, delayed: ``q_cur(t) = q_cmd(t − τ)``.

    The state at time ``t`` is the latest command whose stamp is ``≤ t − τ`` (zero-order
    hold, as a controller holds its last position between and after commands). Before any
    command has taken effect the robot is at ``q0`` at rest. When the stream stops — no newer
    command arrived within ``hold_timeout_s`` of the last one taking effect — the robot holds
    the last position at zero velocity.

    Commands are kept in a ring buffer allocated once, sized for ``delay_s`` at
    ``max_rate_hz``.

    Args:
        delay_s: The delay τ [s], ``≥ 0``.
        q0: Initial joint positions [rad], shape ``(n,)``.
        max_rate_hz: Highest command rate [Hz] the history must cover.
        hold_timeout_s: Time after the last command takes effect at which the robot is taken
            to have stopped [s]. None (default): 1.5 times the interval between the last two
            commands (one late cycle), or at once if there was only one command.

    Raises:
        ConfigError: If an argument is out of range.
    """

    def __init__(self, delay_s: float, q0: ArrayLike, max_rate_hz: float = 1000.0, *,
                 hold_timeout_s: float | None = None) -> None:
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ConfigError(f'delay_s must be a non-negative number of seconds, got {delay_s}')
        if not (math.isfinite(max_rate_hz) and max_rate_hz > 0.0):
            raise ConfigError(f'max_rate_hz must be a positive rate, got {max_rate_hz}')
        if hold_timeout_s is not None and not (math.isfinite(hold_timeout_s)
                                               and hold_timeout_s >= 0.0):
            raise ConfigError(f'hold_timeout_s must be None or >= 0 s, got {hold_timeout_s}')
        q_init = np.array(q0, dtype=float)
        if q_init.ndim != 1 or q_init.size == 0 or not np.all(np.isfinite(q_init)):
            raise ConfigError(f'q0 must be a non-empty finite vector, got {q0!r}')
        self._delay = float(delay_s)
        self._hold_timeout = hold_timeout_s
        self._q0 = q_init
        self._n = q_init.size
        self._capacity = int(math.ceil(self._delay * max_rate_hz)) + 2
        self._stamps = np.zeros(2 * self._capacity)
        # q and v side by side in one row (one copy per state query), as views _q and _v.
        self._qv = np.zeros((2 * self._capacity, 2 * self._n))
        self._q = self._qv[:, :self._n]
        self._v = self._qv[:, self._n:]
        self._head = 0
        self._count = 0
        self._total = 0
        self._last_stamp = -math.inf

    @property
    def n(self) -> int:
        """Number of joints."""
        return self._n

    @property
    def delay_s(self) -> float:
        """The delay τ [s]."""
        return self._delay

    def command(self, stamp_s: float, q_cmd: ArrayLike, v_cmd: ArrayLike | None = None) -> None:
        """Stream one position command.

        Args:
            stamp_s: Send time [s], strictly after the previous command's.
            q_cmd: Commanded joint positions [rad], shape ``(n,)``.
            v_cmd: Commanded joint velocities [rad/s]. None: the backward difference to the
                previous command (zero for the first), as a position-only interface implies.

        Raises:
            ValueError: On a stamp not after the previous one, a wrong shape or a non-finite
                value.
        """
        stamp = float(stamp_s)
        if not math.isfinite(stamp) or stamp <= self._last_stamp:
            raise ValueError(f'command stamp {stamp_s!r} s must be finite and after the '
                             f'previous one {self._last_stamp!r} s')
        q = _vector(q_cmd, self._n, 'q_cmd', copy=False)  # copied into the history below
        if v_cmd is not None:
            v = _vector(v_cmd, self._n, 'v_cmd', copy=False)
        elif self._count:
            newest = (self._head - 1) % self._capacity
            v = (q - self._q[newest]) / (stamp - self._stamps[newest])
        else:
            v = np.zeros(self._n)
        c, i = self._capacity, self._head
        self._stamps[i] = self._stamps[i + c] = stamp
        row = self._qv[i]
        row[:self._n] = q
        row[self._n:] = v
        self._qv[i + c] = row
        self._head = (i + 1) % c
        self._count = min(self._count + 1, c)
        self._total += 1
        self._last_stamp = stamp

    def state(self, stamp_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities the robot is at at time ``stamp_s``.

        Args:
            stamp_s: Query time [s].

        Returns:
            ``(q, v)`` [rad, rad/s], new arrays.

        Raises:
            ValueError: If the command in effect at ``stamp_s`` was already overwritten in the
                history (commands came faster than ``max_rate_hz``).
        """
        effective = float(stamp_s) - self._delay
        # At epoch stamps (~1.7e9 s) a float64 step is 2.4e-7 s: the tolerance must exceed it.
        effective += max(_STAMP_TOLERANCE_S, 8.0 * math.ulp(effective))
        end = self._head + self._capacity
        start = end - self._count
        k = int(self._stamps[start:end].searchsorted(effective, side='right'))
        if k == 0:
            if self._total > self._count:
                raise ValueError(f'the command in effect at {stamp_s} s is no longer held: '
                                 f'commands came faster than max_rate_hz')
            return self._q0.copy(), np.zeros(self._n)
        i = start + k - 1
        qv = self._qv[i].copy()
        q, v = qv[:self._n], qv[self._n:]
        if k == self._count:  # no newer command: has the stream stopped?
            timeout = self._hold_timeout
            if timeout is None:
                timeout = 1.5 * (self._stamps[i] - self._stamps[i - 1]) if k >= 2 else 0.0
            if effective - self._stamps[i] > timeout + _STAMP_TOLERANCE_S:
                v[:] = 0.0
        return q, v


class DynamicsModel(Protocol):
    """What :class:`DynamicRobot` needs of a robot model (``RobotModel`` provides it)."""

    n: int

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia D(q) of eq. (13) [kg m²]."""

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalized gravity torques G(q) of eq. (13) [N m]."""

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations of eq. (13) for torques ``tau`` [rad/s²]."""


def _gain_matrix(k_vel: ArrayLike, n: int) -> np.ndarray:
    k = np.array(k_vel, dtype=float)
    if k.ndim == 0:
        k = float(k) * np.eye(n)
    elif k.shape == (n,):
        k = np.diag(k)
    elif k.shape != (n, n):
        raise ConfigError(f'k_vel must be a scalar, ({n},) or ({n}, {n}), got shape {k.shape}')
    if not np.all(np.isfinite(k)):
        raise ConfigError(f'k_vel has a non-finite entry: {k_vel!r}')
    if np.min(np.linalg.eigvalsh(0.5 * (k + k.T))) <= 0.0:
        raise ConfigError(f'k_vel must be positive definite (a damping gain), got {k_vel!r}')
    return k


class DynamicRobot:
    """Euler–Lagrange arm (eq. 13) under the P velocity loop of Section VI-B.

    Each :meth:`step` holds the velocity reference ``q̇_d`` and integrates
    ``u = −K_vel (q̇ − q̇_d) [+ G(q)]`` through the model's forward dynamics with semi-implicit
    (symplectic) Euler: ``v ← v + h q̈(q, v, u)``, then ``q ← q + h v``, at sub-steps
    ``h ≤ substep_s``. The model must have ``nq = nv`` (revolute/prismatic joints), as
    ``RobotModel`` guarantees.

    Args:
        model: Robot dynamics, e.g. ``cbf_safety.core.robot_model.RobotModel``.
        q0: Initial joint positions [rad], shape ``(n,)``.
        v0: Initial joint velocities [rad/s]; zero when None.
        k_vel: Velocity-loop gain K_vel [N m s/rad]: a scalar, a diagonal ``(n,)`` or a full
            ``(n, n)`` positive-definite matrix.
        gravity_compensation: Add ``G(q)`` to the torque, as an embedded controller does;
            the energy-barrier constraint of eq. (15) then drops its ``Gᵀ q̇`` term.
        substep_s: Largest integration sub-step [s].

    Raises:
        ConfigError: On a bad argument, or if explicit integration of the velocity loop at
            ``q0`` is unstable at ``substep_s`` (``|1 − h λ| ≥ 1`` for an eigenvalue λ of
            ``D(q0)⁻¹ K_vel``): reduce ``substep_s`` or ``k_vel``.
    """

    def __init__(self, model: DynamicsModel, q0: ArrayLike, v0: ArrayLike | None = None,
                 k_vel: ArrayLike = 100.0, gravity_compensation: bool = True,
                 substep_s: float = 1e-3) -> None:
        n = int(model.n)
        self._model = model
        self._n = n
        try:
            self._q = _vector(q0, n, 'q0')
            self._v = np.zeros(n) if v0 is None else _vector(v0, n, 'v0')
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        self._k = _gain_matrix(k_vel, n)
        self._gravity_compensation = bool(gravity_compensation)
        if not (math.isfinite(substep_s) and substep_s > 0.0):
            raise ConfigError(f'substep_s must be a positive number of seconds, got {substep_s}')
        self._substep = float(substep_s)
        rates = scipy.linalg.eigvals(self._k, model.mass_matrix(self._q))
        growth = np.max(np.abs(1.0 - self._substep * rates))
        if not growth < 1.0:
            fastest = float(np.max(np.abs(rates)))
            raise ConfigError(
                f'substep_s={substep_s} s is too long for k_vel: the velocity loop at q0 has a '
                f'rate of {fastest:.3g} 1/s, explicit integration needs substep_s < '
                f'{2.0 / fastest:.3g} s')
        self._tau = np.zeros(n)

    @property
    def q(self) -> np.ndarray:
        """Joint positions [rad] (a copy)."""
        return self._q.copy()

    @property
    def v(self) -> np.ndarray:
        """Joint velocities [rad/s] (a copy)."""
        return self._v.copy()

    @property
    def torque(self) -> np.ndarray:
        """Joint torques u applied in the last sub-step [N m] (a copy)."""
        return self._tau.copy()

    @property
    def k_vel(self) -> np.ndarray:
        """The velocity-loop gain K_vel as an (n, n) matrix [N m s/rad] (a copy)."""
        return self._k.copy()

    @property
    def gravity_compensation(self) -> bool:
        """Whether the loop adds G(q) to the torque."""
        return self._gravity_compensation

    def kinetic_energy(self) -> float:
        """Return ``½ q̇ᵀ D(q) q̇`` of eq. (14) at the current state [J]."""
        return 0.5 * float(self._v @ self._model.mass_matrix(self._q) @ self._v)

    def step(self, v_des: ArrayLike, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Advance by ``dt_s`` with the velocity reference ``v_des`` held.

        Args:
            v_des: Velocity reference q̇_d of the loop [rad/s], shape ``(n,)``.
            dt_s: Duration [s], split into ``ceil(dt_s / substep_s)`` equal sub-steps.

        Returns:
            ``(q, v)`` after the step [rad, rad/s], copies.

        Raises:
            ValueError: On a bad ``v_des`` or ``dt_s``.
            FloatingPointError: If the state becomes non-finite (the state is then left at
                the last finite value).
        """
        vd = _vector(v_des, self._n, 'v_des')
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s must be a positive number of seconds, got {dt_s}')
        steps = max(1, math.ceil(dt_s / self._substep - 1e-9))
        h = dt_s / steps
        q, v = self._q.copy(), self._v.copy()
        for _ in range(steps):
            tau = -self._k @ (v - vd)
            if self._gravity_compensation:
                tau += self._model.gravity(q)
            v = v + h * self._model.forward_dynamics(q, v, tau)
            q = q + h * v
            if not (np.isfinite(v).all() and np.isfinite(q).all()):
                raise FloatingPointError(
                    f'simulation diverged (|v| = {np.linalg.norm(v):.3g}): reduce substep_s '
                    f'or k_vel')
            self._q, self._v, self._tau = q, v, tau
        return self._q.copy(), self._v.copy()
