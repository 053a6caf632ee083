"""Rigid registration of points and sensor poses (Horn 1987 / SVD), property-based."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from cathsense.curves import integrate_curvature
from cathsense.registration import (
    RigidTransform,
    RigidTransformBatch,
    register_points,
    register_poses,
    register_poses_batch,
    weighted_kabsch,
)

#: Closed-form registration of noise-free data: float64 rounding on O(100 mm) coordinates.
EXACT_ATOL_MM = 1e-9
EXACT_ATOL_ROT = 1e-11

seeds = st.integers(0, 2**32 - 1)


def _random_transform(rng) -> RigidTransform:
    return RigidTransform(Rotation.random(random_state=rng).as_matrix(),
                          rng.normal(scale=200.0, size=3))


def _random_curve_poses(rng, m):
    """Poses at m arc lengths of a random 3D curve (random curvature, random base pose)."""
    s = np.linspace(0.0, 500.0, 501)
    k = np.cumsum(rng.normal(scale=4e-4, size=(s.size, 2)), axis=0) + rng.normal(0, 3e-3, 2)
    t = _random_transform(rng)
    curve = integrate_curvature(s, k, base_position=t.translation, base_rotation=t.rotation)
    idx = np.sort(rng.choice(s.size, m, replace=False))
    return curve.points_mm[idx], curve.tangents[idx]


@settings(max_examples=50, deadline=None)
@given(seed=seeds, n=st.integers(3, 30))
def test_register_points_recovers_random_transform(seed, n):
    rng = np.random.default_rng(seed)
    src = rng.normal(loc=rng.normal(0, 100, 3), scale=rng.uniform(5, 100), size=(n, 3))
    truth = _random_transform(rng)
    w = rng.uniform(0.1, 2.0, n)
    got = register_points(src, truth.apply(src), weights=w)
    np.testing.assert_allclose(got.rotation, truth.rotation, atol=EXACT_ATOL_ROT)
    np.testing.assert_allclose(got.translation, truth.translation, atol=EXACT_ATOL_MM)


@settings(max_examples=30, deadline=None)
@given(seed=seeds)
def test_registration_equivariant_under_rigid_motion_of_target(seed):
    """register(src, M(tgt)) = M o register(src, tgt) for any rigid M, on noisy data."""
    rng = np.random.default_rng(seed)
    src = rng.normal(scale=50.0, size=(8, 3))
    tgt = _random_transform(rng).apply(src) + rng.normal(scale=2.0, size=src.shape)
    motion = _random_transform(rng)
    base = register_points(src, tgt)
    moved = register_points(src, motion.apply(tgt))
    expected = motion.compose(base)
    np.testing.assert_allclose(moved.rotation, expected.rotation, atol=1e-9)
    np.testing.assert_allclose(moved.translation, expected.translation, atol=1e-7)


def test_weights_ignore_a_zero_weight_outlier_and_reflection_is_guarded():
    rng = np.random.default_rng(30)
    src = rng.normal(scale=30.0, size=(6, 3))
    truth = _random_transform(rng)
    tgt = truth.apply(src)
    tgt[2] += [100.0, -50.0, 20.0]
    w = np.ones(6)
    w[2] = 0.0
    got = register_points(src, tgt, weights=w)
    np.testing.assert_allclose(got.rotation, truth.rotation, atol=EXACT_ATOL_ROT)
    mirrored = src * np.array([1.0, 1.0, -1.0])  # best orthogonal map is a reflection
    rot, _ = weighted_kabsch(src, mirrored)
    assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)


def test_rigid_transform_algebra():
    rng = np.random.default_rng(31)
    a, b = _random_transform(rng), _random_transform(rng)
    p = rng.normal(size=(5, 4, 3))
    np.testing.assert_allclose(a.compose(b).apply(p), a.apply(b.apply(p)), atol=1e-9)
    np.testing.assert_allclose(a.inverse().apply(a.apply(p)), p, atol=1e-9)
    np.testing.assert_allclose(a.apply_vectors(p), p @ a.rotation.T, atol=1e-12)
    homog = np.concatenate([p, np.ones(p.shape[:-1] + (1,))], -1) @ a.as_matrix().T
    np.testing.assert_allclose(homog[..., :3], a.apply(p), atol=1e-9)
    np.testing.assert_allclose(RigidTransform.identity().apply(p), p)
    with pytest.raises(ValueError, match="rotation matrix"):
        RigidTransform(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(ValueError, match=r"expected translation of shape \(3,\)"):
        RigidTransform(np.eye(3), np.zeros(2))


@settings(max_examples=40, deadline=None)
@given(seed=seeds, m=st.integers(2, 6))
def test_register_poses_recovers_transform_from_two_sensors_up(seed, m):
    """Poses of a random curved fiber, moved by a random rigid motion: recovered exactly from
    m >= 2 sensors (with tangents the problem is determined)."""
    rng = np.random.default_rng(seed)
    p, t = _random_curve_poses(rng, m)
    truth = _random_transform(rng)
    got = register_poses(p, t, truth.apply(p), truth.apply_vectors(t),
                         weights=rng.uniform(0.5, 2.0, m))
    np.testing.assert_allclose(got.rotation, truth.rotation, atol=1e-9)
    np.testing.assert_allclose(got.translation, truth.translation, atol=1e-7)


def test_register_poses_batch_equals_single():
    rng = np.random.default_rng(32)
    frames = [_random_curve_poses(rng, 3) for _ in range(5)]
    p = np.stack([f[0] for f in frames])
    t = np.stack([f[1] for f in frames])
    moves = [_random_transform(rng) for _ in range(5)]
    tp = np.stack([moves[i].apply(p[i]) + rng.normal(0, 0.5, (3, 3)) for i in range(5)])
    tt = np.stack([moves[i].apply_vectors(t[i]) for i in range(5)])
    batch = register_poses_batch(p, t, tp, tt, tangent_lever_mm=40.0)
    assert isinstance(batch, RigidTransformBatch) and len(batch) == 5
    for i in range(5):
        single = register_poses(p[i], t[i], tp[i], tt[i], tangent_lever_mm=40.0)
        np.testing.assert_allclose(batch[i].rotation, single.rotation, atol=1e-12)
        np.testing.assert_allclose(batch[i].translation, single.translation, atol=1e-9)
    np.testing.assert_allclose(batch.apply(p), np.stack([batch[i].apply(p[i]) for i in
                                                          range(5)]), atol=1e-9)


def test_tangent_lever_weights_tangents():
    """With noisy positions but exact tangents, a long lever recovers the rotation better
    than a short one (tangent residuals weighted by L^2)."""
    rng = np.random.default_rng(33)
    p, t = _random_curve_poses(rng, 3)
    truth = _random_transform(rng)
    noisy = truth.apply(p) + rng.normal(scale=3.0, size=p.shape)
    errs = []
    for lever in (1.0, 1000.0):
        got = register_poses(p, t, noisy, truth.apply_vectors(t), tangent_lever_mm=lever)
        errs.append(Rotation.from_matrix(got.rotation.T @ truth.rotation).magnitude())
    assert errs[1] < errs[0]


def test_straight_catheter_maps_its_line():
    """All pose points on one line (straight catheter, tangents along it): the roll is
    unobservable; the returned (smallest) rotation still maps the line's points exactly."""
    rng = np.random.default_rng(34)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    p = rng.normal(size=3) + np.outer([0.0, 150.0, 400.0], d)
    t = np.broadcast_to(d, p.shape)
    truth = _random_transform(rng)
    got = register_poses(p, t, truth.apply(p), truth.apply_vectors(t))
    np.testing.assert_allclose(got.apply(p), truth.apply(p), atol=1e-9)
    np.testing.assert_allclose(got.apply_vectors(t), truth.apply_vectors(t), atol=1e-12)


