"""Shape errors as in the seed paper: ground-truth points to the closest point of the estimate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cathsense._checks import check_array
from cathsense.curves.polyline import closest_distances

__all__ = ["ShapeErrors", "shape_errors"]


@dataclass(frozen=True)
class ShapeErrors:
    """Errors of one estimated shape against ground truth, mm.

    Attributes
    ----------
    mean, std, max : float, mm
        Over the ground-truth points of the distance to the closest point of the estimated
        polyline (point to segment).
    tip : float, mm
        Distance between the estimated tip (last point) and the true tip (last truth point).
    distances : ndarray, shape (q,), mm
        The per-truth-point distances.
    """

    mean: float
    std: float
    max: float
    tip: float
    distances: np.ndarray = field(repr=False, compare=False)


def shape_errors(estimated_points, truth_points) -> ShapeErrors:
    """Errors of an estimated centreline against ground-truth points (seed paper III-B/C).

    For each ground-truth point (the fiducials in 3D, dense points in 2D) the distance to the
    closest point of the estimated polyline, point to segment.

    Parameters
    ----------
    estimated_points : ndarray, shape (n, 3), mm
        The estimate, ordered from base to tip, same frame as the truth.
    truth_points : ndarray, shape (q, 3), mm
        Ground-truth points ordered from base to tip (the last one is the tip).

    Returns
    -------
    ShapeErrors
    """
    est = check_array(estimated_points, "estimated_points", (None, 3), min_len=1)
    truth = check_array(truth_points, "truth_points", (None, 3), min_len=1)
    d = closest_distances(truth, est)
    tip = float(np.linalg.norm(est[-1] - truth[-1]))
    return ShapeErrors(mean=float(d.mean()), std=float(d.std()), max=float(d.max()), tip=tip,
                       distances=d)
