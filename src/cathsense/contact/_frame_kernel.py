"""The default path of :func:`cathsense.contact._core.analyse_frames` in two compiled calls.

``analyse_frames`` runs a dozen compiled kernels with NumPy glue between them; for one frame
of a stream the glue (array creation, checks, dispatch) cost about as much as the kernels,
and every kernel found the caches cold. Here the same kernels run in the same order with the
same operations (the same bits; tests/contact/test_kernels.py compares every output with
the path of separate kernels, which stays the reference):

- :func:`frame_prelude`: the 38 single-grating kNN models, E_k and e_k, the suffix sums of
  |z|^2, the cross suffix sums with the segment minima and the per-grating consistency test
  (the first inconsistent grating from the tip is found during the pass, which keeps the
  cross sums of the first joint match's start: that match then costs nothing), the
  whole-profile match and the contact GLRT;
- :func:`frame_joint`: the joint passes (a later start proximal of the last one resumes its
  cross sums instead of summing again from the tip: the same additions in the same order),
  the external moment, the shape-based forces and the extrapolation flags.

The segment minima of the suffix pass only serve the consistency test: once it has placed
the contact (or without the test) the pass keeps the cross sums only. Plain names: private
to the package.
"""

from __future__ import annotations

import numpy as np

from cathsense.contact._cross_kernel import (
    cross_step_kernel,
    plain_minimum_kernel,
    rotated_argmin_kernel,
)
from cathsense.contact._joint_kernel import grating_at_kernel, split_profile_kernel
from cathsense.contact._kernels import (
    error_matrix_kernel,
    match_segment_kernel,
    njit,
    shape_forces_kernel,
)
from cathsense.contact._knn_kernel import glrt_kernel, knn_grid_kernel, knn_profiles_kernel
from cathsense.contact._tail_kernel import free_tail_frame_kernel, sort_distal_first_kernel

#: Slots of the cross sums kept during the suffix pass (the first joint start lies at most
#: SLOTS - 1 gratings distal of the first inconsistent grating).
SLOTS = 4


def _suffix_pass(f, zx, zy, wxt, wyt, zz, wwt, thr, use_thr, rotate, margin, search_mm, s,
                 re, im, dp, mag2, zw0, d2_0, zw_first, st_first, found, last_bad, v,
                 tail_min, tail_max):  # pragma: no cover - compiled
    # _kernels._suffix_cross_min (store=False) for frame f, plus the consistency test of
    # FreeSpaceModel.segment_consistency and the v / tail bounds of analyse_frames; the
    # cross sums of grating g go to slot g % SLOTS (read from the slot of g + 1: separate
    # rows in and out, which also vectorises better than updating one row in place)
    n = zx.shape[1]
    m_train = wxt.shape[1]
    prev = n % SLOTS
    re[prev, :] = 0.0
    im[prev, :] = 0.0
    found[f] = False
    st_first[f] = -1
    last_bad[f] = n - 1
    v[f] = 1
    tail_min[f] = 1
    tail_max[f] = n
    for g in range(n - 1, -1, -1):
        cur = g % SLOTS
        r_out = re[cur]
        i_out = im[cur]
        zzg = zz[f, g]
        cross_step_kernel(re[prev], im[prev], r_out, i_out, zx[f, g], zy[f, g], zzg, wxt[g],
                          wyt[g], wwt[g], dp, mag2)
        prev = cur
        if not use_thr or found[f]:
            continue  # (the minima only serve the test, which has placed the contact)
        if rotate:
            arg_rot = rotated_argmin_kernel(zzg, wwt[g], mag2)
            d = zzg + wwt[g, arg_rot] - 2.0 * np.hypot(r_out[arg_rot], i_out[arg_rot])
        else:
            d = plain_minimum_kernel(dp)
        if np.sqrt(max(d, 0.0) / (n - g)) > thr[g]:
            # the last inconsistent grating (the pass runs from the tip)
            found[f] = True
            last_bad[f] = g
            vf = min(max(g, 1), n - 1)
            v[f] = vf
            tail_min[f] = min(max(g + 1, 1), n)
            reach = np.searchsorted(s, s[min(max(g, 0), n - 1)] + search_mm, side="right")
            tail_max[f] = min(max(reach, 1), n)
            st = min(vf + 1 + margin, n - 1)
            if st - g < SLOTS:
                slot = st % SLOTS
                for m in range(m_train):
                    zw_first[f, m] = complex(re[slot, m], im[slot, m])
                st_first[f] = st
    for m in range(m_train):
        zw0[f, m] = complex(re[prev, m], im[prev, m])
        d2_0[f, m] = dp[m]


