"""Spatial calibration of the sensors' arc lengths (seed paper II-B2) on synthetic bends with a
known answer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cathsense.curves import arc_length_grid, integrate_curvature
from cathsense.registration import RigidTransform, calibrate_sensor_arc_lengths
from cathsense.shape import shape_in_fiber_frame

GRATINGS = np.arange(39) * 14.0
SENSOR_S = np.array([20.0, 251.3, 487.9])  # truth; sensor 0 at the clamp
CLAMP = SENSOR_S[0]
FINE = 0.05


def _bend_curvature(s, sign):
    """Planar bend distal to the clamp (straight and fixed proximal to it), mirrored by sign;
    the bending plane is turned by 0.4 rad from the fiber x axis (not a special direction)."""
    ramp = np.where(s > CLAMP, 1.0 - np.exp(-(s - CLAMP) / 40.0), 0.0)
    kappa = sign * 0.004 * ramp
    return kappa[:, None] * np.array([np.cos(0.4), np.sin(0.4)])


def _scenario(seed, noise_mm=0.0):
    rng = np.random.default_rng(seed)
    em_from_fiber = RigidTransform(Rotation.random(random_state=rng).as_matrix(),
                                   rng.normal(scale=100.0, size=3))
    fine = arc_length_grid(0.0, 532.0, FINE)
    idx = np.round(SENSOR_S / FINE).astype(int)
    em = []
    for sign in (1.0, -1.0):
        truth = integrate_curvature(fine, _bend_curvature(fine, sign)).points_mm
        em.append(em_from_fiber.apply(truth[idx]) + rng.normal(scale=noise_mm, size=(3, 3)))
    straight = em_from_fiber.apply(SENSOR_S[:, None] * np.array([0.0, 0.0, 1.0]))
    straight = straight + rng.normal(scale=noise_mm, size=(3, 3))
    # what the user has: the FBG shapes of both bends reconstructed in {f} from 39 gratings
    a = shape_in_fiber_frame(_bend_curvature(GRATINGS, 1.0), GRATINGS, step_mm=1.0)
    b = shape_in_fiber_frame(_bend_curvature(GRATINGS, -1.0), GRATINGS, step_mm=1.0)
    return a.s_mm, a.points_mm, b.points_mm, em[0], em[1], straight


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_sensor_arc_lengths(seed):
    """Noise-free: the arc lengths come back within 0.5 mm (the shapes come from 39 gratings,
    so the FBG shape itself carries interpolation error)."""
    cal = calibrate_sensor_arc_lengths(*_scenario(seed))
    np.testing.assert_allclose(cal.sensor_s_mm, SENSOR_S, atol=0.5)
    assert cal.sensor_travel_mm[0] == pytest.approx(0.0, abs=1e-9)  # sensor 0 at the clamp
    assert cal.proximal_estimates_mm.shape == (2,)
    assert cal.fiber_travel_mm.shape == (533,)


def test_exact_shapes_give_exact_arc_lengths():
    """With the exact shapes the only error is the linear interpolation of the travel."""
    s, _, _, pa, pb, straight = _scenario(3)
    fine = arc_length_grid(0.0, 532.0, FINE)
    a = integrate_curvature(fine, _bend_curvature(fine, 1.0)).points_mm
    b = integrate_curvature(fine, _bend_curvature(fine, -1.0)).points_mm
    cal = calibrate_sensor_arc_lengths(fine, a, b, pa, pb, straight)
    np.testing.assert_allclose(cal.sensor_s_mm, SENSOR_S, atol=1e-3)


def test_noisy_em_gives_proportionate_error():
    """EM noise of 0.2 mm: the arc lengths stay within a few mm (the travel grows at about
    2 sin(bend angle) per mm of arc length)."""
    cal = calibrate_sensor_arc_lengths(*_scenario(4, noise_mm=0.2))
    np.testing.assert_allclose(cal.sensor_s_mm, SENSOR_S, atol=3.0)


def test_calibration_bad_inputs():
    s, a, b, pa, pb, straight = _scenario(5)
    with pytest.raises(ValueError, match=r"expected bend_b_points_fiber_mm of shape \(533, 3\)"):
        calibrate_sensor_arc_lengths(s, a, b[:10], pa, pb, straight)
    with pytest.raises(ValueError, match="at least 2 entries"):
        calibrate_sensor_arc_lengths(s, a, b, pa[:1], pb[:1], straight[:1])
    with pytest.raises(ValueError, match=r"expected straight_sensor_positions_mm of shape"):
        calibrate_sensor_arc_lengths(s, a, b, pa, pb, straight[:2])
    far = pb.copy()
    far[2] += 500.0 * (pb[2] - pa[2]) / np.linalg.norm(pb[2] - pa[2])
    with pytest.raises(ValueError, match="sensor 2's travel .* within the fiber's travel"):
        calibrate_sensor_arc_lengths(s, a, b, pa, far, straight)
    with pytest.raises(ValueError, match="increasing with the sensor index"):
        calibrate_sensor_arc_lengths(s, a, b, pa[[0, 2, 1]], pb[[0, 2, 1]],
                                     straight[[0, 2, 1]])
    top = np.linalg.norm(pa[2] - pb[2])  # a travel curve that rises and falls repeatedly
    wavy = a + np.array([1.0, 0.0, 0.0]) * (0.75 * top * (1.0 + np.sin(s / 10.0)))[:, None]
    with pytest.raises(ValueError, match="once, got .* crossings"):
        calibrate_sensor_arc_lengths(s, a, wavy, pa, pb, straight)
