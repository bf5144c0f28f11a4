"""The `forcechains` command. Each subcommand lives in its own module with `register(sub)`.

Errors raised on purpose (ForceChainsError) print one line `forcechains: error: ...` and exit 2.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import ForceChainsError

# One line per subcommand module (forcechains/cli/<name>.py); each defines register(subparsers).
COMMANDS = (
    "bench",
    "pack",
    "app",
    "collapse",
    "sweep",
    "percolation",
    "snooker",
    "qmodel",
    "correlations",
    "reproduce",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line naming the problem (exit code 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = OneLineParser(
        prog="forcechains",
        description="Force networks in static granular matter (Ostojic, Somfai & Nienhuis, Nature 2006).",
    )
    parser.add_argument("--version", action="version", version=f"forcechains {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except ForceChainsError as exc:
        print(f"forcechains: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("forcechains: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
