"""`cathsense simulate` (placeholder until implemented)."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser("simulate", help="(not implemented yet)")
    p.set_defaults(func=run)


def run(args) -> int:
    raise NotImplementedError("cathsense simulate is not implemented yet")
