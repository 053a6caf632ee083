"""Tests for the shape errors (seed paper III-B: truth points to the closest estimated point)."""

from __future__ import annotations

import numpy as np
import pytest

from cathsense.shape.metrics import shape_errors


def test_parallel_line_offset():
    """Estimate = a straight line, truth = the same line shifted by (0, 3, 4): every truth point
    is 5 mm from the estimate (point to segment, also between estimate vertices)."""
    est = np.column_stack([np.linspace(0, 100, 3), np.zeros(3), np.zeros(3)])
    truth = np.column_stack([np.linspace(5, 95, 10), np.full(10, 3.0), np.full(10, 4.0)])
    e = shape_errors(est, truth)
    assert e.mean == pytest.approx(5.0) and e.max == pytest.approx(5.0)
    assert e.std == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(e.tip, np.linalg.norm([5.0, 3.0, 4.0]))


def test_mean_std_max_of_known_distances():
    est = np.array([[0.0, 0, 0], [100.0, 0, 0]])
    truth = np.array([[10.0, 1, 0], [20.0, 0, 2], [30.0, 0, 6], [100.0, 0, 0]])
    e = shape_errors(est, truth)
    np.testing.assert_allclose(e.distances, [1, 2, 6, 0])
    assert e.mean == pytest.approx(2.25)
    assert e.std == pytest.approx(np.std([1, 2, 6, 0]))
    assert e.max == pytest.approx(6.0)
    assert e.tip == pytest.approx(0.0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="estimated_points of shape"):
        shape_errors(np.zeros((4, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="NaN"):
        shape_errors(np.zeros((4, 3)), np.full((3, 3), np.nan))