def _prelude(filled, masked, invalid, origin, h, cells, starts, coords, order, k, train, uniform,
             wxt, wyt, wwt, ww, thr, use_thr, rotate, margin, search_mm, s, sw, hw, hnorm2,
             tension, k_glrt, ridge, E, e_k, zz, residual, glrt, zw_first, st_first, found,
             last_bad, v, tail_min, tail_max):  # pragma: no cover - compiled
    n_frames, n, _ = filled.shape
    m_train = wxt.shape[1]
    idx = np.empty((n_frames, n, k), dtype=np.int64)
    dist = np.empty((n_frames, n, k))
    knn_grid_kernel(filled, origin, h, cells, starts, coords, order, k, idx, dist)
    profiles = np.empty((n_frames, n, train.shape[1], 2))
    knn_profiles_kernel(idx, dist, train, uniform, profiles)
    valid = np.empty((n_frames, n), dtype=np.bool_)
    for f in range(n_frames):
        for g in range(n):
            valid[f, g] = not masked[f, g]
    error_matrix_kernel(filled, profiles, valid, E, e_k)
    zx = np.empty((n_frames, n))
    zy = np.empty((n_frames, n))
    for f in range(n_frames):
        for g in range(n):
            zx[f, g] = filled[f, g, 0]
            zy[f, g] = filled[f, g, 1]
    re = np.empty((SLOTS, m_train))
    im = np.empty((SLOTS, m_train))
    dp = np.empty(m_train)
    mag2 = np.empty(m_train)
    zw0 = np.empty((n_frames, m_train), dtype=np.complex128)
    d2_0 = np.empty((n_frames, m_train))
    for f in range(n_frames):
        _suffix_pass(f, zx, zy, wxt, wyt, zz, wwt, thr, use_thr, rotate, margin, search_mm,
                     s, re, im, dp, mag2, zw0, d2_0, zw_first, st_first, found, last_bad, v,
                     tail_min, tail_max)
    # the whole-profile match (start 0, no rotation) and the GLRT
    st0 = np.zeros(1, dtype=np.int64)
    prof = np.empty((1, n, 2))
    res = np.empty(1)
    for f in range(n_frames):
        match_segment_kernel(zz[f:f + 1], ww, zw0[f:f + 1], st0, train, k, uniform, False,
                             filled[f:f + 1], prof, res)
        residual[f] = res[0]
    glrt_kernel(filled, d2_0, train, sw, hw, hnorm2, tension, k_glrt, ridge, glrt)
    for f in range(n_frames):
        if invalid[f]:
            e_k[f] = np.nan
            residual[f] = np.nan
            glrt[f] = np.nan
    return glrt


def _cross_resume(zx, zy, wxt, wyt, f, g_from, g_to, re, im):  # pragma: no cover - compiled
    # continue the cross suffix sums of frame f (row 0 of re, im (2, M)) from grating g_from
    # down to g_to (as _kernels._cross_at from the tip: the same additions in the same
    # order), alternating between the rows (in place, the loop does not vectorise as well)
    m_train = wxt.shape[1]
    src = 0
    for g in range(g_from, g_to - 1, -1):
        r_in = re[src]
        i_in = im[src]
        r_out = re[1 - src]
        i_out = im[1 - src]
        ax = zx[f, g]
        ay = zy[f, g]
        for m in range(m_train):
            r_out[m] = r_in[m] + (ax * wxt[g, m] + ay * wyt[g, m])
            i_out[m] = i_in[m] + (ay * wxt[g, m] - ax * wyt[g, m])
        src = 1 - src
    if src == 1:
        re[0, :] = re[1]
        im[0, :] = im[1]


