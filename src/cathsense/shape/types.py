"""Result types shared by all shape methods."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Per-segment / per-frame status words used in results and output files.
STATUS_OK = "ok"  # method ran and (for iterative methods) converged
STATUS_FALLBACK = "fallback"  # fusion failed on a segment; classic shape used there
STATUS_NOT_CONVERGED = "not_converged"  # solver stopped early but result finite; flagged
STATUS_NO_EM = "no_em"  # no valid EM data for this frame (streaming)
STATUS_INCONSISTENT = "inconsistent"  # EM poses disagree with the fiber shape beyond tolerance


@dataclass(frozen=True)
class ShapeEstimate:
    """A reconstructed catheter centreline for one frame.

    Attributes
    ----------
    s_mm : ndarray, shape (n_points,), mm
        Arc length of each point along the fiber (CONVENTIONS.md), increasing.
    points_mm : ndarray, shape (n_points, 3), mm
        Centreline points, tracker frame {em} (or fiber frame {f} where documented).
    method : str
        ``"traditional"``, ``"fusion"`` or ``"emt"``.
    status : str
        Overall status: ``"ok"`` when every segment is ok, else the worst segment status.
    segment_status : tuple of str
        One status per segment between consecutive EM sensors (empty for single-piece methods).
    info : dict
        Method-specific diagnostics (solver iterations, cost, timings ...).
    """

    s_mm: np.ndarray
    points_mm: np.ndarray
    method: str
    status: str = STATUS_OK
    segment_status: tuple[str, ...] = ()
    info: dict = field(default_factory=dict, compare=False)
