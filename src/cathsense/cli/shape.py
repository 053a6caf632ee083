"""`cathsense shape` (placeholder until implemented)."""

from __future__ import annotations


def register(subparsers) -> None:
    p = subparsers.add_parser("shape", help="(not implemented yet)")
    p.set_defaults(func=run)


def run(args) -> int:
    raise NotImplementedError("cathsense shape is not implemented yet")
