"""Figs. 6-7: the PUMA 560 wrist avoids a sphere under the kinematic CBF-QP of eq. (12).

The model is the single integrator q̇ = u of Section IV-B, the filtered velocity q̇* perfectly
tracked: q_{k+1} = q_k + Δt q̇*_k. The barrier is eq. (9) on the wrist centre with R = R_w =
0.1 m, γ = 5, q̇_des = (1, 0, 0, 0, 0, 0) rad/s. Because the wrist-centre Jacobian has zero
columns 4-6, the QP leaves joints 4-6 at their desired velocity.

The paper quotes h_min = 1.3·10⁻³ as "3.2 cm"; by its own formula
d = √(h + (R + R_w)²) − (R + R_w) that is 3.2 mm (checked in the report's ``paper_check``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cbf_safety.paper.puma_setup import PumaScenario, Trace, WristScene, new_trace
from cbf_safety.plotting import new_figure, save

GAMMA = 5.0  # Section IV-B, footnote 5
PAPER_H_MIN = 1.3e-3  # Section IV-B
PAPER_DISTANCE_TEXT = '3.2 cm'  # Section IV-B, as printed


def simulate(scene: WristScene, gamma: float = GAMMA) -> Trace:
    """Run the QP of eq. (12) on the perfectly tracked model q̇ = u.

    Args:
        scene: The model, barrier and QP.
        gamma: γ of α(h) = γh, 1/s.

    Returns:
        The sampled run (``v`` holds the tracked velocity, equal to ``u``).
    """
    s = scene.scenario
    scene.filter.reset()
    trace = new_trace(s.steps, scene.n)
    q = scene.q0.copy()
    for k in range(s.steps):
        rows, wrist = scene.kinematic_rows(q, np.zeros(scene.n))
        result = scene.solve(rows, gamma)
        trace.t[k], trace.q[k], trace.u[k], trace.v[k] = k * s.period_s, q, result.u, result.u
        trace.h[k] = trace.h_filtered[k] = rows.h[0]
        trace.wrist[k], trace.solve_time_s[k] = wrist, result.solve_time_s
        trace.statuses.append(result.status)
        q = q + s.period_s * result.u
    return trace


def paper_check(scenario: PumaScenario) -> dict:
    """Recompute the paper's distance for its h_min and say what the quoted figure is."""
    r = scenario.radius_sum_m
    distance = scenario.distance_from_barrier(PAPER_H_MIN)
    return {
        'paper_h_min': PAPER_H_MIN,
        'paper_distance_as_printed': PAPER_DISTANCE_TEXT,
        'formula': 'd = sqrt(h_min + (R + R_w)^2) - (R + R_w)',
        'h_min_plus_r_squared': PAPER_H_MIN + r * r,
        'd_from_paper_h_min_m': distance,
        'finding': f'sqrt({PAPER_H_MIN + r * r:.4f}) - {r:.1f} = {distance * 1e3:.2f} mm: the '
                   'printed "3.2 cm" is 3.2 mm (a unit slip); the value itself is consistent',
    }


def _sphere(ax, centre: np.ndarray, radius: float, colour: str, label: str) -> None:
    u, v = np.mgrid[0.0:2.0 * np.pi:30j, 0.0:np.pi:16j]
    ax.plot_surface(centre[0] + radius * np.cos(u) * np.sin(v),
                    centre[1] + radius * np.sin(u) * np.sin(v),
                    centre[2] + radius * np.cos(v), color=colour, alpha=0.35, linewidth=0)
    ax.plot([], [], 'o', color=colour, alpha=0.6, label=label)  # legend proxy


def _nominal_circle(scene: WristScene, trace: Trace) -> np.ndarray:
    start = trace.wrist[0]
    angles = np.linspace(0.0, float(trace.q[-1, 0] - trace.q[0, 0]), 200)
    c, s = np.cos(angles), np.sin(angles)
    return np.column_stack([c * start[0] - s * start[1], s * start[0] + c * start[1],
                            np.full_like(angles, start[2])])