def _joint(zx, zy, wxt, wyt, zz, ww, train, k, uniform, rotate, filled, ei, wtable, margin,
           iterations, s, x, x0, xs, min_len, kmax, tail_min, tail_max, penalty,
           noise_penalty, zw_first, st_first, grid, at, tangent_penalty, ridge, limit, masked, v,
           k_act, k_ext, cand, weights, forces, normals, outside_all,
           outside_distal):  # pragma: no cover - compiled
    # _joint_kernel._joint_passes, then _core.shape_forces and the extrapolation flags
    n_frames, n = zz.shape
    m_train = wxt.shape[1]
    zw = np.empty((1, m_train), dtype=np.complex128)
    re = np.empty((2, m_train))
    im = np.empty((2, m_train))
    st = np.empty(1, dtype=np.int64)
    prof = np.empty((1, n, 2))
    res = np.empty(1)
    y = np.empty((n, 2))
    m_ext = np.empty((n_frames, n, 2))
    for f in range(n_frames):
        lo = min(max(tail_min[f], 1), n)
        hi = min(max(tail_max[f], lo), n)
        vf = v[f]
        prev = vf
        cur = -1  # the start whose cross sums re, im hold
        for it in range(iterations + 1):
            if it > 0 and prev == vf:
                break  # converged: another pass would repeat this one exactly
            prev = vf
            stf = min(vf + 1 + margin, n - 1)
            if it == 0 and st_first[f] == stf:
                for m in range(m_train):
                    c = zw_first[f, m]
                    zw[0, m] = c
                    re[0, m] = c.real
                    im[0, m] = c.imag
                cur = stf
            else:
                if cur < 0 or stf > cur:
                    re[0, :] = 0.0
                    im[0, :] = 0.0
                    cur = n
                _cross_resume(zx, zy, wxt, wyt, f, cur - 1, stf, re, im)
                cur = stf
                for m in range(m_train):
                    zw[0, m] = complex(re[0, m], im[0, m])
            st[0] = stf
            match_segment_kernel(zz[f:f + 1], ww, zw, st, train, k, uniform, rotate,
                                 filled[f:f + 1], prof, res)
            split_profile_kernel(prof[0], filled[f], ei, k_act[f], k_ext[f], y)
            row = wtable[min(max(vf + 1 + margin, 0), n - 1)]
            free_tail_frame_kernel(s, x, x0, xs, y, row, min_len, kmax, lo, hi, penalty,
                                   noise_penalty, cand[f])
            sort_distal_first_kernel(cand[f])
            vf = grating_at_kernel(s, cand[f, 0])
        v[f] = vf
        row = wtable[min(max(vf + 1 + margin, 0), n - 1)]
        for g in range(n):
            weights[f, g] = row[g]
            for c in range(2):
                m_ext[f, g, c] = k_ext[f, g, c] * ei[g]
    shape_forces_kernel(s, grid, at, filled, m_ext, cand, weights, tangent_penalty, ridge,
                        forces, normals)
    for f in range(n_frames):
        edge = min(v[f], n - 2)
        any_out = False
        distal = False
        for g in range(n):
            a = filled[f, g, 0]
            b = filled[f, g, 1]
            if np.sqrt(a * a + b * b) > limit[g] and not masked[f, g]:
                any_out = True
                if g > edge:
                    distal = True
        outside_all[f] = any_out
        outside_distal[f] = distal
    return v


if njit is not None:
    _suffix_pass = njit(cache=True, nogil=True)(_suffix_pass)
    _prelude = njit(cache=True, nogil=True, error_model="numpy")(_prelude)
    _cross_resume = njit(cache=True, nogil=True)(_cross_resume)
    _joint = njit(cache=True, nogil=True, error_model="numpy")(_joint)


