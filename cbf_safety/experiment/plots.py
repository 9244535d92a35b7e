"""Figures of the experiment: barrier over time per γ (Fig. 13) and the flange path (Fig. 14)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from cbf_safety.experiment.closed_loop import ClosedLoopLog
from cbf_safety.plotting import new_figure, save


def _label(gamma: float) -> str:
    return f'γ = {gamma:g}'


def plot_barrier(runs: Sequence[tuple[float, ClosedLoopLog]], path: Path,
                 title: str = '') -> Path:
    """Fig. 13: min over the control points of h(t), one line per γ, with h = 0 in black."""
    figure, (top, bottom) = new_figure(8.0, 6.0, 2, 1, sharex=True,
                                       gridspec_kw={'height_ratios': [2, 1]})
    for gamma, log in runs:
        t = log.t - log.t[0]
        finite = np.where(np.isfinite(log.barrier), log.barrier, np.inf)
        h = finite.min(axis=1)
        h[~np.isfinite(h)] = np.nan  # stale cycles: no barrier, a gap in the line
        top.plot(t, h, lw=1.0, label=_label(gamma))
        bottom.plot(t, log.distance_actual.min(axis=1), lw=1.0, label=_label(gamma))
    for axes in (top, bottom):
        axes.axhline(0.0, color='black', lw=1.0)
        axes.grid(alpha=0.3)
    top.set_ylabel('min_i h(d, ḋ) [m]\n(filter, margin included)')
    bottom.set_ylabel('actual distance [m]')
    bottom.set_xlabel('time [s]')
    top.set_ylim(-0.05, 0.5)
    top.legend(loc='upper right', ncol=min(len(runs), 6), fontsize=8)
    top.set_title(title or 'Barrier over time per γ (paper Fig. 13)')
    return save(figure, path)


def plot_trajectory(runs: Sequence[tuple[float, ClosedLoopLog]], line: tuple[np.ndarray,
                    np.ndarray], path: Path, title: str = '') -> Path:
    """Fig. 14: flange path per γ (commanded solid, actual dashed), nominal line, obstacle."""
    figure, views = new_figure(11.0, 5.0, 1, 2)
    start, end = line
    for axes, (i, j), name in zip(views, [(1, 0), (1, 2)], ['top view', 'front view']):
        obstacle = runs[0][1].obstacle_recorded
        axes.plot(obstacle[:, i], obstacle[:, j], ':', color='deepskyblue', lw=1.0,
                  label='obstacle')
        for k, (gamma, log) in enumerate(runs):
            colour = f'C{k}'
            axes.plot(log.flange_cmd[:, i], log.flange_cmd[:, j], '-', color=colour, lw=1.0,
                      label=f'{_label(gamma)} commanded')
            axes.plot(log.flange_actual[:, i], log.flange_actual[:, j], '--', color=colour,
                      lw=1.0, label=f'{_label(gamma)} actual')
        axes.plot([start[i], end[i]], [start[j], end[j]], '-', color='black', lw=2.0,
                  label='nominal')
        axes.set_xlabel('xyz'[i] + ' [m]')
        axes.set_ylabel('xyz'[j] + ' [m]')
        axes.set_title(name)
        axes.set_aspect('equal', adjustable='datalim')
        axes.grid(alpha=0.3)
    views[1].legend(loc='center left', bbox_to_anchor=(1.02, 0.5), fontsize=7)
    figure.suptitle(title or 'Flange trajectory per γ (paper Fig. 14)')
    return save(figure, path)
