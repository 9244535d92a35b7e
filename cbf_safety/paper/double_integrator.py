"""Section III-A, Figs. 2-3: the double integrator p̈ = u kept in its safe set by eqs. (3)-(5).

The state x = [p, v] must stay within the position and velocity bounds of eq. (4) while the
acceleration is limited to [u_m, u_M]; the safe set of Fig. 2 is the intersection of the four
superlevel sets h_i ≥ 0 of eq. (5). A constant desired acceleration u_des = −1 m/s² pushes the
system toward p_m; the QP of eq. (3) with α(h) = γh (four CBF rows plus the input box) filters
it, for several γ. The paper's bounds (Sec. III-A): p_M = v_M = 1, p_m = v_m = −1, u_M = 5,
u_m = −5.

The plant is integrated exactly: with a zero-order-hold input the double integrator has the
closed form p⁺ = p + v dt + ½u dt², v⁺ = v + u dt. The barriers are checked at the samples;
between samples h3, h4 are linear in time and h1, h2 quadratic, and wherever h1 or h2 is convex
inside a step it stays above h(0)(1 − γτ) > 0 (γ dt < 1), so a dip below the sampled minimum
can only come from a concave step, whose minimum is at a sample.

Limitation (sampled data, Sec. II-A): the h2 row's input gain −v/u_M vanishes at v = 0, so near
p_m the filter alternates between u_des and braking with |v| ~ u_M dt. As h2 keeps shrinking,
the row demands braking close to u_M while the h3 row (same γ) caps it at γ(v_M − v); for
γ < u_M / v_M the QP then has no solution. With dt = 1e-3 s this first happens at about 4.4 s
(γ = 2), 6.6 s (γ = 1) and 11.3 s (γ = 0.5); the default 4 s horizon ends before, and
``fallback_steps`` in the JSON counts such periods.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cbf_safety.core.barriers import DoubleIntegratorBarrier
from cbf_safety.core.errors import ConfigError
from cbf_safety.core.safety_filter import FilterStatus, SafetyFilterQP
from cbf_safety.plotting import new_figure, save

# A barrier below this value counts as a violation of the safe set.
VIOLATION_TOL = 1e-9

_BARRIER_NAMES = ('h1 (stop at p_M)', 'h2 (stop at p_m)', 'h3 (v_M - v)', 'h4 (v - v_m)')


@dataclass(frozen=True)
class DoubleIntegratorConfig:
    """The example's parameters (SI units).

    Attributes:
        p_min: p_m, m (paper: −1).
        p_max: p_M, m (paper: 1).
        v_min: v_m, m/s (paper: −1).
        v_max: v_M, m/s (paper: 1).
        u_min: u_m, m/s² (paper: −5).
        u_max: u_M, m/s² (paper: 5).
        u_desired: the nominal controller's constant acceleration, m/s² (paper: −1).
        p0: initial position, m.
        v0: initial velocity, m/s.
        dt: control period and integration step (zero-order hold), s.
        duration: simulated time, s (see the module's note on horizons beyond ~4 s).
        gammas: the values of γ in α(h) = γh, 1/s.
    """

    p_min: float = -1.0
    p_max: float = 1.0
    v_min: float = -1.0
    v_max: float = 1.0
    u_min: float = -5.0
    u_max: float = 5.0
    u_desired: float = -1.0
    p0: float = 0.0
    v0: float = 0.0
    dt: float = 1e-3
    duration: float = 4.0
    gammas: tuple[float, ...] = field(default=(0.5, 1.0, 2.0, 5.0, 10.0))

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ConfigError(f'dt must be a finite number > 0 s, got {self.dt!r}')
        if not (np.isfinite(self.duration) and self.duration >= self.dt):
            raise ConfigError(f'duration must be >= dt, got {self.duration!r}')
        for gamma in self.gammas:
            if not (np.isfinite(gamma) and 0.0 < gamma * self.dt < 1.0):
                raise ConfigError(f'every gamma needs 0 < gamma*dt < 1, got gamma={gamma!r}')
        if not self.gammas:
            raise ConfigError('gammas must hold at least one value')
        if not self.u_min <= self.u_desired <= self.u_max:
            raise ConfigError(f'u_desired={self.u_desired!r} is outside [u_min, u_max]')
        if np.min(self.barrier().rows(self.p0, self.v0).h) < 0.0:
            raise ConfigError(
                f'the start (p0={self.p0!r}, v0={self.v0!r}) is outside the safe set')

    def barrier(self) -> DoubleIntegratorBarrier:
        """Return the four barriers of eq. (5) for these bounds."""
        return DoubleIntegratorBarrier(self.p_min, self.p_max, self.v_min, self.v_max,
                                       self.u_min, self.u_max)

    @property
    def steps(self) -> int:
        """Number of control periods simulated."""
        return int(round(self.duration / self.dt))


@dataclass
class DoubleIntegratorRun:
    """One simulation for one γ: samples at t_k = k dt, k = 0..N.

    Attributes:
        gamma: γ of α(h) = γh, 1/s.
        t: (N+1,) time, s.
        p: (N+1,) position, m.
        v: (N+1,) velocity, m/s.
        u: (N,) the applied (filtered) acceleration held over [t_k, t_k+1), m/s².
        h: (N+1, 4) h1..h4 of eq. (5) at the samples.
        fallback_steps: periods in which the filter was not OPTIMAL (relaxed or stop).
    """

    gamma: float
    t: np.ndarray
    p: np.ndarray
    v: np.ndarray
    u: np.ndarray
    h: np.ndarray
    fallback_steps: int


def step_exact(p: float, v: float, u: float, dt: float) -> tuple[float, float]:
    """Advance p̈ = u over dt with u held constant (closed form); return (p, v)."""
    return p + v * dt + 0.5 * u * dt * dt, v + u * dt


def simulate(config: DoubleIntegratorConfig, gamma: float) -> DoubleIntegratorRun:
    """Run the filtered double integrator of Sec. III-A for one γ.

    Each period solves eq. (3): min (u − u_des)² s.t. ḣ_i ≥ −γh_i for i = 1..4 and
    u_m ≤ u ≤ u_M, then integrates exactly over dt.
    """
    barrier = config.barrier()
    qp = SafetyFilterQP(1, 4)
    n = config.steps
    p, v = np.empty(n + 1), np.empty(n + 1)
    u, h = np.empty(n), np.empty((n + 1, 4))
    p[0], v[0] = config.p0, config.v0
    hessian, gradient = np.eye(1), np.array([-config.u_desired])
    lower, upper = np.array([config.u_min]), np.array([config.u_max])
    fallbacks = 0
    for k in range(n):
        rows = barrier.rows(p[k], v[k])
        h[k] = rows.h
        a, b = rows.constraint(gamma)
        result = qp.solve(hessian, gradient, a, b, lower, upper)
        fallbacks += result.status is not FilterStatus.OPTIMAL
        u[k] = result.u[0]
        p[k + 1], v[k + 1] = step_exact(p[k], v[k], u[k], config.dt)
    h[n] = barrier.rows(p[n], v[n]).h
    return DoubleIntegratorRun(float(gamma), config.dt * np.arange(n + 1), p, v, u, h, fallbacks)


def safe_set_velocity_bounds(config: DoubleIntegratorConfig, p: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray]:
    """Return (v_low, v_high) of the safe set of Fig. 2 at positions p in [p_m, p_M].

    The upper edge is min(v_M, √(2|u_m|(p_M − p))) (h1 = 0 or h3 = 0), the lower one
    max(v_m, −√(2u_M(p − p_m))) (h2 = 0 or h4 = 0).
    """
    p = np.clip(np.asarray(p, dtype=float), config.p_min, config.p_max)
    high = np.minimum(config.v_max, np.sqrt(-2.0 * config.u_min * (config.p_max - p)))
    low = np.maximum(config.v_min, -np.sqrt(2.0 * config.u_max * (p - config.p_min)))
    return low, high


def summarize(config: DoubleIntegratorConfig, run: DoubleIntegratorRun) -> dict[str, Any]:
    """Return the JSON record of one run."""
    min_h = run.h.min(axis=1)
    return {
        'gamma': run.gamma,
        'min_barrier': float(min_h.min()),
        'min_barrier_each': [float(x) for x in run.h.min(axis=0)],
        'violated': bool(min_h.min() < -VIOLATION_TOL),
        'max_abs_u': float(np.max(np.abs(run.u))),
        'final_p': float(run.p[-1]),
        'final_v': float(run.v[-1]),
        'closest_approach_to_p_min_m': float(run.p.min() - config.p_min),
        'min_v': float(run.v.min()),
        'integral_min_barrier': float(np.sum(min_h[:-1]) * config.dt),
        'filter_active_fraction': float(np.mean(np.abs(run.u - config.u_desired) > 1e-6)),
        'fallback_steps': run.fallback_steps,
    }


def _plot_phase(config: DoubleIntegratorConfig, runs: list[DoubleIntegratorRun], path: Path
                ) -> Path:
    figure, axes = new_figure(6.4, 4.8)
    grid = np.linspace(config.p_min, config.p_max, 801)
    low, high = safe_set_velocity_bounds(config, grid)
    axes.fill_between(grid, low, high, color='tab:green', alpha=0.25,
                      label='safe set (all $h_i \\geq 0$, eq. (5))')
    axes.plot([config.p_min, config.p_max, config.p_max, config.p_min, config.p_min],
              [config.v_min, config.v_min, config.v_max, config.v_max, config.v_min],
              'k--', lw=0.8, label='state bounds of eq. (4)')
    colors = _colors(len(runs))
    for run, color in zip(runs, colors):
        axes.plot(run.p, run.v, color=color, lw=1.6, label=f'$\\gamma$ = {run.gamma:g}')
    axes.plot(config.p0, config.v0, 'ko', label='start')
    p_d = config.p_min + config.v_min ** 2 / (2.0 * config.u_max)
    p_big_d = config.p_max + config.v_max ** 2 / (2.0 * config.u_min)
    axes.annotate('$p_d$', (p_d, config.v_min), textcoords='offset points', xytext=(4, -14))
    axes.annotate('$p_D$', (p_big_d, config.v_max), textcoords='offset points', xytext=(-4, 6))
    axes.set_xlabel('position p (m)')
    axes.set_ylabel('velocity v (m/s)')
    axes.set_title(f'Fig. 3: double integrator, $u_{{des}}$ = {config.u_desired:g} m/s$^2$, '
                   f'$|u| \\leq$ {config.u_max:g} m/s$^2$')
    axes.set_xlim(config.p_min - 0.15, config.p_max + 0.15)
    axes.set_ylim(config.v_min - 0.25, config.v_max + 0.25)
    axes.legend(loc='lower right', fontsize=8)
    axes.grid(alpha=0.3)
    return save(figure, path)


def _plot_time(config: DoubleIntegratorConfig, runs: list[DoubleIntegratorRun], path: Path
               ) -> Path:
    figure, _ = new_figure(6.4, 7.0)
    figure.clear()
    ax_p, ax_v, ax_u = figure.subplots(3, 1, sharex=True)
    colors = _colors(len(runs))
    # Smaller γ drawn on top, so the chattering inputs near p_m do not hide the smooth ones.
    for i, (run, color) in enumerate(zip(runs, colors)):
        z = len(runs) - i
        label = f'$\\gamma$ = {run.gamma:g}'
        ax_p.plot(run.t, run.p, color=color, label=label, zorder=z)
        ax_v.plot(run.t, run.v, color=color, label=label, zorder=z)
        ax_u.step(run.t[:-1], run.u, where='post', color=color, lw=0.7, zorder=z)
    ax_u.text(0.99, 0.97, 'colours as above; at p ≈ $p_m$, v ≈ 0 the sampled filter alternates\n'
              'between $u_{des}$ and braking (the h2 row, ∝ v, vanishes at v = 0)',
              transform=ax_u.transAxes, ha='right', va='top', fontsize=7,
              bbox={'facecolor': 'white', 'alpha': 0.8, 'lw': 0})
    ax_p.axhline(config.p_min, color='k', ls='--', lw=0.8, label='$p_m$')
    ax_v.axhline(config.v_min, color='k', ls='--', lw=0.8, label='$v_m$')
    ax_u.axhline(config.u_desired, color='tab:red', ls=':', lw=1.2, label='$u_{des}$')
    ax_u.axhline(config.u_max, color='k', ls='--', lw=0.8, label='$u_M$')
    ax_p.set_ylabel('position p (m)')
    ax_v.set_ylabel('velocity v (m/s)')
    ax_u.set_ylabel('filtered input u (m/s$^2$)')
    ax_u.set_xlabel('time t (s)')
    ax_p.set_title('Double integrator under the CBF filter of eq. (3): p(t), v(t), u(t)')
    for axes in (ax_p, ax_v, ax_u):
        axes.grid(alpha=0.3)
    ax_p.legend(loc='upper right', fontsize=7, ncol=2)
    ax_u.legend(loc='upper left', fontsize=7)
    ax_u.set_ylim(config.u_min * 0.3, config.u_max * 1.3)
    return save(figure, path)


def _colors(count: int) -> list:
    from matplotlib import colormaps

    return [colormaps['viridis'](x) for x in np.linspace(0.0, 0.9, count)]


def run(out: Path, config: DoubleIntegratorConfig | None = None) -> dict[str, Any]:
    """Simulate every γ, write the Fig. 3 PNGs into ``out`` and return the JSON content."""
    config = config or DoubleIntegratorConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [simulate(config, gamma) for gamma in config.gammas]
    figures = [_plot_phase(config, runs, out / 'fig3_double_integrator_phase.png'),
               _plot_time(config, runs, out / 'fig3_double_integrator_time.png')]
    return {
        'runs': [summarize(config, r) for r in runs],
        'parameters': {
            'p_min_m': config.p_min, 'p_max_m': config.p_max,
            'v_min_m_s': config.v_min, 'v_max_m_s': config.v_max,
            'u_min_m_s2': config.u_min, 'u_max_m_s2': config.u_max,
            'u_desired_m_s2': config.u_desired, 'p0_m': config.p0, 'v0_m_s': config.v0,
            'dt_s': config.dt, 'duration_s': config.duration,
            'gammas': list(config.gammas),
            'alpha': 'gamma * h',
            'integration': 'exact, zero-order-hold input',
            'violation_tol': VIOLATION_TOL,
            'barrier_names': list(_BARRIER_NAMES),
        },
        'figures': [p.name for p in figures],
    }
