"""Fig. 8: the kinematic CBF-QP (12) on the PUMA 560 with its full Lagrangian dynamics.

The same barrier (9) and QP (12) as Figs. 6-7, but q̇* is no longer tracked perfectly: it is the
reference of a P velocity loop τ = −K_vel(q̇ − q̇*) + G(q) (gravity compensated) acting on the
Euler-Lagrange arm of eq. (13), simulated with Pinocchio (Section VI-A). The QP assumes
q̇ = q̇*, so the tracking lag lets h(q) go negative for large γ; small γ gives commands slow
enough to track and stays safe.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbf_safety.paper.puma_setup import PumaScenario, Trace, WristScene, simulate_dynamic
from cbf_safety.plotting import new_figure, save

# Our choice (the paper does not give its values): with the K_vel of puma_setup, γ = 1 stays
# clearly safe, γ = 5 (the value of Figs. 6-7) only just, γ = 20 violates h ≥ 0.
GAMMAS = (1.0, 5.0, 20.0)


def simulate(scene: WristScene, gamma: float) -> Trace:
    """Run QP (12) (kinematic rows only) against the dynamic arm at one γ."""
    return simulate_dynamic(scene, gamma, lambda kinematic, q, v: kinematic)


def _figure(traces: dict[float, Trace], path: Path) -> Path:
    fig, ax = new_figure(6.4, 5.0)
    ax.remove()
    full, zoom = fig.subplots(2, 1, sharex=True)
    for gamma, trace in traces.items():
        for ax in (full, zoom):
            ax.plot(trace.t, trace.h, label=f'γ = {gamma:g} (h_min = {np.min(trace.h):.1e})')
    low = min(float(np.min(t.h)) for t in traces.values())
    for ax in (full, zoom):
        ax.axhline(0.0, color='k', lw=1.5, label='safe set boundary h = 0')
        ax.grid(alpha=0.3)
        ax.set_ylabel('h(q) [m²]')
    zoom.set_ylim(min(1.5 * low, -0.002), 0.02)
    zoom.set_title('zoom near the boundary', fontsize=9)
    zoom.set_xlabel('t [s]')
    full.set_title('Fig. 8: kinematic CBF (12) on the dynamic PUMA 560')
    full.legend(fontsize=8)
    return save(fig, path)


def run(out: Path, scenario: PumaScenario | None = None,
        gammas: tuple[float, ...] = GAMMAS) -> dict:
    """Simulate Fig. 8 for each γ, write the PNG into ``out`` and return the JSON content."""
    scene = WristScene(scenario)
    traces = {gamma: simulate(scene, gamma) for gamma in gammas}
    runs = []
    for gamma, trace in traces.items():
        row = trace.summary(scene.scenario, gamma)
        k = int(np.argmin(trace.h))
        row['tracking_error_at_h_min_rad_s'] = float(np.linalg.norm(trace.v[k] - trace.u[k]))
        runs.append(row)
    figure = _figure(traces, out / 'puma_dynamics_fig8_barrier.png')
    return {
        'model': 'Euler-Lagrange dynamics (13) under a P velocity loop (Section VI-A)',
        'scenario': scene.scenario.to_json(),
        'dynamics': scene.scenario.dynamics_json(),
        'runs': runs,
        'figures': [figure.name],
    }
