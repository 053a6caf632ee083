"""The contact-localization paper's experiments on the simulation bench (Table I, Fig. 4, 6).

``contact-2d`` runs the scenarios contact-2d-one and contact-2d-two, ``contact-3d`` runs
contact-3d-two. Per scenario: curvature from the wavelengths (fiber model), free-space models
trained and calibrated on the training sweep, then every trial analysed with the proposed
method and DiC (same e_k detection).

Reporting, as in the paper: contact locations are collected in the hold phase (the last
``HOLD_S`` seconds of each trial, when no force increases any more); per frame, when more
contacts than forces are found, the estimate closest to each ground-truth contact is chosen
(``chosen``); the stricter ``ordered`` number pairs the first estimates, distal first, with the
forces. The reported location of a trial is the median over its hold frames. Localization is
scored on the method's output in those frames whether or not the detector fired
(``candidates``, i.e. given contact), and the detection is scored separately: detection time
(first frame with e_k above the threshold after the first force onset) and the false-positive
rate on held-out free-space frames (the trials before their first onset; never training
frames), for the default threshold and for the paper's mean-of-e_k threshold.

Summary keys: ``proposed_mean_error_mm``, ``dic_mean_error_mm`` (chosen, over all contacts of
all scenarios), ``proposed_mean_error_ordered_mm``, ``dic_mean_error_ordered_mm``,
``mean_detection_time_s``, ``false_positive_rate``, ``detected_fraction`` (trials detected),
the same two for the paper threshold (``..._paper``), ``sensed_length_mm``,
``proposed_error_percent``; and per scenario under ``scenarios``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cathsense._progress import progress_bar
from cathsense.contact import (
    ContactSettings,
    calibrate_model,
    localize_contacts,
    train_free_space_model,
)
from cathsense.experiments.report import ExperimentReport
from cathsense.fiber import curvature_from_wavelengths

#: Hold phase: the last seconds of each trial (all forces at their plateau).
HOLD_S = 0.4

EXPERIMENT_SCENARIOS = {"contact-2d": ("contact-2d-one", "contact-2d-two"),
                        "contact-3d": ("contact-3d-two",)}

#: Localization variants scored (the first two fill Table I; the others are the ablation).
VARIANTS = {
    "proposed": ContactSettings(),
    "dic": ContactSettings(method="dic"),
    "eq. 9 k_act, eq. 8 start, hinge": ContactSettings(actuation="mean", distal="eq8"),
    "eq. 8 start, joint k_act, hinge": ContactSettings(distal="eq8"),
    "paper as printed (eq. 8 mean, eq. 9)": ContactSettings(actuation="mean", refine="none",
                                                            distal="eq8"),
    "eq. 8 literal sum, eq. 9": ContactSettings(actuation="mean", refine="none", distal="eq8",
                                                normalization="sum"),
    "proposed, Algorithm 2 on the magnitude of k_ext": ContactSettings(segment_on="magnitude"),
}

#: Detection variants: (detector, threshold method).
DETECTORS = {
    "profile residual (default)": ("profile", "quantile"),
    "e_k, LOO quantile": ("e_k", "quantile"),
    "e_k, paper (mean)": ("e_k", "mean"),
}

#: The paper's numbers (Table I / Fig. 6 / text), mm and s.
PAPER = {"proposed_mean_error_mm": 6.1, "dic_mean_error_mm": 18.0, "detection_time_s": 0.44}


def _match(estimates, truth, chosen: bool):
    """Errors (len(truth),) of one frame's estimates against the true contacts (distal first)."""
    est = [float(e) for e in estimates if np.isfinite(e)]
    err = np.full(len(truth), np.nan)
    if chosen:
        free = list(est)
        for j, t in enumerate(truth):
            if not free:
                break
            i = int(np.argmin([abs(e - t) for e in free]))
            err[j] = abs(free.pop(i) - t)
    else:
        for j, t in enumerate(truth):
            if j < len(est):
                err[j] = abs(est[j] - t)
    return err


