"""Joint's margin over the best other shape method across many bench seeds (issue 10): is a
miss of the sweep a draw or a bias?

    python benchmarks/sweep_seeds.py --seeds 0-9 --families shape-2d-3 shape-2d-4 shape-3d \
        --twists 0 55 --out /tmp/seeds.jsonl
    python benchmarks/sweep_seeds.py --summarise /tmp/seeds.jsonl

The seed redraws the noise, the fiber's core geometry errors and, with EM errors on, which
sensor is distorted, the distortion's direction and each sensor's mounting sign (the tuning
bench's mechanics and twist profiles stay; the reporting families also redraw their shapes and
twist kinds). Each seed is one :func:`cathsense.experiments.shape_sweep.run_sweep` (EM errors
off and on); its per-shape results go to ``--out`` as JSON lines (one per seed) as they finish,
so an interrupted run can still be summarised. The table pools shapes x seeds per family, EM
setting and twist: joint - min(other methods) per shape (mean, median, fraction within +0.05
mm, worst with its shape and seed), the fraction of draws where joint is behind each other
method, and each method's mean.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from cathsense.experiments.shape_sweep import family_names, result_records, run_sweep
from sweep_shape import parse_method

MARGIN_MM = 0.05


def parse_seeds(text: str) -> list[int]:
    """``"0-9"`` or ``"0,3,5-7"`` -> the list of seeds."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def summarise(records, method: str = "joint", *, against=None,
              per_shape: bool = False) -> str:
    """Markdown table over shapes x seeds (records: dicts of result_records + ``seed``) of
    ``method``'s margin over the best of ``against`` (default: every other label; the other
    labels get a mean column only); ``per_shape``: a row per shape (over the seeds)."""
    cells: dict = {}
    for r in records:
        key = (r["family"] + (f" {r['case']}" if per_shape else ""), r["distortion"],
               r["twist_kind"], r["twist_deg"])
        cells.setdefault(key, {}).setdefault((r["seed"], r["case"]), {})[r["method"]] = \
            r["mean_mm"]
    labels = list(dict.fromkeys(r["method"] for r in records))
    others = [m for m in labels if m != method and (not against or m in against)]
    extra = [m for m in labels if m != method and m not in others]
    head = ["family", "EM errors", "twist deg", "draws", "margin mean", "median",
            f"within +{MARGIN_MM:g}", f"over +{MARGIN_MM:g}, vs", "worst (shape, seed)"] + \
        [f"behind {o}" for o in others] + [f"{m} mean" for m in [method] + others + extra]
    rows = []
    for (fam, dist, kind, tw), draws in cells.items():
        draws = {k: v for k, v in draws.items()
                 if method in v and set(others) | set(extra) <= set(v)}
        if not draws:
            continue
        keys = sorted(draws)
        mine = np.array([draws[k][method] for k in keys])
        oth = {o: np.array([draws[k][o] for k in keys]) for o in others}
        marg = mine - np.min(np.vstack(list(oth.values())), axis=0)
        w = int(np.argmax(marg))
        names = np.array(others)[np.argmin(np.vstack(list(oth.values())), axis=0)]
        over = ", ".join(f"{int(np.sum((marg > MARGIN_MM) & (names == o)))} {o}"
                         for o in others if np.any((marg > MARGIN_MM) & (names == o)))
        label = f"{tw:g}" + ("" if kind in (None, "growing") else f" {kind}")
        rows.append([fam, "on" if dist else "off", label, str(len(keys)),
                     f"{marg.mean():+.3f}", f"{np.median(marg):+.3f}",
                     f"{np.mean(marg <= MARGIN_MM):.0%}", over or "-",
                     f"{marg[w]:+.3f} ({keys[w][1]}, {keys[w][0]})"] +
                    [f"{np.mean(mine > oth[o]):.0%}" for o in others] +
                    [f"{mine.mean():.3f}"] + [f"{oth[o].mean():.3f}" for o in others] +
                    [f"{np.mean([draws[k][o] for k in keys]):.3f}" for o in extra])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-9"),
                   help="e.g. 0-9 or 0,3,5-7")
    p.add_argument("--families", nargs="+", default=["shape-2d-3", "shape-2d-4", "shape-3d"],
                   choices=family_names())
    p.add_argument("--twists", nargs="+", type=float, default=[0.0, 55.0])
    p.add_argument("--kinds", nargs="+", default=["growing"],
                   choices=["growing", "localized", "reversing"],
                   help="twist profiles on the tuning bench")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--distortion-only", action="store_true", help="EM errors on only")
    p.add_argument("--out", help="append per-seed JSON lines here")
    p.add_argument("--summarise", nargs="+", metavar="JSONL",
                   help="only print the table of earlier runs")
    p.add_argument("--per-shape", action="store_true", help="a row per shape (over seeds)")
    p.add_argument("--methods", nargs="+", default=None,
                   help="as sweep_shape.py --methods (default: every registered method)")
    p.add_argument("--method", default="joint", help="the label whose margin is tabled")
    p.add_argument("--against", nargs="+", default=None,
                   help="labels it is compared with (default: every other label)")
    a = p.parse_args(argv)
    if a.summarise:
        recs = [r for f in a.summarise for line in open(f) for r in json.loads(line)["results"]]
        print(summarise(recs, a.method, against=a.against, per_shape=a.per_shape))
        return 0
    recs = []
    dists = (True,) if a.distortion_only else (False, True)
    for seed in a.seeds:
        t0 = time.perf_counter()
        res = run_sweep(a.families, twists_deg=a.twists, distortions=dists,
                        twist_kinds=tuple(a.kinds), n_frames=a.frames, seed=seed,
                        methods=None if a.methods is None else [parse_method(m)
                                                                for m in a.methods])
        rs = [dict(r, seed=seed) for r in result_records(res)]
        recs += rs
        if a.out:
            with open(a.out, "a") as f:
                f.write(json.dumps({"seed": seed, "families": a.families, "results": rs}) + "\n")
        print(f"# seed {seed}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    print(f"# joint - min(others) over shapes x seeds {a.seeds[0]}..{a.seeds[-1]} "
          f"({len(a.seeds)} seeds), {a.frames} frames per shape; mm")
    print()
    print(summarise(recs, a.method, against=a.against, per_shape=a.per_shape))
    return 0


if __name__ == "__main__":
    sys.exit(main())
