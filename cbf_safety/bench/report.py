"""``cbf_safety bench``: run the parts, compare them with the targets, print and plot.

The parts are :mod:`cbf_safety.bench.offline` (QP, filter step, replay) and
:mod:`cbf_safety.bench.live` (the nodes over DDS); the rows' keys are docs/INTERFACES.md's.
"""

from __future__ import annotations

import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from cbf_safety.bench import live as bench_live
from cbf_safety.bench.offline import (CAPSULE_STEP_SHAPE, EXACT_TOL, FULL_SECONDS, INSTANCES,
                                      QP_SHAPES, QUICK_SECONDS, REPLAY_TARGET, STEP_SHAPES,
                                      TARGETS, bench_qp, bench_replay, bench_step, record_run,
                                      window)
from cbf_safety.experiment.paths import default_out
from cbf_safety.plotting import new_figure, save


def machine() -> str:
    """Describe the machine: CPU, cores, load, and the versions that matter."""
    import daqp  # noqa: F401
    import pinocchio
    import proxsuite
    import scipy
    cpu = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo') as info:
            names = [line.split(':', 1)[1].strip() for line in info
                     if line.startswith('model name')]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    versions = [f'python {platform.python_version()}', f'numpy {np.__version__}',
                f'scipy {scipy.__version__}', f'proxsuite {proxsuite.__version__}',
                f'pinocchio {pinocchio.__version__}', f'daqp {_version("daqp")}']
    try:
        import osqp
        versions.append(f'osqp {osqp.__version__}')
    except ModuleNotFoundError:
        versions.append('osqp not installed')
    load = ', '.join(f'{x:.2f}' for x in os.getloadavg())
    return (f'{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, '
            f'load average {load}; ' + ', '.join(versions))


def _version(package: str) -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version(package)
    except PackageNotFoundError:
        return '?'


def _add_ratios_and_targets(rows: list[dict[str, Any]]) -> None:
    base = {(r['part'], r['m'], r.get('points')): r['median_us'] for r in rows
            if r['solver'] == 'proxqp' and r['part'] in ('qp', 'filter_step')}
    for row in rows:
        key = (row['part'], row['m'], row.get('points'))
        if key in base and base[key] > 0:
            row['ratio'] = row['median_us'] / base[key]
        shape = row['m'] if row['part'] == 'qp' else (row.get('points'), row.get('obstacles'))
        target = TARGETS.get((row['part'], shape))
        own = row['part'] == 'filter_step' or row.get('filter')
        if target and own:
            median, p99 = target
            met = row['median_us'] <= median and (p99 is None or row['p99_us'] <= p99)
            text = f'median ≤ {median:g} µs' + (f', p99 ≤ {p99:g} µs' if p99 else '')
            if row['part'] == 'qp':
                met = met and row['status'] == 'exact'
                text += f', exact to {EXACT_TOL:g}'
            row['target'], row['met'] = text, bool(met)
        if row['part'] == 'replay':
            row['target'] = f'≥ {REPLAY_TARGET:g}× real time'
            row['met'] = bool(row['x_realtime'] >= REPLAY_TARGET)
        if row['part'] == 'live' and row['rate_hz'] in bench_live.TARGET_RATES_HZ:
            limit = bench_live.latency_target_ms(row['rate_hz'])
            latency, missed = row['latency_p99_ms'], row['missed_deadlines']
            row['target'] = f'no missed deadline, latency p99 ≤ {limit:g} ms'
            row['met'] = bool(row['status'] == 'ok' and missed == 0 and latency is not None
                              and latency <= limit)


def format_table(rows: list[dict[str, Any]]) -> str:
    """Return the rows as a fixed-width text table."""
    head = (f"{'part':<12} {'solver':<16} {'m':>4} {'pts×obs':>9} {'median µs':>10} "
            f"{'p99 µs':>9} {'max µs':>9} {'ratio':>6} {'max error':>9} {'status':<8} target")
    lines = [head, '-' * len(head)]

    def number(value: float | None, width: int, digits: int) -> str:
        return f'{"—":>{width}}' if value is None else f'{value:>{width}.{digits}f}'

    for r in rows:
        error = '—' if r['max_error'] is None else f"{r['max_error']:.1e}"
        ratio = f"{r['ratio']:.2f}" if 'ratio' in r else ''
        target = ''
        if 'target' in r:
            target = ('met' if r['met'] else 'NOT met') + f" ({r['target']})"
        if r['part'] == 'replay':
            target = f"{r['x_realtime']:.1f}× real time; " + target
        if r['part'] == 'live':
            if r['status'] == 'failed':
                measured = f"{r['rate_hz']:g} Hz: {r.get('error', 'failed')}"
            else:
                latency = r['latency_p99_ms']
                measured = (f"{r['rate_hz']:g} Hz: {r['missed_deadlines']} missed, latency "
                            f"p99 {'—' if latency is None else f'{latency:.1f}'} ms, "
                            f"{r.get('pipeline_cpu_cores', float('nan')):.2f} cores")
            if 'layout' in r:
                measured = f"{r['layout']}/{r.get('executor', '?')} " + measured
            target = measured + ('; ' + target if target else '; no target')
        if 'unconstrained_share' in r:
            target += f"; no solver needed {100 * r['unconstrained_share']:.0f} %"
            if 'solver_median_us' in r:
                target += (f", else median {r['solver_median_us']:.0f} µs, "
                           f"p99 {r['solver_p99_us']:.0f} µs")
        shape = f"{r['points']}×{r['obstacles']}"
        if r.get('capsules'):  # spheres and link capsules: elements × obstacles
            shape = f"{r['points']}+{r['capsules']}c×{r['obstacles']}"
        lines.append(f"{r['part']:<12} {r['solver'] or '—':<16} {r['m']:>4} {shape:>9} "
                     f"{number(r['median_us'], 10, 1)} {number(r['p99_us'], 9, 1)} "
                     f"{number(r['max_us'], 9, 0)} "
                     f"{ratio:>6} {error:>9} {r['status']:<8} {target}")
    return '\n'.join(lines)


