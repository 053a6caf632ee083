"""Every shape method on catheters that neither bench has: 2, 5 and 6 EM sensors, sparse and
dense gratings (a robustness probe for issue 10's "recordings the project has never seen").

    python benchmarks/probe_catheters.py --seeds 0-2

Each probe is a :class:`cathsense.sim.scenarios.families.FamilySpec` (random shapes drawn by
the seed, twist 10-60 deg of a random kind, the bench's core-geometry errors and noise), run
with EM errors off and on; 3 shapes per seed, 10 frames each. Per probe: each method's mean
error, joint's margin over the best of classic, bezier and emt (mean, worst, draws over +0.05
mm), joint's worst frame and its status counts. Nothing here is tuned on.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

import numpy as np

from cathsense.experiments.shape_sweep import default_methods, evaluate_scenario
from cathsense.sim.scenarios import families
from sweep_seeds import parse_seeds

FamilySpec = families.FamilySpec

#: name -> (gratings, spacing mm, sensors, planar, inflections, plane turns, turn deg, kappa
#: range 1/mm, plane drift deg, twist deg range)
PROBES = {
    "probe-2-sensors": FamilySpec(32, 12.5, 2, False, (1, 2), (1, 2), (30.0, 90.0),
                                  (0.004, 0.010), 60.0, (10.0, 60.0)),
    "probe-5-sensors": FamilySpec(40, 12.5, 5, False, (2, 4), (2, 3), (40.0, 110.0),
                                  (0.008, 0.014), 120.0, (10.0, 60.0)),
    "probe-6-sensors-planar": FamilySpec(30, 15.0, 6, True, (2, 4), kappa_max=(0.006, 0.012),
                                         twist_deg=(10.0, 60.0)),
    "probe-sparse-12-gratings": FamilySpec(12, 35.0, 3, False, (1, 2), (1, 2), (30.0, 90.0),
                                           (0.004, 0.009), 60.0, (10.0, 60.0)),
    "probe-dense-80-gratings": FamilySpec(80, 5.0, 3, False, (1, 3), (1, 2), (30.0, 90.0),
                                          (0.008, 0.016), 90.0, (10.0, 60.0)),
}
OTHERS = ("classic", "bezier", "emt")
MARGIN_MM = 0.05


@contextlib.contextmanager
def probe_families():
    """The probes registered beside the reporting families (restored afterwards)."""
    saved = families.FAMILIES
    families.FAMILIES = {**saved, **PROBES}
    try:
        yield
    finally:
        families.FAMILIES = saved


def probe(name: str, seeds, em_errors: bool) -> str:
    per: dict = {}
    for seed in seeds:
        sc = families.shape_family(name, seed=seed, distortion=em_errors, n_cases=3,
                                   duration_s=0.2)
        for r in evaluate_scenario(sc, default_methods(), n_frames=10, family=name,
                                   distortion=em_errors):
            per.setdefault((seed, r.case), {})[r.method] = r
    methods = [m.label for m in default_methods()]
    mean = {m: np.mean([float(np.mean(d[m].frame_mean_mm)) for d in per.values()])
            for m in methods}
    margin = np.array([float(np.mean(d["joint"].frame_mean_mm))
                       - min(float(np.mean(d[m].frame_mean_mm)) for m in OTHERS)
                       for d in per.values()])
    status: dict = {}
    for d in per.values():
        for k, n in d["joint"].status.items():
            status[k] = status.get(k, 0) + n
    worst = max(d["joint"].max_mm for d in per.values())
    return (f"| {name} | {'on' if em_errors else 'off'} | {len(per)} | "
            + " | ".join(f"{mean[m]:.3f}" for m in methods)
            + f" | {margin.mean():+.3f} | {margin.max():+.3f} | "
            f"{int(np.sum(margin > MARGIN_MM))} | {worst:.2f} | {status} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="0-2", help="e.g. 0-2 or 0,3,5-7")
    p.add_argument("--probes", nargs="+", default=list(PROBES), choices=list(PROBES))
    args = p.parse_args(argv)
    methods = [m.label for m in default_methods()]
    print("| probe | EM errors | draws | " + " | ".join(methods)
          + " | joint margin mean | worst | over +0.05 | joint worst point, mm | status |")
    print("|---" * (len(methods) + 8) + "|")
    with probe_families():
        for name in args.probes:
            for em in (False, True):
                print(probe(name, parse_seeds(args.seeds), em), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