def _loc(estimates, truth, chosen: bool):
    """Reported locations (len(truth),) of one frame."""
    est = [float(e) for e in estimates if np.isfinite(e)]
    out = np.full(len(truth), np.nan)
    free = list(est)
    for j, t in enumerate(truth):
        if not free:
            break
        i = int(np.argmin([abs(e - t) for e in free])) if chosen else 0
        out[j] = free.pop(i)
    return out


def _scenario(name: str, seed: int, quick: bool, progress: bool, out_dir: Path, figs: list):
    from cathsense.sim.scenarios import SCENARIOS

    sc = SCENARIOS[name](seed=seed, progress=False)
    layout = sc.config.fiber
    s = layout.grating_s_mm
    mode = "central" if layout.has_central_core else "common_mode"
    train = curvature_from_wavelengths(sc.training.wavelengths_nm, sc.reference_nm, layout,
                                       mode=mode)
    model = calibrate_model(train_free_space_model(train, s, layout.core_angles_rad))
    trials = sc.trials
    if quick:
        trials = [next(t for t in trials if t.bending == b) for b in ("left", "right")]
    rows = []
    fp = {d: [0, 0] for d in DETECTORS}
    for ti, trial in enumerate(progress_bar(trials, desc=name, enabled=progress, unit="trial")):
        k = curvature_from_wavelengths(trial.wavelengths_nm, sc.reference_nm, layout, mode=mode)
        t = trial.time_s
        truth = [float(x) for x in trial.contact_s_mm]
        onset = float(np.min(trial.onset_time_s))
        pre = t < onset
        hold = t >= t[-1] - HOLD_S + 1e-9
        row = {"name": trial.name, "bending": trial.bending, "truth": truth}
        for label, (detector, how) in DETECTORS.items():
            b = localize_contacts(model, k, detector=detector, threshold_method=how)
            fp[label][0] += int(b.in_contact[pre].sum())
            fp[label][1] += int(pre.sum())
            hit = np.flatnonzero(b.in_contact & (t >= onset))
            row[f"detection:{label}"] = float(t[hit[0]] - onset) if hit.size else np.nan
            row[f"hold_in_contact:{label}"] = float(b.in_contact[hold].mean())
        res = {}
        for method, settings in VARIANTS.items():
            b = localize_contacts(model, k[hold], settings, keep_error_matrix=method == "proposed")
            res[method] = b
            row[f"{method}_extra"] = float(np.median(np.isfinite(b.candidates_s_mm).sum(axis=1))
                                           - len(truth))
            for chosen in (True, False):
                key = "chosen" if chosen else "ordered"
                cand = b.candidates_s_mm
                locs = np.array([_loc(c, truth, chosen) for c in cand])
                errs = np.array([_match(c, truth, chosen) for c in cand])
                row[f"{method}_{key}_loc"] = np.array(
                    [np.nanmedian(locs[:, j]) if np.isfinite(locs[:, j]).any() else np.nan
                     for j in range(len(truth))])
                row[f"{method}_{key}_err"] = np.array(
                    [np.nanmedian(errs[:, j]) if np.isfinite(errs[:, j]).any() else np.nan
                     for j in range(len(truth))])
        row["detection_s"] = row["detection:profile residual (default)"]
        row["detection_paper_s"] = row["detection:e_k, paper (mean)"]
        rows.append(row)
        if ti == 0 or (len(truth) == 2 and ti == len(trials) - 1):
            full = localize_contacts(model, k)
            tag = f"{name}-{trial.name}"
            figs.append(_plots(out_dir, tag, s, res["proposed"], k[hold], -1, truth, t,
                               full.statistic, model, trial.onset_time_s))
    summary = {"false_positives": {d: v[0] for d, v in fp.items()},
               "held_out_free_space_frames": int(next(iter(fp.values()))[1]),
               "thresholds_per_mm": {d: float(model.calibration[
                   f"threshold_{det}" + ("_mean" if how == "mean" else "")])
                   for d, (det, how) in DETECTORS.items()}}
    return rows, summary, model


