"""Fast evaluation of every shape method on the bench's sweep (issue 10): a table
method x family x tip twist, with and without EM errors.

    python benchmarks/sweep_shape.py                       # 10 frames per shape, everything
    python benchmarks/sweep_shape.py --families shape-3d --twists 0 30 90 --no-distortion
    python benchmarks/sweep_shape.py --methods classic joint --per-shape --margin joint
    python benchmarks/sweep_shape.py --kinds growing localized reversing   # tuning bench

Cells are ``mean (worst frame)`` in mm: distance of the dense true centreline to the estimate.
``--margin joint`` adds joint's worst margin over the best other method per family and twist.
Not a timing benchmark (the ms per frame it prints are indicative only).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from cathsense.experiments.shape_sweep import (
    SWEEP_TWISTS_DEG,
    MethodRun,
    family_names,
    margin_table,
    run_sweep,
    summary_table,
)
from cathsense.shape.methods import shape_method_names


def parse_method(text: str) -> MethodRun:
    """``name`` or ``label=name:opt=value,opt=value`` (values parsed as int/float/bool/str)."""
    label, _, rest = text.partition("=") if "=" in text.split(":")[0] else (text, "", text)
    name, _, opts = rest.partition(":")
    options = {}
    for item in filter(None, opts.split(",")):
        k, _, v = item.partition("=")
        for conv in (int, float):
            try:
                options[k] = conv(v)
                break
            except ValueError:
                pass
        else:
            options[k] = {"true": True, "false": False}.get(v.lower(), v)
    return MethodRun(label, name, options)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=10, help="frames per shape (default 10)")
    p.add_argument("--families", nargs="+", default=list(family_names()),
                   choices=family_names())
    p.add_argument("--twists", nargs="+", type=float, default=list(SWEEP_TWISTS_DEG),
                   help="tip twist levels, deg")
    p.add_argument("--kinds", nargs="+", default=["growing"],
                   choices=["growing", "localized", "reversing"],
                   help="twist profile shapes on the tuning bench")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--no-distortion", action="store_true", help="EM errors off only")
    g.add_argument("--distortion-only", action="store_true", help="EM errors on only")
    p.add_argument("--methods", nargs="+", default=None,
                   help=f"methods (default: all registered, {', '.join(shape_method_names())}); "
                   "'label=name:opt=v,...' for options")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--per-shape", action="store_true", help="also a row per shape")
    p.add_argument("--margin", metavar="METHOD", help="worst margin of METHOD over the others")
    p.add_argument("--progress", action="store_true")
    a = p.parse_args(argv)
    dists = (False,) if a.no_distortion else (True,) if a.distortion_only else (False, True)
    methods = None if a.methods is None else [parse_method(m) for m in a.methods]
    t0 = time.perf_counter()
    res = run_sweep(a.families, twists_deg=a.twists, distortions=dists, twist_kinds=a.kinds,
                    methods=methods, n_frames=a.frames, seed=a.seed, progress=a.progress)
    wall = time.perf_counter() - t0
    print(f"# shape sweep: {a.frames} frames per shape, seed {a.seed}; mean (worst frame), mm")
    print()
    print(summary_table(res))
    if a.per_shape:
        print()
        print(summary_table(res, per_shape=True))
    if a.margin:
        print()
        print(f"## {a.margin}: worst margin over the best other method (mm, + = worse)")
        print()
        print(margin_table(res, a.margin))
    ms = {}
    for r in res:
        ms.setdefault(r.method, []).append(r.ms_per_frame)
    print()
    print("ms per frame (median over shapes): " + ", ".join(
        f"{k} {np.median(v):.1f}" for k, v in ms.items()) + f"; wall {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
