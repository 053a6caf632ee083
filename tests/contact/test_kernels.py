"""The compiled kernels (contact/_kernels.py, numba) against their NumPy references.

Each kernel is compared with the NumPy code it replaces (``with numpy_reference():``), on
randomised inputs, and the whole streaming pipeline (``open_localizer(...).update``, with
mechanics: moment segmentation with the BIC and the shape-based forces) is compared with the
same pipeline run on the NumPy references, frame by frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cathsense.contact import calibrate_model, open_localizer, train_free_space_model
from cathsense.contact._kernels import (
    HAVE_NUMBA,
    error_matrix_mean,
    numpy_reference,
    suffix_cross,
    suffix_cross_reference,
    use_compiled,
)
from cathsense.contact._knn_kernel import grid_layout, knn_query, knn_query_grid
from cathsense.contact.detection import glrt_statistic
from cathsense.contact.moments import Geometry, fiber_shape, fit_forces, shape_grid
from cathsense.contact.segmentation import segment_with_free_tail

#: the two add the same terms in another order (or BLAS dot products against loops)
ROUNDING = 1e-12


def test_numba_is_there_and_the_switch_restores():
    """numba is a dependency: the compiled path must be the one that runs."""
    assert HAVE_NUMBA and use_compiled()
    with numpy_reference():
        assert not use_compiled()
    assert use_compiled()


def test_suffix_sums_equal_the_reference():
    rng = np.random.default_rng(12)
    z = rng.normal(size=(3, 9)) + 1j * rng.normal(size=(3, 9))
    w = rng.normal(size=(40, 9)) + 1j * rng.normal(size=(40, 9))
    np.testing.assert_allclose(suffix_cross(z, w), suffix_cross_reference(z, w),
                               rtol=ROUNDING, atol=ROUNDING)


@pytest.mark.parametrize("seed", range(6))
def test_free_tail_segmentation_equals_the_reference(seed):
    """Random kinked multi-channel profiles, weights, tail bounds, 1-4 contacts, min_len 2-3:
    the same number of contacts and the same locations (to rounding)."""
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0, 370, 38))
    n_frames = 8
    y = np.zeros((n_frames, s.size, 2))
    for f in range(n_frames):
        for s_c in rng.uniform(50, 360, rng.integers(1, 4)):
            y[f] += np.clip(s_c - s, 0, None)[:, None] * rng.normal(0, 1, 2)
    y += rng.normal(0, rng.uniform(0.05, 5), y.shape)
    kw = dict(max_contacts=int(rng.integers(1, 5)), weights=rng.uniform(0.5, 2, (n_frames, 38)),
              min_len=int(rng.integers(2, 4)), tail_min=rng.integers(1, 30, n_frames),
              bic_penalty=float(rng.uniform(0.5, 3)))
    kw["tail_max"] = kw["tail_min"] + rng.integers(0, 12, n_frames)
    loc, count = segment_with_free_tail(s, y, **kw)
    with numpy_reference():
        loc_ref, count_ref = segment_with_free_tail(s, y, **kw)
    np.testing.assert_array_equal(count, count_ref)
    np.testing.assert_allclose(loc, loc_ref, rtol=ROUNDING, atol=0)


@pytest.mark.parametrize("rotate", [False, True])
def test_matches_and_consistency_equal_the_reference(model, syn, plane_angle, rotate):
    rng = np.random.default_rng(3)
    k = np.stack([syn.contact_frame(rng.uniform(-1, 1), [(rng.uniform(100, 300), 2e-5,
                                                         plane_angle + 0.5)],
                                    rng=rng, angle=plane_angle) for _ in range(6)])
    start = rng.integers(0, model.n_gratings, k.shape[0])
    sums = model.segment_sums(k)
    prof, res = model.match_segments(sums, start, rotate=rotate)
    cons = model.segment_consistency(sums, rotate=rotate)
    with numpy_reference():
        sums_ref = model.segment_sums(k)
        prof_ref, res_ref = model.match_segments(sums_ref, start, rotate=rotate)
        cons_ref = model.segment_consistency(sums_ref, rotate=rotate)
    scale = np.abs(k).max()
    np.testing.assert_allclose(sums.zw, sums_ref.zw, rtol=ROUNDING, atol=0)
    np.testing.assert_allclose(prof, prof_ref, rtol=0, atol=ROUNDING * scale)
    # RMS residuals come from zz + ww - 2 |zw|, which cancels for close matches: a rounding
    # of eps * zz in the squared distance is sqrt(eps * zz) after the square root
    cancellation = np.sqrt(8 * np.finfo(float).eps * sums.zz.max())
    np.testing.assert_allclose(res, res_ref, rtol=1e-9, atol=cancellation)
    np.testing.assert_allclose(cons, cons_ref, rtol=1e-9, atol=cancellation)
    # the pass that keeps only the first start's cross sums: the same bits (the matches
    # recompute their starts in the same order of additions)
    lean = model.segment_sums(k, all_starts=False)
    assert lean.zw is None
    np.testing.assert_array_equal(lean.zw0, sums.zw[:, :, 0])
    np.testing.assert_array_equal(lean.d2_min_rotated, sums.d2_min_rotated)
    for st in (start, np.zeros_like(start)):
        for a, b in zip(model.match_segments(lean, st, rotate=rotate),
                        model.match_segments(sums, st, rotate=rotate), strict=True):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("weighting", ["distance", "uniform"])
def test_single_grating_models_equal_the_reference(syn, plane_angle, weighting):
    rng = np.random.default_rng(8)
    train, _ = syn.free_space(300, rng=rng, angle=plane_angle)
    m = train_free_space_model(train, syn.grating_s(), np.deg2rad([0.0, 120.0, 240.0]),
                               weighting=weighting)
    q = np.concatenate([train[:2], syn.free_space(3, rng=rng, angle=plane_angle)[0]])
    prof, near = m.predict(q)
    with numpy_reference():
        prof_ref, near_ref = m.predict(q)
    np.testing.assert_allclose(prof, prof_ref, rtol=0, atol=ROUNDING * np.abs(train).max())
    np.testing.assert_array_equal(near, near_ref)
    idx, dist = knn_query(q, m.kernel_arrays()[4], m.k)
    idx_ref, dist_ref = m.neighbours(q)  # the cKDTree
    np.testing.assert_array_equal(idx, idx_ref)
    np.testing.assert_allclose(dist, dist_ref, rtol=ROUNDING, atol=0)


def test_force_fit_equals_the_reference():
    """Normal equations of the shape-based force fit, loops against einsum."""
    rng = np.random.default_rng(9)
    s = np.arange(38) * 10.0
    k = rng.normal(0, 3e-3, (4, 38, 2))
    geom = Geometry(s, k)
    contacts = np.array([[250.0, 120.0], [300.5, np.nan], [np.nan, np.nan], [80.0, 79.0]])
    moment = rng.normal(0, 10.0, (4, 38, 2))
    weights = rng.uniform(0.5, 2.0, (4, 38))
    got = fit_forces(geom, moment, contacts, weights, tangent_penalty=0.01)
    with numpy_reference():
        want = fit_forces(geom, moment, contacts, weights, tangent_penalty=0.01)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.nanmax(np.abs(want)))


def test_shape_forces_equal_the_reference():
    """The one-pass force kernel (shape, normal equations, tangent penalty, solve,
    directions) against _core.shape_forces in NumPy."""
    from cathsense.contact._core import shape_forces

    rng = np.random.default_rng(10)
    s = np.arange(38) * 10.0
    k = rng.normal(0, 3e-3, (4, 38, 2))
    m_ext = rng.normal(0, 10.0, (4, 38, 2))
    contacts = np.array([[250.0, 120.0], [300.5, np.nan], [np.nan, np.nan], [80.0, 79.0]])
    weights = rng.uniform(0.5, 2.0, (4, 38))
    got = shape_forces(s, k, m_ext, contacts, weights, 0.01)
    with numpy_reference():
        want = shape_forces(s, k, m_ext, contacts, weights, 0.01)
    for a, b in zip(got, want, strict=True):
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=0)


def test_error_matrix_and_mean_error_equal_the_reference(model, syn, plane_angle):
    """eq. 6 and 7 in one pass against detection.error_matrix / mean_error, with masked
    gratings."""
    from cathsense.contact.detection import error_matrix, mean_error

    rng = np.random.default_rng(11)
    k = np.stack([syn.contact_frame(0.3, [(200.0, 2e-5, plane_angle)], rng=rng,
                                    angle=plane_angle) for _ in range(3)])
    profiles, _ = model.predict(k)
    valid = np.ones(k.shape[:2], dtype=bool)
    valid[1, [3, 20]] = False
    valid[2, :] = False
    E, e_k = error_matrix_mean(k, profiles, valid)
    E_ref = error_matrix(k, profiles)
    e_ref = mean_error(np.where(valid[:, :, None] & valid[:, None, :], E_ref, np.nan))
    np.testing.assert_array_equal(E, E_ref)
    np.testing.assert_allclose(e_k, e_ref, rtol=ROUNDING)
    assert np.isnan(e_k[2])


def test_shape_integration_equals_the_reference():
    """Sequential product of the rotation steps against the log-depth scan."""
    rng = np.random.default_rng(0)
    grid, _ = shape_grid(np.arange(38) * 10.0)
    k = rng.normal(0, 5e-3, (3, grid.size, 2))
    k[0] = 0.0
    R, r = fiber_shape(grid, k)
    with numpy_reference():
        R_ref, r_ref = fiber_shape(grid, k)
    np.testing.assert_allclose(R, R_ref, rtol=0, atol=ROUNDING)
    np.testing.assert_allclose(r, r_ref, rtol=0, atol=ROUNDING * 370.0)


@pytest.fixture(scope="module")
def mechanics_model(syn, plane_angle):
    rng = np.random.default_rng(5)
    train, _ = syn.free_space(500, rng=rng, angle=plane_angle)
    return calibrate_model(train_free_space_model(
        train, syn.grating_s(), np.deg2rad([0.0, 120.0, 240.0]),
        bending_stiffness_n_mm2=[1.2e4, 6e3], section_start_s_mm=[0.0, 140.0]))


@pytest.fixture(scope="module")
def syn():
    import synthetic

    return synthetic


def test_compiled_pipeline_equals_the_numpy_reference(mechanics_model, syn, plane_angle):
    """The streaming pipeline on a recording (free space, one and two contacts): the same
    detections and contact counts, locations, forces and directions to rounding."""
    rng = np.random.default_rng(7)
    frames = []
    for i in range(24):
        contacts = [] if i < 6 else [(250.0, 2e-5, plane_angle)]
        if i >= 14:
            contacts.append((120.0, 2e-5, plane_angle + 0.4))
        frames.append(syn.contact_frame(np.sin(0.3 * i), contacts, rng=rng, angle=plane_angle))
    fast = open_localizer("proposed", mechanics_model)
    got = [fast.update(f) for f in frames]
    slow = open_localizer("proposed", mechanics_model)
    with numpy_reference():
        want = [slow.update(f) for f in frames]
    assert any(e.in_contact for e in want) and not all(e.in_contact for e in want)
    assert any(len(e.contacts_s_mm) >= 2 for e in want)
    for a, b in zip(got, want, strict=True):
        assert (a.in_contact, a.status, a.masked_gratings) == (b.in_contact, b.status,
                                                               b.masked_gratings)
        assert len(a.contacts_s_mm) == len(b.contacts_s_mm)
        np.testing.assert_allclose(a.contacts_s_mm, b.contacts_s_mm, rtol=ROUNDING)
        np.testing.assert_allclose(a.contacts_force_n, b.contacts_force_n, rtol=1e-9)
        np.testing.assert_allclose(a.contacts_normal, b.contacts_normal, atol=1e-9)
        assert a.statistic == pytest.approx(b.statistic, rel=1e-9)


def test_contact_glrt_equals_the_reference(model, syn, plane_angle):
    """The compiled GLRT (closed-form template projections) against the NumPy reference
    (explicit projections), on free-space and contact frames, with excluded training frames."""
    rng = np.random.default_rng(21)
    free, _ = syn.free_space(12, rng=rng, angle=plane_angle, cycles=1.7)
    touch = np.array([syn.contact_frame(rng.uniform(-0.9, 0.9), [(rng.uniform(60, 360),
                      rng.uniform(2e-7, 2e-5), rng.uniform(0, 2 * np.pi))], rng=rng,
                      angle=plane_angle) for _ in range(12)])
    q = np.concatenate([free, touch])
    w = model.training_curvature.reshape(model.n_training, -1)
    d2 = ((q.reshape(len(q), -1)[:, None] - w[None]) ** 2).sum(-1)
    d2[np.arange(len(q)), rng.integers(0, model.n_training, len(q))] = np.inf
    got = glrt_statistic(model, q, d2)
    with numpy_reference():
        want = glrt_statistic(model, q, d2)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    assert np.all(want[12:] > want[:12].max())  # and it tells contacts from free space


@pytest.mark.parametrize("case", ["sweep", "ties", "disc"])
def test_pruned_knn_equals_the_brute_force(model, case):
    """The search pruned by a grid of cells per grating returns the brute force's
    neighbours, order and distances exactly (bits): on the model's planar sweep, with
    duplicated training inputs (ties: first index wins in both) and on a 2-D workspace
    (inputs filling a disc), for queries on the sweep, near it and far off it."""
    rng = np.random.default_rng(31)
    train = model.training_curvature.copy()
    if case == "ties":
        train[7::7] = train[3:-4:7][: train[7::7].shape[0]]
    if case == "disc":
        train = rng.normal(0, 2e-3, train.shape) * rng.uniform(0, 1, (len(train), 38, 1))
    q = np.concatenate([train[rng.integers(0, len(train), 5)],
                        train[rng.integers(0, len(train), 5)] + rng.normal(0, 3e-4, (5, 38, 2)),
                        rng.normal(0, 5e-3, (3, 38, 2)),
                        # far outside the training box (a contact): many rings, cells pruned
                        4.0 * train[rng.integers(0, len(train), 3)] + 2e-3])
    want = knn_query(q, np.ascontiguousarray(train.transpose(1, 2, 0)), 5)
    got = knn_query_grid(q, grid_layout(train), 5)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])


def test_fused_joint_passes_equal_the_loop(mechanics_model, syn, plane_angle, monkeypatch):
    """contact._joint_kernel (the default path's joint passes in one compiled call) gives
    the bits of the Python loop over the compiled kernels it fuses, per frame and in blocks
    (frames that converge at different passes), contacts from 0 to 2."""
    from cathsense.contact import _core

    rng = np.random.default_rng(17)
    frames = np.array([syn.contact_frame(np.sin(0.5 * i), [] if i % 3 == 0 else
                                         [(rng.uniform(150, 350), 2e-5, plane_angle)] + (
                                             [(90.0, 2e-5, plane_angle + 0.3)] if i % 3 == 2
                                             else []), rng=rng, angle=plane_angle)
                       for i in range(12)])
    loc = open_localizer("proposed", mechanics_model)
    monkeypatch.setattr(_core, "FUSED_FRAME", False)  # (test_fused_frame... covers that one)
    calls = []
    fused = _core.joint_passes
    monkeypatch.setattr(_core, "joint_passes", lambda *a: calls.append(1) or fused(*a))

    def analyse(block):
        return _core.analyse_frames(mechanics_model, block, loc.settings, loc.rmse_threshold,
                                    False)

    for blocks in ([frames], [frames[i:i + 1] for i in range(len(frames))]):
        got = [analyse(b) for b in blocks]
        assert calls, "the fused path did not run"
        calls.clear()
        monkeypatch.setattr(_core, "FUSED_JOINT_PASSES", False)
        want = [analyse(b) for b in blocks]
        assert not calls
        monkeypatch.setattr(_core, "FUSED_JOINT_PASSES", True)
        for a, b in zip(got, want, strict=True):
            for name in ("candidates", "forces", "normals", "distal_index", "k_act", "k_ext",
                         "outside_distal"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert np.isfinite(want[0].candidates).sum() > 0


def test_fused_frame_equals_the_separate_kernels(mechanics_model, syn, plane_angle,
                                                 monkeypatch):
    """contact._frame_kernel (the default path in two compiled calls) gives every field of
    the path of separate kernels bit for bit: per frame and in blocks, free space and 1-2
    contacts, masked gratings, an invalid frame, with and without the consistency test."""
    from cathsense.contact import _core

    rng = np.random.default_rng(23)
    frames = np.array([syn.contact_frame(np.sin(0.7 * i), [] if i % 3 == 0 else
                                         [(rng.uniform(150, 350), 2e-5, plane_angle)] + (
                                             [(90.0, 2e-5, plane_angle + 0.3)] if i % 3 == 2
                                             else []), rng=rng, angle=plane_angle)
                       for i in range(12)])
    frames[4, [3, 17]] = np.nan
    frames[7, ::2] = np.nan  # invalid: fewer than half the gratings
    loc = open_localizer("proposed", mechanics_model)
    model = mechanics_model
    assert _core.fused_path(model, loc.settings)
    calls = []
    fused = _core.analyse_fused
    monkeypatch.setattr(_core, "analyse_fused", lambda *a: calls.append(1) or fused(*a))
    for consistency in (True, False):
        if not consistency:
            model = dataclasses.replace(model, consistency_threshold=None)
        for blocks in ([frames], [frames[i:i + 1] for i in range(len(frames))]):
            monkeypatch.setattr(_core, "FUSED_FRAME", True)
            got = [_core.analyse_frames(model, b, loc.settings, loc.rmse_threshold, True)
                   for b in blocks]
            assert len(calls) == len(blocks), "the fused path did not run"
            calls.clear()
            monkeypatch.setattr(_core, "FUSED_FRAME", False)
            want = [_core.analyse_frames(model, b, loc.settings, loc.rmse_threshold, True)
                    for b in blocks]
            assert not calls
            for a, b in zip(got, want, strict=True):
                for name in a.__dataclass_fields__:
                    x, y = getattr(a, name), getattr(b, name)
                    assert x.dtype == y.dtype and x.shape == y.shape, name
                    assert x.tobytes() == y.tobytes(), name
        assert np.isfinite(want[0].candidates).sum() > 0
        assert not np.isnan(want[0].candidates).all()
