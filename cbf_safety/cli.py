"""The ``cbf_safety`` command line: demo, replay, sweep, paper, bench, bag-repair.

Exit status: 0 on success, 2 on bad input (one clear line on stderr, no traceback),
1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Callable, Sequence

from cbf_safety.core.errors import BadInputError, ConfigError
from cbf_safety.experiment.closed_loop import METHODS
from cbf_safety.experiment.paths import default_out

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """Argument parser whose usage errors exit 2 with one line, like every bad input."""

    def error(self, message: str) -> None:  # noqa: D102 (argparse API)
        self.exit(EXIT_BAD_INPUT, f'{self.prog}: error: {message}\n')


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text}')
    return value


def _nonnegative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not math.isfinite(value) or value < 0.0:
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {text}')
    return value


def _bag_name(bag: Path) -> str:
    return bag.stem if bag.suffix == '.mcap' else bag.name


def _progress_bar(description: str) -> tuple[Callable[[int, int], None], Callable[[], None]]:
    from tqdm import tqdm
    bars: list[tqdm] = []  # opened at the first cycle, so a refused input prints no bar

    def update(done: int, total: int) -> None:
        if not bars:
            bars.append(tqdm(total=total, unit='cycle', desc=description, leave=False))
        bars[0].n = done
        bars[0].refresh()

    def close() -> None:
        for bar in bars:
            bar.close()
    return update, close


def _print_summary(summary: dict, out: Path) -> None:
    method = ('SSM (ISO/TS 15066)' if summary.get('method') == 'ssm'
              else f"γ = {summary['gamma']:g}")
    at_rest = summary.get('collision_samples_at_rest', 0)
    print(f"{method}: min distance {summary['min_distance_m'] * 1000:.1f} mm, "
          f"collision samples {summary['collision_samples']}"
          f"{f' ({at_rest} with the robot at rest)' if at_rest else ''}, "
          f"fallback cycles {summary['fallback_cycles']}, "
          f"path progress {summary['path_progress']:.2f}, "
          f"tracking RMSE {summary['tracking_rmse_m'] * 1000:.1f} mm, "
          f"filter step median {summary['filter_step_us']['median']:.0f} µs")
    written = [name for name in ('summary.json', 'result', 'barrier.png', 'trajectory.png')
               if (out / name).exists()]
    print(f'results in {out}/ ({", ".join(n + "/" if n == "result" else n for n in written)})')


def _replay(args: argparse.Namespace) -> int:
    from cbf_safety.experiment.plots import plot_barrier, plot_trajectory
    from cbf_safety.experiment.replay import build_config, run_replay
    if not args.bag.exists():
        raise BadInputError(f'bag not found: {args.bag}')
    config = build_config(args.params, args.gamma, args.delay, not args.no_predictor,
                          args.method, args.inputs)
    out = args.out or default_out('replay', _bag_name(args.bag))
    if args.realtime and args.inputs:
        raise BadInputError('--inputs is for the offline replay; live, every TransformStamped, '
                            'PoseArray and MarkerArray topic of the bag is a tracker input')
    if args.realtime:
        try:
            from cbf_safety.ros.live import run_live
        except ModuleNotFoundError:
            return _not_yet('replay --realtime')
        summary = run_live(args.bag, out, args.params, args.gamma, args.delay,
                           not args.no_predictor, layout=args.layout, method=args.method)
    else:
        update, close = _progress_bar(f'replay {_bag_name(args.bag)}')
        try:
            summary, log, _ = run_replay(args.bag, out, config, progress=update)
        finally:
            close()
        runs = [(config.filter.gamma, log)]
        plot_barrier(runs, out / 'barrier.png', f'Barrier — {_bag_name(args.bag)}')
        plot_trajectory(runs, (config.task.line_start, config.task.line_end),
                        out / 'trajectory.png', f'Flange trajectory — {_bag_name(args.bag)}')
    _print_summary(summary, out)
    return EXIT_OK


def _sweep(args: argparse.Namespace) -> int:
    from cbf_safety.experiment.replay import build_config
    from cbf_safety.experiment.sweep import run_sweep
    if not args.bag.exists():
        raise BadInputError(f'bag not found: {args.bag}')
    config = build_config(args.params, None, args.delay, not args.no_predictor, args.method,
                          args.inputs)
    if config.method == 'ssm':
        print('note: SSM has no gamma; each gamma of the sweep gives the same SSM run')
    out = args.out or default_out('sweep', _bag_name(args.bag))
    summaries = run_sweep(args.bag, out, args.gamma, config)
    print(f"{'gamma':>6} {'min dist mm':>11} {'min h':>8} {'collisions':>10} "
          f"{'fallbacks':>9} {'progress':>8} {'rmse mm':>7}")
    for s in summaries:
        h = 'n/a' if s['min_barrier'] is None else f"{s['min_barrier']:.4f}"
        print(f"{s['gamma']:>6g} {s['min_distance_m'] * 1000:>11.1f} {h:>8} "
              f"{s['collision_samples']:>10d} {s['fallback_cycles']:>9d} "
              f"{s['path_progress']:>8.2f} {s['tracking_rmse_m'] * 1000:>7.1f}")
    print(f'results in {out}/ (summary.csv, barrier.png, trajectory.png, gamma_<G>/)')
    return EXIT_OK


def _compare(args: argparse.Namespace) -> int:
    from cbf_safety.experiment.compare import method_label, run_compare
    from cbf_safety.experiment.replay import build_config
    for bag in args.bags:
        if not bag.exists():
            raise BadInputError(f'bag not found: {bag}')
    config = build_config(args.params, None, args.delay, not args.no_predictor,
                          inputs=args.inputs)
    out = args.out or default_out('compare', _bag_name(args.bags[0]))
    rows = run_compare(args.bags, out, config, args.gamma)
    print(f"{'bag':<18} {'method':<11} {'min dist mm':>11} {'contacts':>8} {'at rest':>7} "
          f"{'progress':>8} {'stopped':>7} {'speed m/s':>9}")
    for r in rows:
        print(f"{r['bag']:<18} {method_label(r):<11} {r['min_distance_m'] * 1000:>11.1f} "
              f"{r['collision_samples']:>8d} {r['collision_samples_at_rest']:>7d} "
              f"{r['path_progress']:>8.2f} {r['time_at_rest']:>7.0%} "
              f"{r['mean_speed_m_s']:>9.3f}")
    print(f'results in {out}/ (compare.csv, compare.png)')
    return EXIT_OK


def _paper(args: argparse.Namespace) -> int:
    from cbf_safety.paper import run_example
    out = args.out or default_out('paper', args.name)
    report, path = run_example(args.name, out)
    for run in report.get('runs', []):
        print(f"γ = {run['gamma']:g}: min barrier {run['min_barrier']:.4g}, "
              f"violated {run['violated']}")
    print(f'wrote {path} and the figures in {out}/')
    return EXIT_OK


def _bag_repair(args: argparse.Namespace) -> int:
    from cbf_safety.experiment.bag_repair import repair_bag
    out = args.out or args.bag.with_name(_bag_name(args.bag) + '_repaired')
    report = repair_bag(args.bag, out)
    topics = ', '.join(f'{topic} {count}' for topic, count in sorted(report.messages.items()))
    print(f'recovered {report.total} messages ({topics}); data ended: {report.stopped_at}')
    print(f'wrote {out}/')
    return EXIT_OK


def _not_yet(command: str) -> int:
    print(f'cbf_safety {command}: not yet available in this version', file=sys.stderr)
    return EXIT_FAILURE


def _demo(args: argparse.Namespace) -> int:
    try:
        from cbf_safety.ros.live import run_demo
    except ModuleNotFoundError:
        return _not_yet('demo')
    return run_demo(args.out, args.layout)


def _bench(args: argparse.Namespace) -> int:
    try:
        from cbf_safety.bench.report import run_bench
    except ModuleNotFoundError:
        return _not_yet('bench')
    report = run_bench(quick=args.quick, live=not args.no_live)
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + '\n')
    failed = any(row['part'] == 'live' and row['status'] == 'failed' for row in report['rows'])
    return EXIT_FAILURE if failed else EXIT_OK


def layout_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--layout``: how the live nodes run (with ``demo`` and ``replay --realtime``)."""
    from cbf_safety.ros.experiment_run import DEFAULT_LAYOUT, LAYOUTS
    parser.add_argument('--layout', choices=LAYOUTS, default=DEFAULT_LAYOUT,
                        help='live nodes in one process (pipeline, the default: fewer cores, '
                             'lower latency) or each its own process (separate)')