def frame_prelude(filled, masked, zz, invalid, layout, k, train, uniform, parts, ww, thr, rotate,
                  margin, search_mm, s, glrt_arrays, k_glrt, ridge):
    """The first compiled call of the fused path (see the module docstring).

    Parameters
    ----------
    filled : ndarray, shape (F, N, 2), 1/mm (finite); masked : ndarray of bool, (F, N)
    zz : ndarray, shape (F, N)
        The suffix sums of |z|^2 (``FreeSpaceModel.segment_sums``: NumPy's complex
        absolute value, whose rounding depends on its SIMD loop, is not repeated here).
    invalid : ndarray of bool, shape (F,)
    layout : the model's kNN grid (``FreeSpaceModel.knn_grid``); k : int
    train : ndarray, shape (M, N, 2); uniform : bool
    parts : the model's kernel arrays (``FreeSpaceModel.kernel_arrays``)
    ww : ndarray, shape (M, N), the training suffix sums of |w|^2
    thr : ndarray, shape (N,), or None (no consistency test)
    rotate : bool; margin : int; search_mm : float
        ``settings.rotation``, KACT_MARGIN_GRATINGS, CONSISTENCY_SEARCH_MM.
    s : ndarray, shape (N,), mm
    glrt_arrays : (train, sw, hw, hnorm2, tension) of ``detection.glrt_layout``
    k_glrt : int; ridge : float

    Returns
    -------
    dict of E (F, N, N), e_k, residual, glrt (F,), zz, the first joint start's cross
    sums zw_first (F, M) and st_first (F,) (-1: not kept), found (F,) and, for the found
    frames, v, tail_min, tail_max (F,)
    """
    n_frames, n, _ = filled.shape
    m_train = parts[0].shape[1]
    out = {"E": np.empty((n_frames, n, n)), "e_k": np.empty(n_frames),
           "zz": zz, "residual": np.empty(n_frames),
           "glrt": np.empty(n_frames),
           "zw_first": np.empty((n_frames, m_train), dtype=np.complex128)}
    for name in ("st_first", "last_bad", "v", "tail_min", "tail_max"):
        out[name] = np.empty(n_frames, dtype=np.int64)
    out["found"] = np.empty(n_frames, dtype=np.bool_)
    use_thr = thr is not None
    _, sw, hw, hnorm2, tension = glrt_arrays
    thr = np.ascontiguousarray(thr if use_thr else np.zeros(n), dtype=float)
    _prelude(filled, masked, invalid, *layout, int(k), train, bool(uniform), parts[0],
             parts[1], parts[3], ww, thr,
             use_thr, bool(rotate), int(margin), float(search_mm), s, sw, hw, hnorm2, tension,
             int(k_glrt), float(ridge), out["E"], out["e_k"], out["zz"], out["residual"],
             out["glrt"], out["zw_first"], out["st_first"], out["found"], out["last_bad"],
             out["v"], out["tail_min"], out["tail_max"])
    return out


def frame_joint(pre, filled, masked, v, parts, ww, k, uniform, rotate, ei, wtable, margin,
                iterations, s, seg_axis, min_len, kmax, penalty, noise_penalty, grid, at,
                tangent_penalty, ridge, limit):
    """The second compiled call of the fused path: returns v (F,), k_act, k_ext (F, N, 2),
    candidates (F, kmax) mm, weights (F, N), forces (F, kmax) N, normals (F, kmax, 2),
    outside_all and outside_distal (F,) (``pre`` from :func:`frame_prelude`, ``v`` the
    distal contact's grating before the first pass, ``seg_axis`` = (x0, xs, x) of
    ``_core.segment_axis``)."""
    n_frames, n, _ = filled.shape
    x0, xs, x = seg_axis
    v = np.array(v, dtype=np.int64)
    out = (v, np.empty((n_frames, n, 2)), np.empty((n_frames, n, 2)),
           np.empty((n_frames, int(kmax))), np.empty((n_frames, n)),
           np.empty((n_frames, int(kmax))), np.empty((n_frames, int(kmax), 2)),
           np.empty(n_frames, dtype=np.bool_), np.empty(n_frames, dtype=np.bool_))
    zx = np.ascontiguousarray(filled[..., 0])
    zy = np.ascontiguousarray(filled[..., 1])
    _joint(zx, zy, parts[0], parts[1], pre["zz"], ww, parts[2], int(k), bool(uniform),
           bool(rotate), filled, ei, wtable, int(margin), int(iterations), s, x, float(x0),
           float(xs), int(min_len), int(kmax), pre["tail_min"], pre["tail_max"],
           float(penalty), float(noise_penalty), pre["zw_first"], pre["st_first"], grid, at,
           float(tangent_penalty), float(ridge), limit, masked, *out)
    return out
