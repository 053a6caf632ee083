"""The joint passes of :func:`cathsense.contact._core.analyse_frames` in one compiled call.

Per frame, the loop of the default path (``actuation="joint"``, ``selection="bic"``,
``segment_on="vector"``): k_act matched from the gratings distal of the distal contact
(:func:`cathsense.contact._kernels.cross_at` then ``match_segment``), the external moment,
the segmentation weights of that start, the free-tail segmentation
(:mod:`cathsense.contact._tail_kernel`) and the distal contact's grating, until the grating
repeats. The same kernels in the same order as the Python loop of ``analyse_frames`` (which
stays the reference, and the path with the NumPy references): the same bits. A frame whose
grating repeated would repeat its pass exactly, so stopping per frame instead of when every
frame of the block has converged changes nothing. Plain names: private to the package.
"""

from __future__ import annotations

import numpy as np

from cathsense.contact._kernels import cross_at_kernel, match_segment_kernel, njit
from cathsense.contact._tail_kernel import free_tail_frame_kernel, sort_distal_first_kernel


def _grating_at(s, s_mm):  # pragma: no cover - compiled
    # localization.index_at: searchsorted(s, s_mm + 1e-9, "right") - 1 clipped to 1..N-1
    # (NaN sorts last there)
    n = s.size
    val = s_mm + 1e-9
    count = n
    if not np.isnan(val):
        count = 0
        while count < n and s[count] <= val:
            count += 1
    return min(max(count - 1, 1), n - 1)


def _split_profile(prof, filled, ei, k_act, k_ext, y):  # pragma: no cover - compiled
    # one frame's matched free-space profile -> k_act, k_ext = filled - k_act and the
    # external moment samples y = k_ext EI (0 where not finite) for the free-tail fit
    for g in range(prof.shape[0]):
        for c in range(2):
            ka = prof[g, c]
            k_act[g, c] = ka
            ke = filled[g, c] - ka
            k_ext[g, c] = ke
            p = ke * ei[g]
            y[g, c] = p if np.isfinite(p) else 0.0


def _joint_passes(zx, zy, wxt, wyt, zz, ww, train, k, uniform, rotate, filled, ei, wtable,
                  margin, iterations, s, x, x0, xs, min_len, kmax, lo, hi, penalty,
                  noise_penalty, v, k_act, k_ext, cand, weights):  # pragma: no cover
    n_frames, n = zz.shape
    m_train = wxt.shape[1]
    zw = np.empty((1, m_train), dtype=np.complex128)
    st = np.empty(1, dtype=np.int64)
    prof = np.empty((1, n, 2))
    res = np.empty(1)
    y = np.empty((n, 2))
    for f in range(n_frames):
        vf = v[f]
        prev = vf
        for it in range(iterations + 1):
            if it > 0 and prev == vf:
                break  # converged: another pass would repeat this one exactly
            prev = vf
            st[0] = min(vf + 1 + margin, n - 1)
            cross_at_kernel(zx[f:f + 1], zy[f:f + 1], wxt, wyt, st, zw)
            match_segment_kernel(zz[f:f + 1], ww, zw, st, train, k, uniform, rotate,
                                 filled[f:f + 1], prof, res)
            _split_profile(prof[0], filled[f], ei, k_act[f], k_ext[f], y)
            row = wtable[min(max(vf + 1 + margin, 0), n - 1)]
            free_tail_frame_kernel(s, x, x0, xs, y, row, min_len, kmax, lo[f], hi[f], penalty,
                                   noise_penalty, cand[f])
            sort_distal_first_kernel(cand[f])
            vf = _grating_at(s, cand[f, 0])
        v[f] = vf
        row = wtable[min(max(vf + 1 + margin, 0), n - 1)]
        for g in range(n):
            weights[f, g] = row[g]
    return v


if njit is not None:
    _grating_at = njit(cache=True, nogil=True)(_grating_at)
    _split_profile = njit(cache=True, nogil=True)(_split_profile)
    _joint_passes = njit(cache=True, nogil=True, error_model="numpy")(_joint_passes)

# plain names for contact._frame_kernel
grating_at_kernel = _grating_at
split_profile_kernel = _split_profile


def joint_passes(parts, sums, k, uniform, rotate, filled, ei, wtable, margin, iterations,
                 s, x, x0, xs, min_len, kmax, lo, hi, penalty, noise_penalty, v):
    """Run the joint passes of F frames (see the module docstring).

    Parameters
    ----------
    parts : tuple
        The model's kernel arrays (``FreeSpaceModel.kernel_arrays``: Re w^T, Im w^T, w, ...).
    sums : SegmentSums
        From the compiled suffix pass (``zw`` not kept).
    filled : ndarray, shape (F, N, 2), 1/mm
    ei : ndarray, shape (N,)
    wtable : ndarray, shape (N, N)
        The segmentation weights of every start (``_core.segmentation_weights``).
    v : ndarray of int, shape (F,)
        The distal contact's grating before the first pass.
    Other parameters: those of ``analyse_frames``' loop.

    Returns
    -------
    v (F,), k_act (F, N, 2), k_ext (F, N, 2), candidates (F, kmax) mm, weights (F, N)
    """
    n_frames, n, _ = filled.shape
    q = sums.curvature
    v = np.array(v, dtype=np.int64)
    k_act = np.empty((n_frames, n, 2))
    k_ext = np.empty((n_frames, n, 2))
    cand = np.empty((n_frames, int(kmax)))
    weights = np.empty((n_frames, n))
    _joint_passes(np.ascontiguousarray(q[..., 0]), np.ascontiguousarray(q[..., 1]), parts[0],
                  parts[1], sums.zz, sums.ww, parts[2], int(k), bool(uniform), bool(rotate),
                  np.ascontiguousarray(filled, dtype=float), np.ascontiguousarray(ei, dtype=float),
                  wtable, int(margin), int(iterations), np.ascontiguousarray(s, dtype=float),
                  x, float(x0), float(xs), int(min_len), int(kmax),
                  np.ascontiguousarray(lo, dtype=np.int64),
                  np.ascontiguousarray(hi, dtype=np.int64), float(penalty),
                  float(noise_penalty), v, k_act, k_ext, cand, weights)
    return v, k_act, k_ext, cand, weights
