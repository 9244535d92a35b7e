"""``cbf_safety sweep``: one offline replay per γ of the same recording (Figs. 13 and 14)."""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

from tqdm import tqdm

from cbf_safety.experiment.closed_loop import ClosedLoopLog, ExperimentConfig
from cbf_safety.experiment.plots import plot_barrier, plot_trajectory
from cbf_safety.experiment.replay import run_replay

CSV_COLUMNS = ('gamma', 'duration_s', 'cycles', 'min_distance_m', 'min_barrier',
               'collision_samples', 'infeasible_cycles', 'fallback_cycles', 'path_progress',
               'tracking_rmse_m', 'qp_solve_us_median', 'qp_solve_us_p99', 'qp_solve_us_max',
               'filter_step_us_median', 'filter_step_us_p99', 'filter_step_us_max')


def gamma_folder(gamma: float) -> str:
    """Folder name of one γ's run: ``gamma_<G>`` with G as written by ``%g``."""
    return f'gamma_{gamma:g}'


def _row(summary: dict[str, Any]) -> dict[str, Any]:
    row = {k: summary[k] for k in CSV_COLUMNS if k in summary}
    for key in ('qp_solve_us', 'filter_step_us'):
        for stat, value in summary[key].items():
            row[f'{key}_{stat}'] = value
    return row


def run_sweep(bag: Path, out: Path, gammas: Sequence[float], config: ExperimentConfig,
              show_progress: bool = True) -> list[dict[str, Any]]:
    """Replay ``bag`` once per γ; write per-γ results, summary.csv and the two figures."""
    out.mkdir(parents=True, exist_ok=True)
    summaries: list[dict[str, Any]] = []
    runs: list[tuple[float, ClosedLoopLog]] = []
    with tqdm(total=len(gammas), unit='run', disable=not show_progress,
              desc=f'sweep {bag.name}') as bar:
        for gamma in gammas:
            bar.set_postfix_str(f'gamma={gamma:g}')
            run_config = replace(config, filter=replace(config.filter, gamma=float(gamma)))
            summary, log, _ = run_replay(bag, out / gamma_folder(gamma), run_config)
            summaries.append(summary)
            runs.append((float(gamma), log))
            bar.update(1)
    with (out / 'summary.csv').open('w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        for summary in summaries:
            writer.writerow(_row(summary))
    predictor = 'on' if config.use_predictor else 'off'
    title = f'{bag.name}: τ = {config.delay_s:g} s, predictor {predictor}'
    plot_barrier(runs, out / 'barrier.png', f'Barrier per γ — {title}')
    plot_trajectory(runs, (config.task.line_start, config.task.line_end), out / 'trajectory.png',
                    f'Flange trajectory per γ — {title}')
    return summaries
