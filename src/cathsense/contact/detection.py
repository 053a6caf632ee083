"""Contact detection: the error matrix E_k (eq. 6), its mean e_k (eq. 7) and the threshold.

The threshold is calibrated on free-space data. The paper's choice, the mean of e_k in free
space, is available as ``method="mean"``; it flags about half of the free-space frames as
contact by construction. The default, ``method="quantile"``, takes a high quantile of
*leave-one-out* e_k over the training frames (each frame predicted by a model that does not
contain it: e_k of a training frame against a kNN model that holds it is optimistic, zero
with distance weighting) times a safety margin.
"""

from __future__ import annotations

import numpy as np

from cathsense.contact.models import FreeSpaceModel

#: Threshold calibration methods.
THRESHOLD_METHODS = ("quantile", "mean")

#: Default quantile of leave-one-out free-space e_k and margin factor for the threshold.
DEFAULT_QUANTILE = 0.995
DEFAULT_MARGIN = 1.5


def error_matrix(curvature, profiles, *, valid=None) -> np.ndarray:
    """The error matrix E_k of eq. 6.

    Parameters
    ----------
    curvature : ndarray, shape (..., N, 2), 1/mm, fiber frame
        Measured curvature k_m at the gratings.
    profiles : ndarray, shape (..., N, N, 2), 1/mm
        ``profiles[..., j, i]`` = curvature at grating i predicted by free-space model j
        (:meth:`FreeSpaceModel.predict`).
    valid : ndarray of bool, shape (..., N), optional
        Gratings to use; rows and columns of the others are NaN.

    Returns
    -------
    E : ndarray, shape (..., N, N), 1/mm
        ``E[..., i, j]`` = |k_m(i) - k~_j(i)|: measured at grating i against model j (eq. 6).

    References
    ----------
    Contact-localization paper, eq. 6.
    """
    k = np.asarray(curvature, dtype=float)
    p = np.asarray(profiles, dtype=float)
    diff = k[..., :, None, :] - np.swapaxes(p, -2, -3)  # [..., i, j, :]
    e = np.sqrt((diff**2).sum(axis=-1))
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        e = np.where(v[..., :, None] & v[..., None, :], e, np.nan)
    return e


def mean_error(E) -> np.ndarray:
    """e_k of eq. 7: the mean of E_k over its (valid, non-NaN) entries.

    Parameters
    ----------
    E : ndarray, shape (..., N, N), 1/mm

    Returns
    -------
    e_k : ndarray, shape (...), 1/mm (NaN where no entry is valid)
    """
    e = np.asarray(E, dtype=float)
    ok = np.isfinite(e)
    n = ok.sum(axis=(-1, -2))
    total = np.where(ok, e, 0.0).sum(axis=(-1, -2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, total / np.maximum(n, 1), np.nan)


def smooth_causal(values, window: int) -> np.ndarray:
    """Causal moving mean over the last ``window`` frames (fewer at the start); NaN skipped.

    Parameters
    ----------
    values : ndarray, shape (F,)
    window : int, >= 1

    Returns
    -------
    ndarray, shape (F,)
    """
    v = np.asarray(values, dtype=float)
    w = int(window)
    if w < 1:
        raise ValueError(f"expected smoothing window >= 1, got {window}")
    if w == 1 or v.size == 0:
        return v.copy()
    # explicit sum in a fixed order, so that a stream (one frame at a time, the same window)
    # gives bit-identical values
    pad = np.concatenate([np.full(w - 1, np.nan), v])
    total = np.zeros(v.size)
    count = np.zeros(v.size)
    for j in range(w):
        x = pad[j:j + v.size]
        ok = np.isfinite(x)
        total += np.where(ok, x, 0.0)
        count += ok
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def free_space_errors(model: FreeSpaceModel) -> np.ndarray:
    """Leave-one-out e_k of every training frame, shape (M,), 1/mm."""
    prof, _ = model.predict_leave_one_out()
    return mean_error(error_matrix(model.training_curvature, prof))


def calibrate_threshold(
    free_space_e_k,
    *,
    method: str = "quantile",
    quantile: float = DEFAULT_QUANTILE,
    margin: float = DEFAULT_MARGIN,
) -> float:
    """The detection threshold e_threshold from free-space e_k values.

    Parameters
    ----------
    free_space_e_k : ndarray, shape (M,), 1/mm
        e_k of free-space frames not in the model (leave-one-out or a held-out sweep).
    method : {"quantile", "mean"}
        ``"quantile"``: ``margin * quantile(e_k, quantile)`` (default: rare false positives);
        ``"mean"``: the paper's mean of e_k in free space (section II-B).
    quantile : float in (0, 1]
    margin : float, > 0

    Returns
    -------
    float, 1/mm
    """
    e = np.asarray(free_space_e_k, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        raise ValueError("expected finite free-space e_k values, got none")
    if method == "mean":
        return float(e.mean())
    if method != "quantile":
        raise ValueError(f"expected threshold method in {THRESHOLD_METHODS}, got {method!r}")
    if not 0.0 < quantile <= 1.0:
        raise ValueError(f"expected quantile in (0, 1], got {quantile}")
    if not margin > 0:
        raise ValueError(f"expected margin > 0, got {margin}")
    return float(margin * np.quantile(e, quantile))