def _plots(out_dir, tag, s, b, k, f, truth, t, statistic, model, onsets):
    from cathsense.plot.contact import plot_detection, plot_error_matrix, plot_profiles

    return [
        plot_error_matrix(out_dir / f"{tag}-error-matrix.png", b.error_matrix[f], s,
                          title=f"E_k, {tag}, hold phase"),
        plot_profiles(out_dir / f"{tag}-profiles.png", s, k[f], b.k_act[f], b.k_ext[f],
                      contacts_mm=[c for c in b.candidates_s_mm[f] if np.isfinite(c)],
                      truth_mm=truth, title=f"{tag}, hold phase"),
        plot_detection(out_dir / f"{tag}-detection.png", t, statistic,
                       model.calibration["threshold_profile"], onsets_s=onsets,
                       title=f"{tag}: profile residual", ylabel="profile residual (1/m)"),
    ]


def _fmt(x, nd=0):
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _table(name: str, rows: list) -> str:
    two = len(rows[0]["truth"]) == 2
    head = ("| bending | truth distal | truth other | DiC distal | DiC other | proposed distal | "
            "proposed other | detection (s) | detection, paper e_k (s) |")
    lines = [f"**{name}** (contact locations in mm; estimates chosen closest to ground truth)",
             "", head, "|" + "---|" * 9]
    for r in rows:
        tr = r["truth"] + [np.nan] * (2 - len(r["truth"]))
        d = list(r["dic_chosen_loc"]) + [np.nan] * (2 - len(r["truth"]))
        p = list(r["proposed_chosen_loc"]) + [np.nan] * (2 - len(r["truth"]))
        lines.append(f"| {r['bending']} | {_fmt(tr[0])} | {_fmt(tr[1]) if two else '-'} | "
                     f"{_fmt(d[0])} | {_fmt(d[1]) if two else '-'} | {_fmt(p[0])} | "
                     f"{_fmt(p[1]) if two else '-'} | {_fmt(r['detection_s'], 2)} | "
                     f"{_fmt(r['detection_paper_s'], 2)} |")
    return "\n".join(lines)


def _errors(rows, method, key):
    e = np.concatenate([r[f"{method}_{key}_err"] for r in rows])
    return e


