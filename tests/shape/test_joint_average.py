"""Bayesian model averaging of the joint method's hypotheses (``model_average``)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import cathsense.shape.joint.api as api
from cathsense.shape.joint import JointOptions, JointSolver
from cathsense.shape.joint.average import MODEL_AVERAGE_GAP, average_estimates, model_weights
from cathsense.shape.types import ShapeEstimate

# the synthetic frames of test_joint.py (--import-mode=importlib: no sibling imports)
_spec = importlib.util.spec_from_file_location("joint_synthetic",
                                               Path(__file__).with_name("test_joint.py"))
_tj = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tj)
G, SENSORS, synthetic = _tj.G, _tj.SENSORS, _tj.synthetic


def test_model_weights():
    """Equal evidence: equal weights; weights sum to 1, fall with the gap like the posterior
    (lowered by its value at the gap) and reach 0 at the gap, continuously."""
    np.testing.assert_allclose(model_weights([0.0, 0.0]), [0.5, 0.5])
    np.testing.assert_allclose(model_weights([0.0, 0.0, 0.0]), [1 / 3] * 3)
    w = model_weights([0.0, 2.0, 4.0])
    assert w.sum() == pytest.approx(1.0) and w[0] > w[1] > w[2] > 0.0
    e = np.exp(-0.5 * np.array([0.0, 2.0, 4.0])) - np.exp(-0.5 * MODEL_AVERAGE_GAP)
    np.testing.assert_allclose(w, e / e.sum())
    np.testing.assert_array_equal(model_weights([0.0, MODEL_AVERAGE_GAP, 50.0, np.inf]),
                                  [1.0, 0.0, 0.0, 0.0])
    assert model_weights([0.0, MODEL_AVERAGE_GAP - 1e-6])[1] < 1e-6


def _est(points, sigma, model):
    return ShapeEstimate(s_mm=np.arange(len(points), dtype=float), points_mm=np.asarray(points),
                         method="joint", info={"model": model, "sigma_mm": sigma},
                         sigma_mm=sigma)


def test_equal_weights_give_the_mean_shape_and_the_mixture_spread():
    a = _est([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], np.array([0.1, 0.2]), "low")
    b = _est([[0.0, 2.0, 0.0], [1.0, 0.0, 4.0]], np.array([0.3, 0.2]), "rich")
    out = average_estimates([a, b], [0.5, 0.5], ["low", "rich"])
    np.testing.assert_allclose(out.points_mm, [[0.0, 1.0, 0.0], [1.0, 0.0, 2.0]])
    np.testing.assert_allclose(out.sigma_mm, np.sqrt([0.5 * (0.01 + 0.09) + 1.0,
                                                      0.5 * (0.04 + 0.04) + 4.0]))
    assert out.info["sigma_mm"] is out.sigma_mm
    assert out.info["model"] == "low" and out.info["model_weights"] == {"low": 0.5, "rich": 0.5}
    assert a.info.get("model_weights") is None  # the input is not modified
    one = average_estimates([a], [1.0], ["low"])
    assert one.points_mm is a.points_mm and one.info["model_weights"] == {"low": 1.0}


def test_clear_win_gives_exactly_the_most_probable_shape():
    """Noise-free low-order twist: the rivals are far behind, so averaging (the default)
    changes no bit."""
    kf, pos, tan, _ = synthetic(0)[0]
    assert JointOptions().model_average
    a = JointSolver(G, SENSORS).solve(kf, pos, tan)
    b = JointSolver(G, SENSORS, model_average=False).solve(kf, pos, tan)
    assert a.info["model_weights"] == {a.info["model"]: 1.0}
    assert b.info["model_weights"] == {b.info["model"]: 1.0}
    np.testing.assert_array_equal(a.points_mm, b.points_mm)
    np.testing.assert_array_equal(a.sigma_mm, b.sigma_mm)


def test_near_tie_is_the_evidence_weighted_mixture(monkeypatch):
    """Noisy EM poses (seed 3): the rich spline wins, the low model is within the gap. The
    output is the mixture of the two reduced hypotheses' shapes by their evidence; the exposed
    estimates stay the winner's; without averaging the output is the winner's shape."""
    kf, pos, tan, truth = synthetic(3, sp=1.0, st_deg=0.6)[0]
    seen = []

    def spy(estimates, weights, names):
        seen.append((list(estimates), np.asarray(weights), list(names)))
        return average_estimates(estimates, weights, names)

    monkeypatch.setattr(api, "average_estimates", spy)
    a = JointSolver(G, SENSORS, model_average=True).solve(kf, pos, tan)
    b = JointSolver(G, SENSORS, model_average=False).solve(kf, pos, tan)
    ests, w, names = seen[0]
    assert names == ["rich", "low"] and a.info["model"] == b.info["model"] == "rich"
    assert sum(a.info["model_weights"].values()) == pytest.approx(1.0)
    assert 0.5 < a.info["model_weights"]["rich"] < 0.99
    assert 0.01 < a.info["model_weights"]["low"] < 0.5
    np.testing.assert_array_equal(ests[0].points_mm, b.points_mm)  # the argmax, untouched
    mix = w[0] * ests[0].points_mm + w[1] * ests[1].points_mm
    np.testing.assert_allclose(a.points_mm, mix, atol=1e-12)
    assert np.abs(a.points_mm - b.points_mm).max() > 0.05  # the rival moves the shape
    spread = np.sum((ests[0].points_mm - ests[1].points_mm) ** 2, axis=1)
    assert np.all(a.sigma_mm >= np.sqrt(w @ np.stack([e.sigma_mm**2 for e in ests])) - 1e-12)
    assert np.all(a.sigma_mm**2 <= w @ np.stack([e.sigma_mm**2 for e in ests]) + spread + 1e-9)
    for key in ("twist_rad", "gain", "sensor_offset_mm", "chi2", "em_from_fiber"):
        assert a.info[key] is not None and key in b.info
    np.testing.assert_array_equal(a.info["twist_rad"], b.info["twist_rad"])
    assert a.info["gain"] == b.info["gain"]
    # model_average=False: the argmax with weight 1, nothing averaged
    assert len(seen) == 1 and b.info["model_weights"] == {"rich": 1.0}
