"""Issue 3 "done when": the classic reconstruction on a noise-free, twist-free shape-3d
recording matches the simulated truth (< 0.5 mm mean), and the FBG model round-trips the rod's
curvature to 1e-9 through the fiber estimators."""

from __future__ import annotations

import numpy as np
import pytest

from cathsense.fiber import curvature_from_wavelengths
from cathsense.shape import reconstruct_classic, shape_errors
from cathsense.sim import shape_3d


@pytest.fixture(scope="module")
def ideal():
    return shape_3d(noise=False, twist=False)


def test_wavelengths_give_back_the_rod_curvature(ideal):
    for case in ideal.cases:
        k = curvature_from_wavelengths(case.wavelengths_nm, ideal.reference_nm,
                                       ideal.config.fiber)
        scale = np.abs(case.truth_curvature).max()
        assert np.abs(k - case.truth_curvature).max() / scale < 1e-9


def test_classic_reconstruction_matches_truth(ideal):
    cfg = ideal.config
    for case in ideal.cases:
        k = curvature_from_wavelengths(case.wavelengths_nm[0], ideal.reference_nm, cfg.fiber)
        first = case.em_time_s == case.em_time_s[0]
        order = np.argsort(case.em_sensor[first])
        est = reconstruct_classic(k, cfg.fiber.grating_s_mm, cfg.tracker.sensor_s_mm,
                                  case.em_positions_mm[first][order],
                                  case.em_tangents[first][order])
        dense = shape_errors(est.points_mm, case.truth_points_mm)
        fid = shape_errors(est.points_mm, case.fiducials_mm)
        assert dense.mean < 0.5, case.name
        assert fid.max < 0.5, case.name


def test_twist_and_noise_degrade_classic():
    """With twist (and noise) the classic method is visibly worse: the bench is not trivial."""
    sc = shape_3d(noise=False, twist=True)
    cfg = sc.config
    errs = []
    for case in sc.cases:
        k = curvature_from_wavelengths(case.wavelengths_nm[0], sc.reference_nm, cfg.fiber)
        first = case.em_time_s == case.em_time_s[0]
        est = reconstruct_classic(k, cfg.fiber.grating_s_mm, cfg.tracker.sensor_s_mm,
                                  case.em_positions_mm[first], case.em_tangents[first])
        errs.append(shape_errors(est.points_mm, case.fiducials_mm).mean)
    assert max(errs) > 1.0