def run_contact_experiment(name: str, out_dir, *, seed: int = 0, quick: bool = False,
                           progress: bool = True) -> ExperimentReport:
    """Reproduce the contact paper's 2D or 3D experiment on the simulation bench.

    Parameters
    ----------
    name : {"contact-2d", "contact-3d"}
    out_dir : path-like
        Receives ``report.md`` and the PNG figures.
    seed : int
        Seed of the simulation bench.
    quick : bool
        One left- and one right-bending trial per scenario (a smoke run).
    progress : bool
        tqdm progress bars.

    Returns
    -------
    ExperimentReport
        ``summary`` keys in the module docstring.
    """
    if name not in EXPERIMENT_SCENARIOS:
        raise ValueError(f"expected an experiment in {tuple(EXPERIMENT_SCENARIOS)}, got {name!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    figs: list = []
    per, all_rows, sums = {}, [], {}
    for sc_name in EXPERIMENT_SCENARIOS[name]:
        rows, summ, model = _scenario(sc_name, seed, quick, progress, out, figs)
        per[sc_name] = (rows, summ)
        all_rows += rows
        sums[sc_name] = summ
    sensed = float(model.grating_s_mm[-1] - model.grating_s_mm[0])

    def mean(x):
        x = np.asarray(x, dtype=float)
        return float(np.nanmean(x)) if np.isfinite(x).any() else float("nan")

    err = {m: {k: _errors(all_rows, m, k) for k in ("chosen", "ordered")} for m in VARIANTS}
    n_fp = sum(s["held_out_free_space_frames"] for s in sums.values())
    det = {}
    for d in DETECTORS:
        times = np.array([r[f"detection:{d}"] for r in all_rows])
        det[d] = {"mean_detection_time_s": mean(times),
                  "detected_fraction": float(np.isfinite(times).mean()),
                  "false_positive_rate": sum(s["false_positives"][d] for s in sums.values())
                  / max(n_fp, 1)}
    default = det["profile residual (default)"]
    paper_det = det["e_k, paper (mean)"]
    summary = {
        "experiment": name, "seed": seed, "quick": quick, "sensed_length_mm": sensed,
        "proposed_mean_error_mm": mean(err["proposed"]["chosen"]),
        "dic_mean_error_mm": mean(err["dic"]["chosen"]),
        "proposed_mean_error_ordered_mm": mean(err["proposed"]["ordered"]),
        "dic_mean_error_ordered_mm": mean(err["dic"]["ordered"]),
        "proposed_extra_contacts": mean([r["proposed_extra"] for r in all_rows]),
        "dic_extra_contacts": mean([r["dic_extra"] for r in all_rows]),
        "proposed_missing": int(np.isnan(err["proposed"]["chosen"]).sum()),
        "dic_missing": int(np.isnan(err["dic"]["chosen"]).sum()),
        "mean_detection_time_s": default["mean_detection_time_s"],
        "detected_fraction": default["detected_fraction"],
        "false_positive_rate": default["false_positive_rate"],
        "mean_detection_time_paper_s": paper_det["mean_detection_time_s"],
        "detected_fraction_paper": paper_det["detected_fraction"],
        "false_positive_rate_paper": paper_det["false_positive_rate"],
        "held_out_free_space_frames": int(n_fp),
        "detectors": det,
        "variants_mean_error_mm": {m: mean(err[m]["chosen"]) for m in VARIANTS},
        "variants_mean_error_ordered_mm": {m: mean(err[m]["ordered"]) for m in VARIANTS},
        "variants_extra_contacts": {m: mean([r[f"{m}_extra"] for r in all_rows])
                                    for m in VARIANTS},
        "runtime_s": time.perf_counter() - t0,
    }
    summary["proposed_error_percent"] = 100 * summary["proposed_mean_error_mm"] / sensed
    summary["scenarios"] = {}
    fig6 = {}
    for sc_name, (rows, summ) in per.items():
        dist = {m: mean([r[f"{m}_chosen_err"][0] for r in rows]) for m in ("proposed", "dic")}
        other = {m: mean([r[f"{m}_chosen_err"][1] for r in rows if len(r["truth"]) > 1])
                 for m in ("proposed", "dic")}
        summary["scenarios"][sc_name] = {
            **summ,
            "proposed_mean_error_mm": mean(np.concatenate([r["proposed_chosen_err"]
                                                           for r in rows])),
            "dic_mean_error_mm": mean(np.concatenate([r["dic_chosen_err"] for r in rows])),
            "proposed_distal_error_mm": dist["proposed"], "dic_distal_error_mm": dist["dic"],
            "proposed_other_error_mm": other["proposed"], "dic_other_error_mm": other["dic"]}
        fig6[f"{sc_name} distal"] = {"DiC": dist["dic"], "proposed": dist["proposed"]}
        if np.isfinite(other["proposed"]) or np.isfinite(other["dic"]):
            fig6[f"{sc_name} other"] = {"DiC": other["dic"], "proposed": other["proposed"]}
    from cathsense.plot.contact import plot_error_summary

    figs_flat = [p for group in figs for p in group]
    figs_flat.append(plot_error_summary(out / f"{name}-error-summary.png", fig6,
                                        title=f"{name}: mean localization error (Fig. 6)"))
    tables = [_table(sc, rows) for sc, (rows, _) in per.items()]
    fig6_lines = ["| contacts | DiC (mm) | proposed (mm) |", "|---|---|---|"]
    fig6_lines += [f"| {k} | {_fmt(v['DiC'], 1)} | {_fmt(v['proposed'], 1)} |"
                   for k, v in fig6.items()]
    S = summary
    headline = [
        "| quantity | this bench | paper |", "|---|---|---|",
        f"| proposed mean error, closest estimate (mm) | {_fmt(S['proposed_mean_error_mm'], 1)} "
        f"({_fmt(S['proposed_error_percent'], 1)} % of {sensed:.0f} mm) | 6.1 (1.6 %) |",
        f"| DiC mean error, closest estimate (mm) | {_fmt(S['dic_mean_error_mm'], 1)} | 18.0 |",
        f"| proposed / DiC, first estimates in order (mm) | "
        f"{_fmt(S['proposed_mean_error_ordered_mm'], 1)} / "
        f"{_fmt(S['dic_mean_error_ordered_mm'], 1)} | - |",
        f"| contacts without an estimate (proposed / DiC) | {S['proposed_missing']} / "
        f"{S['dic_missing']} | - |",
        f"| extra contacts per trial, beyond the forces (proposed / DiC) | "
        f"{_fmt(S['proposed_extra_contacts'], 2)} / {_fmt(S['dic_extra_contacts'], 2)} | "
        "some (Fig. 5) |",
        f"| mean detection time, default detector (s) | {_fmt(S['mean_detection_time_s'], 2)} "
        f"({100 * S['detected_fraction']:.0f} % of trials detected) | 0.44 |",
        f"| free-space false positives, default detector | "
        f"{100 * S['false_positive_rate']:.1f} % of {n_fp} held-out frames | - |",
    ]
    det_lines = ["| detector | mean detection time (s) | trials detected | "
                 "held-out free-space false positives |", "|---|---|---|---|"]
    det_lines += [f"| {d} | {_fmt(v['mean_detection_time_s'], 2)} | "
                  f"{100 * v['detected_fraction']:.0f} % | {100 * v['false_positive_rate']:.1f} %"
                  f" |" for d, v in det.items()]
    abl_lines = ["| localization variant | mean error, closest (mm) | mean error, in order (mm) | "
                 "extra contacts per trial |", "|---|---|---|---|"]
    abl_lines += [f"| {m} | {_fmt(S['variants_mean_error_mm'][m], 1)} | "
                  f"{_fmt(S['variants_mean_error_ordered_mm'][m], 1)} | "
                  f"{_fmt(S['variants_extra_contacts'][m], 2)} |" for m in VARIANTS]
    text = "\n\n".join(["\n".join(headline), *tables,
                        "Fig. 6 summary (mean error, closest estimate):\n\n"
                        + "\n".join(fig6_lines),
                        "Detection (time from the first force onset to the first frame above "
                        "the threshold):\n\n" + "\n".join(det_lines),
                        "Localization ablation (all contacts, hold phase):\n\n"
                        + "\n".join(abl_lines)])
    md = [f"# {name}: contact localization on the simulation bench (seed {seed}"
          f"{', quick' if quick else ''})", "",
          "Method and choices: docs/contact.md. Locations are medians over the hold phase "
          f"(last {HOLD_S} s of each trial). Where more contacts than forces are found, the "
          "estimate closest to ground truth is chosen (as the paper does); the stricter number "
          "pairs the first estimates in order. Localization is scored on the method's output in "
          "the hold frames whether or not the detector fired; detection is scored separately. "
          "Held-out free space = the trial frames before the first force onset (never training "
          "frames).", "", text, ""]
    md += [f"![{p.stem}]({p.name})" for p in figs_flat]
    markdown = "\n".join(md) + "\n"
    report_path = out / "report.md"
    report_path.write_text(markdown)
    return ExperimentReport(markdown=markdown, tables=text, figures=tuple(figs_flat),
                            report_path=report_path, summary=summary)