def _figure_3d(scene: WristScene, trace: Trace, path: Path) -> Path:
    s = scene.scenario
    fig, ax = new_figure(6.4, 5.6)
    ax.remove()
    ax = fig.add_subplot(projection='3d')
    links = scene.joint_origins(scene.q0)
    ax.plot(*links.T, '-o', color='0.3', lw=3, ms=4, label='PUMA 560 at q0 (joint origins)')
    ax.plot(*trace.wrist.T, color='tab:blue', lw=1.5, label='wrist centre path (filtered)')
    ax.plot(*_nominal_circle(scene, trace).T, ':', color='tab:blue', lw=1,
            label='nominal path (J1 only, unfiltered)')
    closest = trace.wrist[int(np.argmin(trace.h))]
    _sphere(ax, scene.obstacle, s.obstacle_radius_m, 'red',
            f'obstacle, R = {s.obstacle_radius_m} m')
    _sphere(ax, closest, s.wrist_radius_m, 'green',
            f'wrist volume at closest approach, R_w = {s.wrist_radius_m} m')
    points = np.vstack([links, trace.wrist, scene.obstacle[None]])
    middle = 0.5 * (points.max(axis=0) + points.min(axis=0))
    half = 0.5 * float(np.max(points.max(axis=0) - points.min(axis=0))) + 0.1
    ax.set_xlim(middle[0] - half, middle[0] + half)
    ax.set_ylim(middle[1] - half, middle[1] + half)
    ax.set_zlim(middle[2] - half, middle[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.view_init(elev=22.0, azim=-35.0)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_zlabel('z [m]')
    ax.set_title('Fig. 6: wrist-centre obstacle avoidance, kinematic CBF (12), γ = 5')
    ax.legend(loc='upper left', fontsize=7)
    return save(fig, path)


def _figure_velocities(scene: WristScene, trace: Trace, path: Path) -> Path:
    fig, ax = new_figure()
    ax.plot(trace.t, np.full_like(trace.t, scene.u_des[0]), 'k--', label='u_1,des')
    for j, colour in enumerate(('tab:red', 'tab:green', 'tab:blue')):
        ax.plot(trace.t, trace.u[:, j], color=colour, label=f'u_{j + 1} (safe)')
    ax.set_xlabel('t [s]')
    ax.set_ylabel('joint velocity [rad/s]')
    ax.set_title('Fig. 7: desired and filtered velocities of joints 1-3')
    ax.grid(alpha=0.3)
    ax.legend()
    return save(fig, path)


def _figure_barrier(trace: Trace, path: Path) -> Path:
    fig, ax = new_figure(6.4, 5.0)
    ax.remove()
    top, zoom = fig.subplots(2, 1, sharex=True)
    for ax in (top, zoom):
        ax.plot(trace.t, trace.h, color='tab:blue', label='h(q), eq. (9)')
        ax.axhline(0.0, color='k', lw=1, label='h = 0')
        ax.grid(alpha=0.3)
        ax.set_ylabel('h [m²]')
    zoom.set_ylim(-0.004, 0.02)
    zoom.set_title('zoom near the boundary', fontsize=9)
    zoom.set_xlabel('t [s]')
    top.set_title(f'CBF value of the wrist example: h_min = {float(np.min(trace.h)):.2e} m²')
    top.legend()
    return save(fig, path)


def run(out: Path, scenario: PumaScenario | None = None) -> dict:
    """Simulate Figs. 6-7, write the PNGs into ``out`` and return the JSON content."""
    scene = WristScene(scenario)
    trace = simulate(scene, GAMMA)
    row = trace.summary(scene.scenario, GAMMA)
    distances = np.sqrt(np.sum((trace.wrist - scene.obstacle) ** 2, axis=1))
    row['d_min_geometric_m'] = float(np.min(distances) - scene.scenario.radius_sum_m)
    row['max_wrist_joint_deviation_rad_s'] = float(
        np.max(np.abs(trace.u[:, 3:] - scene.u_des[3:])))
    row['max_u_rad_s'] = [float(x) for x in np.max(np.abs(trace.u), axis=0)]
    row['q1_final_rad'] = float(trace.q[-1, 0])
    row['h_final'] = float(trace.h[-1])
    figures = [
        _figure_3d(scene, trace, out / 'puma_wrist_fig6_3d.png'),
        _figure_velocities(scene, trace, out / 'puma_wrist_fig7_velocities.png'),
        _figure_barrier(trace, out / 'puma_wrist_barrier.png'),
    ]
    return {
        'model': 'single integrator qdot = u, perfectly tracked (Section IV-B)',
        'scenario': scene.scenario.to_json(),
        'runs': [row],
        'paper': {'h_min': PAPER_H_MIN, 'distance_as_printed': PAPER_DISTANCE_TEXT},
        'paper_check': paper_check(scene.scenario),
        'figures': [p.name for p in figures],
    }
