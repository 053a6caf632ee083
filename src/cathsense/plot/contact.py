"""Figures of the contact experiments (contact-localization paper Fig. 4 and 6), Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cathsense.plot._figure import new_figure, save_figure


def plot_error_matrix(path, E, grating_s_mm, *, title: str = "") -> Path:
    """E_k (eq. 6) as a heat map, 1/m. ``E`` (N, N) in 1/mm, rows = gratings, cols = models."""
    s = np.asarray(grating_s_mm)
    fig = new_figure(figsize=(5, 4.2))
    ax = fig.subplots()
    im = ax.imshow(np.asarray(E) * 1e3, origin="lower", cmap="viridis", aspect="auto",
                   extent=(s[0], s[-1], s[0], s[-1]))
    fig.colorbar(im, ax=ax, label="E_k (1/m)")
    ax.set_xlabel("model input grating s (mm)")
    ax.set_ylabel("grating s (mm)")
    ax.set_title(title or "error matrix E_k")
    return save_figure(fig, path)


def plot_profiles(path, grating_s_mm, k_m, k_act, k_ext, *, contacts_mm=(), truth_mm=(),
                  title: str = "") -> Path:
    """|k_m|, |k_act|, |k_ext| along s (paper Fig. 4c-d); inputs (N, 2) in 1/mm."""
    s = np.asarray(grating_s_mm)
    fig = new_figure(figsize=(6, 3.6))
    ax = fig.subplots()
    for k, lab, col in ((k_m, "k_m", "tab:blue"), (k_act, "k_act", "tab:orange"),
                        (k_ext, "k_ext", "tab:red")):
        ax.plot(s, np.linalg.norm(k, axis=-1) * 1e3, "o-", ms=3, label=lab, color=col)
    for i, c in enumerate(contacts_mm):
        ax.axvline(c, color="green" if i == 0 else "red", ls="--", lw=1,
                   label="estimated" if i == 0 else None)
    for c in truth_mm:
        ax.axvline(c, color="k", ls=":", lw=1)
    ax.set_xlabel("s (mm)")
    ax.set_ylabel("curvature magnitude (1/m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_detection(path, time_s, e_k, threshold, *, onsets_s=(), paper_threshold=None,
                   title: str = "", ylabel: str = "e_k (1/m)") -> Path:
    """A detection statistic (1/mm) over time with the threshold(s) and the force onsets
    (paper Fig. 4b)."""
    fig = new_figure(figsize=(6, 3))
    ax = fig.subplots()
    ax.plot(time_s, np.asarray(e_k) * 1e3, color="tab:orange", label="statistic")
    ax.axhline(threshold * 1e3, color="k", ls="--", lw=1, label="threshold (default)")
    if paper_threshold is not None:
        ax.axhline(paper_threshold * 1e3, color="gray", ls=":", lw=1, label="threshold (paper)")
    for t in onsets_s:
        ax.axvline(t, color="tab:blue", lw=1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_error_summary(path, errors: dict, *, title: str = "") -> Path:
    """Mean localization error per experiment and method (paper Fig. 6).

    ``errors``: {experiment: {method: mean error mm}}.
    """
    names = list(errors)
    methods = sorted({m for v in errors.values() for m in v})
    x = np.arange(len(names))
    w = 0.8 / max(len(methods), 1)
    fig = new_figure(figsize=(6, 3.4))
    ax = fig.subplots()
    for j, m in enumerate(methods):
        ax.bar(x + j * w, [errors[n].get(m, np.nan) for n in names], w, label=m)
    ax.set_xticks(x + 0.4 - w / 2, names, fontsize=8)
    ax.set_ylabel("mean localization error (mm)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return save_figure(fig, path)