def test_registration_bad_inputs():
    rng = np.random.default_rng(35)
    src = rng.normal(size=(5, 3))
    with pytest.raises(ValueError, match="at least 3 entries"):
        register_points(src[:2], src[:2])
    with pytest.raises(ValueError, match=r"expected target of shape \(5, 3\)"):
        register_points(src, src[:4])
    with pytest.raises(ValueError, match="coincident"):
        register_points(np.ones((4, 3)), src[:4])
    line = np.outer(np.arange(4.0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="collinear"):
        register_points(line, line + 1.0)
    with pytest.raises(ValueError, match=">= 0 with a positive sum"):
        register_points(src, src, weights=[1, 1, -1, 1, 1])
    with pytest.raises(ValueError, match=r"expected weights of shape \(5,\)"):
        register_points(src, src, weights=[1, 1])
    p, t = _random_curve_poses(rng, 2)
    with pytest.raises(ValueError, match="at least 2 sensors"):
        register_poses(p[:1], t[:1], p[:1], t[:1])
    same = np.stack([p[0], p[0]])
    with pytest.raises(ValueError, match="sensors 0 and 1 coincident in source_positions"):
        register_poses(same, t, p, t)
    with pytest.raises(ValueError, match="coincident in target_positions"):
        register_poses(p, t, same, t)
    with pytest.raises(ValueError, match="non-zero target_tangents"):
        register_poses(p, t, p, np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"expected target_tangents of shape \(2, 3\)"):
        register_poses(p, t, p, np.ones((3, 3)))
    with pytest.raises(ValueError, match="collinear"):  # positions only, two sensors
        register_poses(p, t, p, t, tangent_lever_mm=0.0)
    with pytest.raises(ValueError, match="tangent_lever_mm >= 0"):
        register_poses(p, t, p, t, tangent_lever_mm=-1.0)
    with pytest.raises(ValueError, match=r"in frame 1"):
        pb = np.stack([p, same])
        register_poses_batch(pb, np.stack([t, t]), pb, np.stack([t, t]))