def plot_scaling(rows: list[dict[str, Any]], path: Path) -> Path:
    """Write the scaling plot: QP solve and filter step median (p99 dashed) against m."""
    figure, (left, right) = new_figure(11.0, 4.2, cols=2)
    for axes, part, title in ((left, 'qp', 'QP solve'), (right, 'filter_step', 'filter step')):
        series = [r for r in rows if r['part'] == part]
        for name in dict.fromkeys(r['solver'] for r in series):
            pts = sorted((r['m'], r['median_us'], r['p99_us']) for r in series
                         if r['solver'] == name and (part == 'qp' or r['points'] == 8
                                                     or r['m'] == 1))
            if not pts:
                continue
            m, med, p99 = (np.array(col) for col in zip(*pts))
            line, = axes.loglog(m, med, 'o-', label=name)
            axes.loglog(m, p99, '--', color=line.get_color(), alpha=0.5)
        axes.set_xlabel('CBF rows m (control points × obstacle points)')
        axes.set_ylabel('time [µs] (median; p99 dashed)')
        axes.set_title(f'{title} against m')
        axes.grid(True, which='both', alpha=0.3)
        axes.legend(fontsize=7)
    return save(figure, path)


def run_bench(quick: bool = False, out: Path | None = None,
              sizes: tuple[int, ...] | None = None, live: bool = True) -> dict[str, Any]:
    """Run the benchmark, print the table, write the scaling plot; return the JSON content.

    Args:
        quick: fewer seconds of the bag and fewer instances (under a minute).
        out: folder for the scaling plot and the live runs' logs; default a new one under
            ./runs/.
        sizes: the m of part 1 (default all of :data:`QP_SHAPES`).
        live: run part 4, the nodes over DDS (after the others, on an otherwise idle
            bench process).

    Returns:
        ``{"machine": ..., "rows": [...], "plot": ...}`` as docs/INTERFACES.md describes.
    """
    started = time.perf_counter()
    host = machine()
    seconds = QUICK_SECONDS if quick else FULL_SECONDS
    rows: list[dict[str, Any]] = [bench_replay(seconds)]
    shapes = [(m, QP_SHAPES[m]) for m in sizes or tuple(QP_SHAPES)]
    shapes += [(None, shape) for shape in STEP_SHAPES if shape not in QP_SHAPES.values()]
    for m, (points, obstacles) in shapes:
        cycles, qps = record_run(seconds, points, obstacles)
        count = INSTANCES.get(points * obstacles, INSTANCES[8])[0 if quick else 1]
        part = window(cycles, count)
        if m is not None:
            rows.extend(bench_qp(m, qps[part], quick))
        rows.extend(bench_step(cycles[part], points, obstacles))
    points, obstacles = CAPSULE_STEP_SHAPE  # the bundled arm as it runs: spheres and capsules
    cycles, _ = record_run(seconds, points, obstacles, capsules=True)
    part = window(cycles, INSTANCES[256][0 if quick else 1])
    rows.extend(bench_step(cycles[part], points, obstacles, capsules=True))
    if out is None:
        out = default_out('bench', 'quick' if quick else 'full')
    out.mkdir(parents=True, exist_ok=True)
    if live:
        rows.extend(bench_live.run_live_part(quick, out.resolve()))
    _add_ratios_and_targets(rows)
    plot = plot_scaling(rows, out.resolve() / 'scaling.png')
    print(f'machine: {host}')
    print(format_table(rows))
    print(f'scaling plot: {plot}  ({time.perf_counter() - started:.0f} s)')
    return {'machine': host, 'rows': rows, 'plot': str(plot)}
