"""Section IV-A, Figs. 4-5: a 2-D single integrator ẋ = u steered around a disk by eqs. (6)-(8).

The nominal controller u_des = K(x_tgt − x) drives the point straight at a target; a static disk
of radius R centred slightly off that line (so the point goes around one side, below it) sits in
between. The QP of eq. (8), min ‖u − u_des‖² s.t. ∂h/∂x u ≥ −γh with h = ‖x − x_obs‖² − R² of
eq. (6), filters u_des, for several γ. The paper gives no numbers for this example; the ones
used here are in :class:`SingleIntegratorConfig`.

The plant is integrated exactly (x⁺ = x + u dt for a held u). Between samples h is convex in
time and, since ḣ(0) ≥ −γh(0), stays above h(0)(1 − γτ) > 0 for γ dt < 1: a positive sampled h
means a positive h throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cbf_safety.core.barriers import CircleBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.safety_filter import FilterStatus, SafetyFilterQP
from cbf_safety.core.validation import fields_positive, finite_vector
from cbf_safety.plotting import new_figure, save

# A barrier below this value counts as a violation of the safe set.
VIOLATION_TOL = 1e-9
# A run reaches its target if it ends within this distance of it (m).
TARGET_TOL_M = 0.01


@dataclass(frozen=True)
class SingleIntegratorConfig:
    """The example's parameters (SI units).

    Attributes:
        start: initial position x(0), m.
        target: x_tgt of the nominal controller, m.
        obstacle: centre x_obs of the unsafe disk, m.
        radius: R, the disk's radius, m.
        gain: K of u_des = K(x_tgt − x), 1/s.
        speed_limit: the input set U = [−speed_limit, speed_limit]² of eq. (8), m/s (chosen
            above K‖x_tgt − x(0)‖ so that it never binds).
        dt: control period and integration step, s.
        duration: simulated time, s.
        gammas: the values of γ in α(h) = γh, 1/s.
        figure5_gamma: γ of the run whose h(t) Fig. 5 shows.
    """

    start: tuple[float, float] = (0.0, 0.0)
    target: tuple[float, float] = (3.0, 0.0)
    obstacle: tuple[float, float] = (1.5, 0.1)
    radius: float = 0.5
    gain: float = 2.0
    speed_limit: float = 10.0
    dt: float = 1e-3
    duration: float = 5.0
    gammas: tuple[float, ...] = field(default=(0.5, 1.0, 5.0, 10.0, 50.0))
    figure5_gamma: float = 10.0

    def __post_init__(self) -> None:
        start = finite_vector('start', self.start, 2, 'x, y in m')
        finite_vector('target', self.target, 2, 'x, y in m')
        obstacle = finite_vector('obstacle', self.obstacle, 2, 'x, y in m')
        fields_positive(self, ('radius', 'gain', 'speed_limit', 'dt'))
        if not (np.isfinite(self.duration) and self.duration >= self.dt):
            raise ConfigError(f'duration must be >= dt, got {self.duration!r}')
        if not self.gammas:
            raise ConfigError('gammas must hold at least one value')
        for gamma in self.gammas:
            if not (np.isfinite(gamma) and 0.0 < gamma * self.dt < 1.0):
                raise ConfigError(f'every gamma needs 0 < gamma*dt < 1, got gamma={gamma!r}')
        if self.figure5_gamma not in self.gammas:
            raise ConfigError(f'figure5_gamma={self.figure5_gamma!r} is not one of the gammas')
        if np.linalg.norm(start - obstacle) <= self.radius:
            raise ConfigError(f'the start {self.start!r} is inside the obstacle')

    @property
    def steps(self) -> int:
        """Number of control periods simulated."""
        return int(round(self.duration / self.dt))


@dataclass
class SingleIntegratorRun:
    """One simulation for one γ: samples at t_k = k dt, k = 0..N.

    Attributes:
        gamma: γ of α(h) = γh, 1/s.
        t: (N+1,) time, s.
        x: (N+1, 2) position, m.
        u: (N, 2) the applied (filtered) velocity held over [t_k, t_k+1), m/s.
        u_desired: (N, 2) the nominal command K(x_tgt − x_k), m/s.
        h: (N+1,) h of eq. (6), m².
        distance: (N+1,) distance from x to the disk's surface, m.
        fallback_steps: periods in which the filter was not OPTIMAL (relaxed or stop).
    """

    gamma: float
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_desired: np.ndarray
    h: np.ndarray
    distance: np.ndarray
    fallback_steps: int


def simulate(config: SingleIntegratorConfig, gamma: float) -> SingleIntegratorRun:
    """Run the filtered single integrator of Sec. IV-A for one γ (the QP of eq. (8))."""
    barrier = CircleBarrier(config.radius)
    qp = SafetyFilterQP(2, 1)
    target = np.asarray(config.target, dtype=float)
    obstacle = np.asarray(config.obstacle, dtype=float)
    n = config.steps
    x, u, u_des = np.empty((n + 1, 2)), np.empty((n, 2)), np.empty((n, 2))
    h, distance = np.empty(n + 1), np.empty(n + 1)
    x[0] = config.start
    hessian = np.eye(2)
    upper = np.full(2, config.speed_limit)
    fallbacks = 0
    for k in range(n):
        rows = barrier.rows(x[k], obstacle)
        h[k], distance[k] = rows.h[0], rows.distance[0]
        a, b = rows.constraint(gamma)
        u_des[k] = config.gain * (target - x[k])
        result = qp.solve(hessian, -u_des[k], a, b, -upper, upper)
        fallbacks += result.status is not FilterStatus.OPTIMAL
        u[k] = result.u
        x[k + 1] = x[k] + config.dt * u[k]
    last = barrier.rows(x[n], obstacle)
    h[n], distance[n] = last.h[0], last.distance[0]
    return SingleIntegratorRun(float(gamma), config.dt * np.arange(n + 1), x, u, u_des, h,
                               distance, fallbacks)


def summarize(config: SingleIntegratorConfig, run: SingleIntegratorRun) -> dict[str, Any]:
    """Return the JSON record of one run."""
    final_error = float(np.linalg.norm(run.x[-1] - np.asarray(config.target)))
    return {
        'gamma': run.gamma,
        'min_barrier': float(run.h.min()),
        'violated': bool(run.h.min() < -VIOLATION_TOL),
        'min_distance_m': float(run.distance.min()),
        'time_of_min_distance_s': float(run.t[np.argmin(run.distance)]),
        'reached_target': final_error <= TARGET_TOL_M,
        'final_error_m': final_error,
        'max_deviation_from_u_des_m_s': float(np.max(np.linalg.norm(run.u - run.u_desired,
                                                                    axis=1))),
        'max_speed_m_s': float(np.max(np.linalg.norm(run.u, axis=1))),
        'fallback_steps': run.fallback_steps,
    }


def _colors(count: int) -> list:
    from matplotlib import colormaps

    return [colormaps['viridis'](x) for x in np.linspace(0.0, 0.9, count)]


def _plot_paths(config: SingleIntegratorConfig, runs: list[SingleIntegratorRun], path: Path
                ) -> Path:
    from matplotlib.patches import Circle

    figure, axes = new_figure(8.0, 3.4)
    axes.add_patch(Circle(config.obstacle, config.radius, color='tab:red', alpha=0.8,
                          label=f'obstacle, R = {config.radius:g} m'))
    axes.plot(*config.obstacle, 'k+', label='$x_{obs}$')
    axes.plot(*zip(config.start, config.target), color='0.6', ls=':', lw=1.0,
              label='straight line start → target')
    for run, color in zip(runs, _colors(len(runs))):
        axes.plot(run.x[:, 0], run.x[:, 1], color=color, lw=1.6,
                  label=f'$\\gamma$ = {run.gamma:g} (min dist {run.distance.min() * 1e3:.3g} mm)')
    axes.plot(*config.start, 'ks', label='start')
    axes.plot(*config.target, 'k*', ms=11, label='target $x_{tgt}$')
    axes.set_aspect('equal')
    axes.set_xlabel('$x_1$ (m)')
    axes.set_ylabel('$x_2$ (m)')
    axes.set_title(f'Fig. 4: single integrator around a disk, $u_{{des}}$ = '
                   f'{config.gain:g}($x_{{tgt}}$ − x)')
    axes.legend(loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=7)
    axes.grid(alpha=0.3)
    return save(figure, path)


def _plot_barrier(config: SingleIntegratorConfig, run: SingleIntegratorRun, path: Path) -> Path:
    figure, _ = new_figure(6.4, 5.0)
    figure.clear()
    ax_lin, ax_log = figure.subplots(2, 1, sharex=True)
    for axes in (ax_lin, ax_log):
        axes.plot(run.t, run.h, color='tab:blue', label='h(x) = ‖x − $x_{obs}$‖² − R²')
        axes.grid(alpha=0.3, which='both')
        axes.set_ylabel('h (m$^2$)')
    ax_lin.axhline(0.0, color='tab:red', ls='--', lw=1.0, label='h = 0 (disk surface)')
    ax_log.set_yscale('log')
    k = int(np.argmin(run.h))
    ax_log.plot(run.t[k], run.h[k], 'o', color='tab:red',
                label=f'min h = {run.h[k]:.3g} m² at t = {run.t[k]:.2f} s')
    ax_lin.set_title(f'Fig. 5: barrier of eq. (6) along the run with $\\gamma$ = {run.gamma:g}')
    ax_log.set_title('same, logarithmic axis: h stays strictly positive', fontsize=9)
    ax_log.set_xlabel('time t (s)')
    ax_lin.legend(loc='lower right', fontsize=8)
    ax_log.legend(loc='lower right', fontsize=8)
    return save(figure, path)


def run(out: Path, config: SingleIntegratorConfig | None = None) -> dict[str, Any]:
    """Simulate every γ, write the Fig. 4 and Fig. 5 PNGs into ``out``, return the JSON."""
    config = config or SingleIntegratorConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [simulate(config, gamma) for gamma in config.gammas]
    shown = runs[list(config.gammas).index(config.figure5_gamma)]
    figures = [_plot_paths(config, runs, out / 'fig4_single_integrator_paths.png'),
               _plot_barrier(config, shown, out / 'fig5_single_integrator_barrier.png')]
    return {
        'runs': [summarize(config, r) for r in runs],
        'parameters': {
            'start_m': list(config.start), 'target_m': list(config.target),
            'obstacle_centre_m': list(config.obstacle), 'obstacle_radius_m': config.radius,
            'gain_1_s': config.gain, 'speed_limit_m_s': config.speed_limit,
            'dt_s': config.dt, 'duration_s': config.duration, 'gammas': list(config.gammas),
            'figure5_gamma': config.figure5_gamma, 'alpha': 'gamma * h',
            'barrier': 'h = |x - x_obs|^2 - R^2 (eq. (6))',
            'integration': 'exact, zero-order-hold input',
            'target_tolerance_m': TARGET_TOL_M, 'violation_tol': VIOLATION_TOL,
        },
        'figures': [p.name for p in figures],
    }
