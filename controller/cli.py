"""The ``coach`` command line.

Each module in :mod:`controller.commands` contributes one sub-command through
``register(subparsers)``; the parser sets ``func`` to a callable taking the parsed
arguments and returning an exit status. Errors a user can fix are raised as
:class:`~controller.errors.UsageError` (or ``ValueError``/``OSError`` from the loaders) and printed as one
line, exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from controller import commands
from controller.errors import UsageError

__all__ = ["UsageError", "build_parser", "main"]

logger = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="coach", description="Pepper exercise coach (Subnode-GWR).")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except (UsageError, ValueError, OSError) as exc:
        one_line = str(exc).replace("\r", "\\r").replace("\n", "\\n")
        print(f"coach {args.command}: error: {one_line}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"coach {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
