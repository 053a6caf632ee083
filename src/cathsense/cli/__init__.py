"""Command-line interface: ``cathsense <subcommand> ...``.

A thin layer: each subcommand lives in its own module here, exposes ``register(subparsers)``
which adds its parser and sets ``func=run`` (a function ``run(args) -> int``), and calls plain
library functions. :func:`main` is the console script and is callable in-process by tests.
"""

from __future__ import annotations

import argparse
import logging
import sys

from cathsense import __version__
from cathsense.cli import contacts, demo, experiment, shape, simulate, stream

#: Subcommand modules, in the order they appear in ``cathsense --help``.
SUBCOMMANDS = (demo, simulate, shape, contacts, experiment, stream)


class CLIError(Exception):
    """An error to report to the user as one line, without a traceback (exit code 2)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cathsense",
        description="Catheter shape and contact sensing: multi-core FBG fiber + EM tracking.",
    )
    parser.add_argument("--version", action="version", version=f"cathsense {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the process exit code (0 ok, 1 failure, 2 bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (CLIError, ValueError, FileNotFoundError) as exc:
        # Bad input: one clear line, no traceback (the message names file, row, column).
        print(f"cathsense {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