def build_parser() -> argparse.ArgumentParser:
    """Build the parser with one sub-command per row of the command table."""
    from cbf_safety.paper import EXAMPLES
    parser = _Parser(prog='cbf_safety', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)

    demo = sub.add_parser('demo', help='run every node over DDS on the bundled bag, report')
    demo.add_argument('--out', type=Path, help='output folder (default: a new one in runs/)')
    layout_option(demo)
    demo.set_defaults(run=_demo)

    def experiment_options(p: argparse.ArgumentParser, many: bool = False) -> None:
        if many:
            p.add_argument('bags', type=Path, nargs='+', metavar='BAG',
                           help='rosbag2 folders or .mcap files')
        else:
            p.add_argument('bag', type=Path, help='rosbag2 folder or .mcap file')
        p.add_argument('--params', type=Path, help='ROS 2 parameter file '
                       '(default: the code defaults = config/experiment.yaml)')
        p.add_argument('--delay', type=_nonnegative, help='command delay tau [s]')
        p.add_argument('--no-predictor', action='store_true',
                       help='do not compensate the delay (the ablation)')
        p.add_argument('--out', type=Path, help='output folder (default: a new one in runs/)')
        p.add_argument('--inputs', nargs='+', metavar='TOPIC',
                       help='the bag topics that are obstacle inputs (default: every '
                            'TransformStamped, PoseArray and MarkerArray topic)')

    def method_option(p: argparse.ArgumentParser) -> None:
        p.add_argument('--method', choices=METHODS,
                       help='safety layer: the CBF filter or ISO/TS 15066 speed and '
                            'separation monitoring (ssm), the industrial baseline (default: '
                            "the parameters' safety_filter.method, cbf)")

    replay = sub.add_parser('replay', help='run the pipeline on a recorded bag')
    experiment_options(replay)
    replay.add_argument('--gamma', type=_positive, help='CBF gain gamma [1/s]')
    replay.add_argument('--realtime', action='store_true',
                        help='go through the ROS nodes over DDS in real time')
    method_option(replay)
    layout_option(replay)
    replay.set_defaults(run=_replay)

    sweep = sub.add_parser('sweep', help='one replay per gamma of the same bag')
    experiment_options(sweep)
    sweep.add_argument('--gamma', type=_positive, nargs='+', required=True,
                       help='the gamma values [1/s]')
    method_option(sweep)
    sweep.set_defaults(run=_sweep)

    compare = sub.add_parser('compare', help='the CBF filter against ISO/TS 15066 SSM on '
                             'the same bags (offline)')
    experiment_options(compare, many=True)
    compare.add_argument('--gamma', type=_positive, nargs='+', default=[1.0, 5.0, 10.0],
                         help='the CBF gains gamma [1/s] (default: 1 5 10)')
    compare.set_defaults(run=_compare)

    paper = sub.add_parser('paper', help="the paper's simulated examples")
    paper.add_argument('name', choices=sorted(EXAMPLES))
    paper.add_argument('--out', type=Path, help='output folder (default: a new one in runs/)')
    paper.set_defaults(run=_paper)

    repair = sub.add_parser('bag-repair', help='recover a bag whose recorder was killed')
    repair.add_argument('bag', type=Path, help='rosbag2 folder or .mcap file')
    repair.add_argument('--out', type=Path, help='new bag folder (default: BAG_repaired)')
    repair.set_defaults(run=_bag_repair)

    bench = sub.add_parser('bench', help='the benchmark table')
    bench.add_argument('--json', type=Path, help='write the rows as JSON here')
    bench.add_argument('--quick', action='store_true', help='fewer samples (under a minute)')
    bench.add_argument('--no-live', action='store_true',
                       help='skip part 4, the nodes over DDS (where ROS cannot run)')
    bench.set_defaults(run=_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line and return its exit status."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args))
    except (BadInputError, ConfigError) as error:
        print(f'cbf_safety {args.command}: {error}', file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f'cbf_safety {args.command}: interrupted', file=sys.stderr)
        return EXIT_FAILURE
    except RuntimeError as error:  # a live run whose nodes failed: said in one line
        print(f'cbf_safety {args.command}: {error}', file=sys.stderr)
        return EXIT_FAILURE


if __name__ == '__main__':
    sys.exit(main())
