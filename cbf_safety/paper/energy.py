"""Fig. 9: the energy-based CBF of eqs. (14)-(15) keeps the dynamic PUMA 560 safe.

h_D = −½q̇ᵀD(q)q̇ + γ_e h(q) (eq. (14)) with the wrist barrier h of eq. (9). The decision
variable is the velocity reference q̇_d of the known loop τ = −K_vel(q̇ − q̇_d) + G(q); the loop
compensates gravity, so the Gᵀq̇ term of eq. (15) cancels and is left out. Run at a γ at which
the purely kinematic filter of Fig. 8 violates h ≥ 0: here h(q) stays > 0 throughout.

Because the row's gradient is −q̇ᵀK_vel, the filter can only brake along the current motion, not
steer: the wrist stops in front of the obstacle instead of sliding around it as in Fig. 8.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbf_safety.core.barriers import EnergyBarrier
from cbf_safety.paper.puma_dynamics import simulate as simulate_kinematic
from cbf_safety.paper.puma_setup import PumaScenario, Trace, WristScene, simulate_dynamic
from cbf_safety.plotting import new_figure, save

GAMMA = 20.0  # violates h >= 0 with the kinematic filter (puma_dynamics.GAMMAS)
GAMMA_E = 1500.0  # the paper's value (Fig. 9); it works with our K_vel as well
PAPER_QP_SOLVE_US = 19.0  # Section VI-B, Intel i7-9700K, C++


def simulate(scene: WristScene, gamma: float = GAMMA, gamma_e: float = GAMMA_E) -> Trace:
    """Run the QP (15) with the energy barrier (14) against the dynamic arm.

    Args:
        scene: The model, barrier and QP.
        gamma: γ of α(h_D) = γ h_D, 1/s.
        gamma_e: γ_e of eq. (14), J/m².

    Returns:
        The sampled run; ``h_filtered`` is h_D.
    """
    s = scene.scenario
    barrier = EnergyBarrier(gamma_e, np.asarray(s.k_vel), s.gravity_compensation)
    robot = scene.robot

    def rows(kinematic, q, v):
        gravity = None if s.gravity_compensation else robot.gravity(q)
        return barrier.rows(kinematic, v, robot.mass_matrix(q), gravity)

    return simulate_dynamic(scene, gamma, rows)


def solve_time_us(trace: Trace) -> dict:
    """Return the mean and 99th percentile of the QP solve times, µs."""
    us = 1e6 * trace.solve_time_s
    return {'mean': float(np.mean(us)), 'p99': float(np.percentile(us, 99.0)),
            'median': float(np.median(us)), 'samples': int(us.size)}


def _log_or_symlog(ax, values: np.ndarray, linthresh: float) -> None:
    """Log scale for a positive series; symlog with the h = 0 line once it goes negative."""
    if np.min(values) > 0.0:
        ax.set_yscale('log')
    else:
        ax.set_yscale('symlog', linthresh=linthresh)
        ax.axhline(0.0, color='k', lw=1.5)


def _figure(energy: Trace, kinematic: Trace, gamma: float, gamma_e: float, path: Path) -> Path:
    fig, ax = new_figure(6.4, 6.4)
    ax.remove()
    top, zoom, bottom = fig.subplots(3, 1, sharex=True)
    top.plot(energy.t, energy.h, color='tab:green', label='h(q), energy-based CBF (15)')
    top.plot(kinematic.t, kinematic.h, '--', color='tab:red',
             label='h(q), kinematic CBF (12), same γ')
    top.axhline(0.0, color='k', lw=1.5)
    top.set_ylabel('h(q) [m²]')
    zoom.plot(energy.t, energy.h, color='tab:green', label='h(q), energy-based CBF (15)')
    _log_or_symlog(zoom, energy.h, 1e-6)
    zoom.set_ylabel('h(q) [m²]')
    zoom.set_title(f'energy-based run, log scale: min h(q) = {float(np.min(energy.h)):.2e} m²',
                   fontsize=9)
    bottom.plot(energy.t, energy.h_filtered, color='tab:blue', label='h_D, eq. (14)')
    _log_or_symlog(bottom, energy.h_filtered, 1e-2)
    for ax in (top, zoom):
        ax.grid(alpha=0.3)
    bottom.grid(alpha=0.3)
    bottom.set_ylabel('h_D [J]')
    bottom.set_xlabel('t [s]')
    top.set_title(f'Fig. 9: energy-based CBF, γ = {gamma:g}, γ_e = {gamma_e:g}')
    top.legend(fontsize=8)
    bottom.legend(fontsize=8)
    return save(fig, path)


def run(out: Path, scenario: PumaScenario | None = None, gamma: float = GAMMA,
        gamma_e: float = GAMMA_E) -> dict:
    """Simulate Fig. 9, write the PNG into ``out`` and return the JSON content."""
    scene = WristScene(scenario)
    kinematic = simulate_kinematic(scene, gamma)
    energy = simulate(scene, gamma, gamma_e)
    row = energy.summary(scene.scenario, gamma)
    row.update({'gamma_e': float(gamma_e), 'min_h_D': float(np.min(energy.h_filtered)),
                'h_D_violated': bool(np.min(energy.h_filtered) < 0.0),
                'max_u_rad_s': float(np.max(np.abs(energy.u))),
                'q1_final_rad': float(energy.q[-1, 0])})
    figure = _figure(energy, kinematic, gamma, gamma_e, out / 'energy_fig9_barriers.png')
    return {
        'model': 'Euler-Lagrange dynamics (13) under a P velocity loop; energy-based CBF '
                 '(14)-(15) on the velocity reference (Section VI-B)',
        'scenario': scene.scenario.to_json(),
        'dynamics': scene.scenario.dynamics_json(),
        'runs': [row],
        'kinematic_same_gamma': {'gamma': float(gamma),
                                 'min_barrier': float(np.min(kinematic.h)),
                                 'violated': bool(np.min(kinematic.h) < 0.0)},
        'qp_solve_us': solve_time_us(energy),
        'qp_solve_note': 'wall time of SafetyFilterQP.solve (ProxQP dense, warm-started, '
                         'plus its Python checks), this machine; paper: about '
                         f'{PAPER_QP_SOLVE_US:g} us per QP on an i7-9700K',
        'figures': [figure.name],
    }
