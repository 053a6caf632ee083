"""Bayesian model averaging of the joint method's hypotheses (``model_average``).

The model choice (:meth:`cathsense.shape.joint.JointSolver.solve`) scores each hypothesis h
(low twist model, rich twist spline, planar) by minus twice its log Laplace evidence, score_h
(prior odds included). Instead of keeping the most probable one only, the output shape can be
the posterior mixture of the hypotheses within :data:`MODEL_AVERAGE_GAP` of the best:

    w_h ~ exp(-d_h / 2) - exp(-G / 2)  (d_h = score_h - min score, G the gap; 0 beyond it)
    p = sum_h w_h p_h,   sigma^2 = sum_h w_h (sigma_h^2 + |p_h - p|^2)

with p_h, sigma_h each hypothesis' points and 1-sigma uncertainty after its own reduction. The
weight is the posterior probability exp(-d_h / 2) lowered by its value at the gap, so that it
falls continuously to 0 there (a hypothesis crossing the gap moves the shape by nothing), and a
clear win (every rival more than G behind) gives exactly the winner's shape.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cathsense.shape.types import ShapeEstimate

__all__ = ["MODEL_AVERAGE_GAP", "average_estimates", "model_weights"]

#: Hypotheses further behind the best than this (minus twice the log evidence) get no weight.
#: Equal to ``api.RECHECK_MARGIN``: every hypothesis within it is refitted on the next frame
#: too, so the mixture does not depend on the recheck schedule.
MODEL_AVERAGE_GAP = 6.0


def model_weights(gaps, gap: float = MODEL_AVERAGE_GAP) -> np.ndarray:
    """Weights of hypotheses ``gaps`` behind the best (>= 0, one of them 0), summing to 1.

    Parameters
    ----------
    gaps : array_like, shape (n,)
        Score minus the best score of each hypothesis (minus twice the log evidence).
    gap : float
        Hypotheses at or beyond it get weight 0.

    Returns
    -------
    ndarray, shape (n,)
    """
    d = np.asarray(gaps, dtype=float)
    w = np.where(d < gap, np.exp(-0.5 * np.minimum(d, gap)) - np.exp(-0.5 * gap), 0.0)
    return w / w.sum()


def average_estimates(estimates, weights, names) -> ShapeEstimate:
    """The mixture of hypotheses' estimates (same output grid): weighted points, the mixture's
    spread as ``sigma_mm``, every other field the first estimate's (the most probable);
    ``info["model_weights"]`` maps each name to its weight.

    Parameters
    ----------
    estimates : sequence of ShapeEstimate
        The most probable hypothesis first.
    weights : array_like, shape (n,)
        Summing to 1.
    names : sequence of str
        The hypotheses' model names (keys of ``model_weights``).

    Returns
    -------
    ShapeEstimate
    """
    w = np.asarray(weights, dtype=float)
    first = estimates[0]
    info = dict(first.info)
    info["model_weights"] = {n: float(x) for n, x in zip(names, w, strict=True)}
    if len(estimates) == 1:
        return replace(first, info=info)
    pts = np.stack([e.points_mm for e in estimates])  # (n, n_s, 3)
    mean = np.einsum("h,hsk->sk", w, pts)
    sigma = None
    if first.sigma_mm is not None:
        spread = np.sum((pts - mean) ** 2, axis=2)  # (n, n_s)
        var = np.stack([e.sigma_mm**2 for e in estimates]) + spread
        sigma = np.sqrt(w @ var)
    info["sigma_mm"] = sigma
    return replace(first, points_mm=mean, sigma_mm=sigma, info=info)
