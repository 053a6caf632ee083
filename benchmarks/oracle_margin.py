"""The true centreline as a shape method: how close can any estimator come to issue 10's margin?

    python benchmarks/oracle_margin.py --families shape-2d-3 shape-2d-4 shape-3d --seeds 0-9 \
        --out /tmp/oracle.jsonl
    python benchmarks/oracle_margin.py --summarise /tmp/oracle.jsonl

Per shape and seed (10 frames, the bench's EM errors on unless ``--no-em-errors``), the mean
error of classic, bezier, emt and joint, and of an *oracle*: the true centreline, which knows
the shape, the twist, the fiber's calibration and the sensors' mounted arc lengths exactly,
registered rigidly onto the measured EM poses (the weighted pose registration of
:mod:`cathsense.registration.rigid`, with the classic method's tangent lever and with a lever of
``sigma_p / sigma_t`` = 95 mm, joint's EM weighting). The oracle's error is what is left of the
EM noise and field distortion after a rigid fit; an estimator behind the best other method where
the oracle is not behind it loses by its shape, not by luck; where the oracle itself is more
than ``--margin`` behind, the best other method's shape error cancelled the EM errors by chance.
The last column, "fiber intrinsic", is the error of the shape integrated from the true, noise-free
curvature at the gratings, fitted onto the truth: what no method that reads the gratings sees.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from cathsense.experiments.shape_sweep import (
    TRUTH_STEP_MM,
    bench_scenario,
    family_names,
    polyline_distances,
)
from cathsense.fiber import curvature_from_wavelengths
from cathsense.registration.rigid import default_tangent_lever, pose_points, register_points
from cathsense.shape.classic import shape_in_fiber_frame
from cathsense.shape.methods import reconstruct_frames
from cathsense.tracker import em_poses_at
from sweep_seeds import parse_seeds

METHODS = ("classic", "bezier", "emt", "joint")
OTHERS = ("classic", "bezier", "emt")
#: joint's default EM weighting as a tangent lever: 0.5 mm / 0.3 deg.
JOINT_LEVER_MM = 0.5 / np.deg2rad(0.3)
#: EM samples before the first frame, as ``run_sweep`` records them (the same draws).
LEAD_FRAMES = 5


def oracle_error(truth_pts, sensor_pos, sensor_tan, pos, tan, lever_mm) -> float:
    """Mean distance (mm) of the true centreline, registered onto one frame's EM poses, to itself.

    ``truth_pts`` (n, 3), ``sensor_pos`` / ``sensor_tan`` (m, 3) the true sensor poses,
    ``pos`` / ``tan`` (m, 3) the measured ones; ``lever_mm`` None: the classic method's lever.
    """
    lev = float(default_tangent_lever(pos)) if lever_mm is None else float(lever_mm)
    xform = register_points(pose_points(sensor_pos, sensor_tan, lev), pose_points(pos, tan, lev))
    return float(polyline_distances(truth_pts, xform.apply(truth_pts)).mean())


def intrinsic_error(case, grating_s_mm) -> float:
    """Mean distance (mm) to the truth of the shape integrated from the TRUE curvature at the
    gratings (noise-free, twist-free, exact calibration; cubic interpolation between gratings),
    rigidly fitted onto the true centreline at the same arc lengths: the part of the shape that
    the gratings do not sample."""
    g = np.asarray(grating_s_mm, dtype=float)
    fc = shape_in_fiber_frame(case.truth.curvature[0], g, step_mm=1.0)
    s = np.minimum(g[0] + np.arange(fc.points_mm.shape[0]), g[-1])
    true = np.stack([np.interp(s, case.truth_s_mm, case.truth_points_mm[:, i])
                     for i in range(3)], axis=1)
    xform = register_points(fc.points_mm, true)
    return float(np.linalg.norm(xform.apply(fc.points_mm) - true, axis=1).mean())


def run(family: str, seed: int, twist_deg: float, em_errors: bool, n_frames: int):
    """One record per shape of the family at this seed."""
    sc = bench_scenario(family, seed=seed, twist_deg=twist_deg, distortion=em_errors,
                        duration_s=max(0.15, (n_frames + 2 * LEAD_FRAMES) / 100.0))
    fiber, tracker = sc.config.fiber, sc.config.tracker
    g, s_nominal = fiber.grating_s_mm, tracker.sensor_s_mm
    for case in sc.cases:
        poses = em_poses_at(case.fbg_time_s, case.em_time_s, case.em_sensor,
                            case.em_positions_mm, case.em_tangents, tracker.n_sensors)
        frames = np.flatnonzero(poses.valid)[:n_frames]
        k = curvature_from_wavelengths(case.wavelengths_nm[frames], sc.reference_nm, fiber)
        pos = poses.positions_mm[frames]
        tan = poses.tangents[frames] / np.linalg.norm(poses.tangents[frames], axis=-1,
                                                      keepdims=True)
        every = max(1, int(round(TRUTH_STEP_MM / np.median(np.diff(case.truth_s_mm)))))
        keep = np.unique(np.r_[np.arange(0, case.truth_s_mm.size, every),
                               case.truth_s_mm.size - 1])
        truth = case.truth_points_mm[keep]
        rec = {"family": family, "seed": seed, "shape": case.name, "twist_deg": twist_deg,
               "em_errors": em_errors}
        for m in METHODS:
            ests = reconstruct_frames(m, k, g, s_nominal, pos, tan)
            rec[m] = float(np.mean([polyline_distances(truth, e.points_mm).mean()
                                    for e in ests]))
        sp = case.truth.sensor_positions_mm[0]
        st = case.truth.sensor_rotations[0][:, :, 2]
        for label, lever in (("oracle_classic_lever", None), ("oracle_joint_lever",
                                                              JOINT_LEVER_MM)):
            rec[label] = float(np.mean([oracle_error(truth, sp, st, pos[i], tan[i], lever)
                                        for i in range(frames.size)]))
        rec["fiber_intrinsic"] = intrinsic_error(case, g)
        yield rec


def summarise(records, margin_mm: float) -> str:
    """Per family and shape: means, and how many draws are more than ``margin_mm`` behind the
    best other method, for joint and for the oracle."""
    lines = ["| family | shape | draws | joint | best other | oracle | joint - oracle | joint "
             f"over +{margin_mm:g} | oracle over +{margin_mm:g} | fiber intrinsic |",
             "|---" * 10 + "|"]
    fams = sorted({r["family"] for r in records})
    for fam in fams:
        rs_f = [r for r in records if r["family"] == fam]
        for shape in sorted({r["shape"] for r in rs_f}) + ["all"]:
            rs = [r for r in rs_f if shape in ("all", r["shape"])]
            col = {k: np.array([r[k] for r in rs]) for k in (*METHODS, "oracle_joint_lever")}
            best = np.min([col[m] for m in OTHERS], axis=0)
            orc = col["oracle_joint_lever"]
            lines.append(
                f"| {fam} | {shape} | {len(rs)} | {col['joint'].mean():.3f} | {best.mean():.3f} "
                f"| {orc.mean():.3f} | {np.mean(col['joint'] - orc):+.3f} | "
                f"{int(np.sum(col['joint'] - best > margin_mm))} | "
                f"{int(np.sum(orc - best > margin_mm))} | "
                f"{np.mean([r['fiber_intrinsic'] for r in rs]):.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--families", nargs="+", default=["shape-2d-3", "shape-2d-4", "shape-3d"],
                   choices=family_names())
    p.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 0,3,5-7")
    p.add_argument("--twist", type=float, default=0.0, help="tip twist, deg (default 0)")
    p.add_argument("--no-em-errors", action="store_true", help="EM errors off")
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--margin", type=float, default=0.05, help="mm (issue 10: 0.05)")
    p.add_argument("--out", help="append JSON lines here")
    p.add_argument("--summarise", nargs="+", metavar="JSONL", help="only tabulate earlier runs")
    args = p.parse_args(argv)
    if args.summarise:
        records = [json.loads(line) for f in args.summarise for line in open(f) if line.strip()]
    else:
        records = []
        out = open(args.out, "a") if args.out else None
        for fam in args.families:
            for seed in parse_seeds(args.seeds):
                for rec in run(fam, seed, args.twist, not args.no_em_errors, args.frames):
                    records.append(rec)
                    if out:
                        out.write(json.dumps(rec) + "\n")
                        out.flush()
            print(f"{fam} done", file=sys.stderr)
    print(summarise(records, args.margin))
    return 0


if __name__ == "__main__":
    sys.exit(main())
