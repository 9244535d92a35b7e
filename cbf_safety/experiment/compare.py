"""``cbf_safety compare``: the CBF filter (several γ) against ISO/TS 15066 SSM on the same bags.

Safety *and* efficiency, the paper's title, measured: each bag is replayed offline once per
γ with the filter of eq. (18) and once with speed and separation monitoring
(:mod:`cbf_safety.core.separation_monitor`, ``replay --method ssm``), in the same loop
(tracker, predictor, supervisor, joint limits, simulated delayed robot). Per run:

- ``min_distance_m``: smallest surface distance of the actual arm to the recorded obstacle;
- ``collision_samples``: cycles in contact, and ``collision_samples_at_rest`` of them with
  every joint at rest (the obstacle walked into a stopped arm);
- ``path_progress``: the share of the line the task covered against an unhindered run;
- ``time_at_rest``: the share of cycles with every joint at rest (< 1 mrad/s);
- ``mean_speed_m_s``: the flange's path length over the run's duration.

Written: ``OUT/compare.csv`` (one row per bag and method) and ``OUT/compare.png``.
"""

from __future__ import annotations

import csv
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from tqdm import tqdm

from cbf_safety.experiment.bag_io import read_obstacles
from cbf_safety.experiment.closed_loop import (ClosedLoopLog, ExperimentConfig, at_rest,
                                               collisions_at_rest, run_closed_loop_samples,
                                               summarize)
from cbf_safety.plotting import new_figure, save

COLUMNS = ('bag', 'method', 'gamma', 'min_distance_m', 'collision_samples',
           'collision_samples_at_rest', 'path_progress', 'time_at_rest', 'mean_speed_m_s',
           'duration_s')
"""compare.csv's columns (``gamma`` empty for SSM)."""


def run_metrics(log: ClosedLoopLog, config: ExperimentConfig) -> dict[str, Any]:
    """Return the comparison's figures of one run (see the module docstring)."""
    summary = summarize(log, config.filter.gamma)
    duration = summary['duration_s']
    path = float(np.linalg.norm(np.diff(log.flange_actual, axis=0), axis=1).sum())
    return {
        'method': config.method,
        'gamma': config.filter.gamma if config.method == 'cbf' else None,
        'min_distance_m': summary['min_distance_m'],
        'collision_samples': summary['collision_samples'],
        'collision_samples_at_rest': collisions_at_rest(log),
        'path_progress': summary['path_progress'],
        'time_at_rest': float(np.mean(at_rest(log))),
        'mean_speed_m_s': path / duration if duration > 0 else 0.0,
        'duration_s': duration,
    }


def run_compare(bags: Sequence[Path], out: Path, config: ExperimentConfig,
                gammas: Sequence[float], show_progress: bool = True) -> list[dict[str, Any]]:
    """Replay every bag with the CBF filter at each γ and with SSM; write the CSV and PNG."""
    methods = [replace(config, method='cbf', filter=replace(config.filter, gamma=float(g)))
               for g in gammas] + [replace(config, method='ssm')]
    runs = [(bag, method) for bag in bags for method in methods]  # by bag, SSM last
    rows: list[dict[str, Any]] = []
    recordings = {bag: read_obstacles(bag, config.inputs, config.input_radii)[0]
                  for bag in bags}  # bad bags refused first
    with tqdm(total=len(runs), unit='run', disable=not show_progress, desc='compare') as bar:
        for bag, run_config in runs:
            label = (f'γ={run_config.filter.gamma:g}' if run_config.method == 'cbf'
                     else 'ssm')
            bar.set_postfix_str(f'{Path(bag).name} {label}')
            log = run_closed_loop_samples(run_config, recordings[bag])
            rows.append({'bag': Path(bag).name, **run_metrics(log, run_config)})
            bar.update(1)
    out.mkdir(parents=True, exist_ok=True)
    with (out / 'compare.csv').open('w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ('' if row[k] is None else row[k]) for k in COLUMNS})
    plot_compare(rows, out / 'compare.png')
    return rows


def method_label(row: dict[str, Any]) -> str:
    """Return the row's method as shown: ``CBF γ=5`` or ``SSM``."""
    return f"CBF γ={row['gamma']:g}" if row['method'] == 'cbf' else 'SSM'


def plot_compare(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Plot grouped bars per bag and method: distance, progress, time at rest, mean speed."""
    bags = list(dict.fromkeys(row['bag'] for row in rows))
    methods = list(dict.fromkeys(method_label(row) for row in rows))
    panels = (('min_distance_m', 'min distance [mm]', 1000.0),
              ('path_progress', 'path progress', 1.0),
              ('time_at_rest', 'time at rest [share]', 1.0),
              ('mean_speed_m_s', 'mean flange speed [m/s]', 1.0))
    figure, axes = new_figure(11.0, 7.0, 2, 2)
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(bags))
    by_run = {(row['bag'], method_label(row)): row for row in rows}
    for panel, (key, label, factor) in zip(axes.ravel(), panels):
        for k, method in enumerate(methods):
            runs = [by_run.get((bag, method)) for bag in bags]
            values = [np.nan if r is None else r[key] * factor for r in runs]
            colour = 'tab:red' if method == 'SSM' else f'C{k}'
            bars = panel.bar(x + (k - (len(methods) - 1) / 2) * width, values, width,
                             label=method, color=colour)
            if key == 'min_distance_m':
                contacts = [0 if r is None else r['collision_samples'] for r in runs]
                for bar, count in zip(bars, contacts):
                    if count:
                        panel.annotate(f'{count}\ncontacts', (bar.get_x() + bar.get_width() / 2,
                                                              bar.get_height()),
                                       ha='center', va='top', fontsize=7)
        panel.axhline(0.0, color='black', lw=0.8)
        panel.set_xticks(x, bags, fontsize=8, rotation=20, ha='right')
        panel.set_ylabel(label)
        panel.grid(axis='y', alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    figure.suptitle('CBF filter against ISO/TS 15066 speed and separation monitoring '
                    '(same recordings, same loop)')
    return save(figure, path)
