"""The ``cbf_safety`` command line: demo, replay, sweep, paper, bench.

Exit status: 0 on success, 2 on bad input (one clear line on stderr, no traceback),
1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from cbf_safety.core.errors import BadInputError, ConfigError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2


class _Parser(argparse.ArgumentParser):
    """Argument parser whose usage errors exit 2 with one line, like every bad input."""

    def error(self, message: str) -> None:  # noqa: D102 (argparse API)
        self.exit(EXIT_BAD_INPUT, f'cbf_safety: error: {message}\n')


def _not_yet(name: str) -> Callable[[argparse.Namespace], int]:
    def run(_args: argparse.Namespace) -> int:
        print(f'cbf_safety {name}: not yet implemented', file=sys.stderr)
        return EXIT_FAILURE
    return run


def build_parser() -> argparse.ArgumentParser:
    """Build the parser with one sub-command per row of the command table."""
    parser = _Parser(prog='cbf_safety', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)

    demo = sub.add_parser('demo', help='run every node over DDS on the bundled bag')
    demo.set_defaults(run=_not_yet('demo'))

    replay = sub.add_parser('replay', help='run the pipeline on a recorded bag')
    replay.set_defaults(run=_not_yet('replay'))

    sweep = sub.add_parser('sweep', help='one replay per gamma of the same bag')
    sweep.set_defaults(run=_not_yet('sweep'))

    paper = sub.add_parser('paper', help="the paper's simulated examples")
    paper.set_defaults(run=_not_yet('paper'))

    bench = sub.add_parser('bench', help='the benchmark table')
    bench.set_defaults(run=_not_yet('bench'))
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


if __name__ == '__main__':
    sys.exit(main())
