"""Compiled fast paths of the contact framework, each with its NumPy reference.

Private to the package (plain names, STYLE.md): :mod:`cathsense.contact.models` (suffix sums,
joint matches, consistency), :mod:`cathsense.contact.segmentation` (the free-tail
segmentation) and :mod:`cathsense.contact.moments` (the shape integration) call them when
:func:`use_compiled`; inside ``with numpy_reference():`` they run their NumPy code instead,
which the tests compare with (tests/contact/test_kernels.py); the segmentation kernel is in
:mod:`cathsense.contact._tail_kernel`, the kNN kernels in :mod:`cathsense.contact._knn_kernel`.
numba is optional at run time: without it the references run.
"""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

from cathsense.contact._cross_kernel import (
    cross_step_kernel,
    plain_minimum_kernel,
    rotated_argmin_kernel,
)

try:  # pragma: no cover - exercised where numba is installed (it is a dependency)
    from numba import njit

    from cathsense._compile_notice import announce_compilation

    announce_compilation()  # a one-line notice before the first (uncached) compilation
except ImportError:  # pragma: no cover
    njit = None

#: Whether numba is installed (else every caller runs its NumPy reference).
HAVE_NUMBA = njit is not None
_compiled = HAVE_NUMBA


def use_compiled() -> bool:
    """Whether the callers (models, segmentation, moments) run the compiled kernels now."""
    return _compiled


@contextmanager
def numpy_reference():
    """Run the NumPy references instead of the compiled kernels inside the ``with`` block
    (the tests and ``benchmarks/bench_contact.py`` compare the two; not thread-safe)."""
    global _compiled
    before = _compiled
    _compiled = False
    try:
        yield
    finally:
        _compiled = before


def suffix_cross_reference(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """zw[f, m, j] = sum_{g >= j} z[f, g] conj(w[m, g]), by NumPy cumulative sums.

    Parameters
    ----------
    z : ndarray of complex, shape (F, N)
        Query curvature kx + i ky.
    w : ndarray of complex, shape (M, N)
        Training curvature.

    Returns
    -------
    ndarray of complex, shape (F, M, N)
    """
    return np.cumsum((z[:, None, :] * np.conj(w)[None])[:, :, ::-1], axis=2)[:, :, ::-1]


if njit is not None:
    @njit(cache=True, nogil=True)
    def _suffix_cross(zx, zy, wx, wy, out):  # pragma: no cover - compiled
        n_frames, n = zx.shape
        m_train = wx.shape[0]
        for f in range(n_frames):
            for m in range(m_train):
                re = 0.0
                im = 0.0
                for g in range(n - 1, -1, -1):
                    re += zx[f, g] * wx[m, g] + zy[f, g] * wy[m, g]
                    im += zy[f, g] * wx[m, g] - zx[f, g] * wy[m, g]
                    out[f, m, g] = complex(re, im)
        return out
else:  # pragma: no cover
    _suffix_cross = None


def suffix_cross(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """:func:`suffix_cross_reference`, compiled (one pass, no temporaries) when numba is
    available; equal to the reference up to the order of the additions (~1e-16 relative)."""
    if not use_compiled():
        return suffix_cross_reference(z, w)
    z = np.asarray(z)
    w = np.asarray(w)
    out = np.empty((z.shape[0], w.shape[0], z.shape[1]), dtype=np.complex128)
    return _suffix_cross(np.ascontiguousarray(z.real), np.ascontiguousarray(z.imag),
                         np.ascontiguousarray(w.real), np.ascontiguousarray(w.imag), out)


# ----------------------------------------------------------------- joint free-space matches
# FreeSpaceModel.segment_consistency and .match_segments without exclusion, compiled (the
# NumPy code in models.py is the reference, ``reference=True``).

def _segment_minimum(zz, ww, zw, rotate, out):  # pragma: no cover - compiled
    n_frames, m_train, n = zw.shape
    for f in range(n_frames):
        for j in range(n):
            out[f, j] = np.inf
        for m in range(m_train):
            for j in range(n):
                c = zw[f, m, j]
                d = zz[f, j] + ww[m, j] - 2.0 * (abs(c) if rotate else c.real)
                if d < out[f, j]:
                    out[f, j] = d
    return out


def _match_segment(zz, ww, zw, start, train, k, uniform, rotate, curvature, profile,
                   residual):  # pragma: no cover - compiled
    # zw (F, M): the cross sums at each frame's start, zw[f, m] = zw_full[f, m, start[f]]
    n_frames, m_train = zw.shape
    n = zz.shape[1]
    idx = np.empty(k, dtype=np.int64)
    dk = np.empty(k)
    wts = np.empty(k)
    for f in range(n_frames):
        st = start[f]
        filled = 0
        for m in range(m_train):
            c = zw[f, m]
            base = zz[f, st] + ww[m, st]
            if rotate and filled == k:
                # base - 2 |c| >= dk[k - 1] for certain when base - dk[k - 1] (less a margin
                # far above the rounding of either side) exceeds 2 |c| > 0: most training
                # frames are rejected without the hypot of abs(c)
                gap = base - dk[k - 1] - 1e-13 * abs(base)
                if gap > 0.0 and gap * gap > 4.0 * (c.real * c.real + c.imag * c.imag) * (
                        1.0 + 1e-12):
                    continue
            d = base - 2.0 * (abs(c) if rotate else c.real)
            if filled < k:
                pos = filled
                filled += 1
            elif d < dk[k - 1]:
                pos = k - 1
            else:
                continue
            while pos > 0 and dk[pos - 1] > d:  # insertion keeps the k best, increasing
                dk[pos] = dk[pos - 1]
                idx[pos] = idx[pos - 1]
                pos -= 1
            dk[pos] = d
            idx[pos] = m
        any_zero = False
        for q in range(k):
            dist = np.sqrt(max(dk[q], 0.0))
            dk[q] = dist
            if dist <= 0.0:
                any_zero = True
        total = 0.0
        for q in range(k):
            if uniform:
                wts[q] = 1.0 / k
            elif any_zero:
                wts[q] = 1.0 if dk[q] <= 0.0 else 0.0
            else:
                wts[q] = 1.0 / dk[q]
            total += wts[q]
        if not uniform:
            for q in range(k):
                wts[q] = wts[q] / total
        for g in range(n):
            profile[f, g, 0] = 0.0
            profile[f, g, 1] = 0.0
        for q in range(k):
            ca = 1.0
            sa = 0.0
            if rotate:
                ph = zw[f, idx[q]]
                r = abs(ph)
                if r > 0:
                    rr = max(r, 1e-300)
                    ca = ph.real / rr
                    sa = ph.imag / rr
            for g in range(n):
                px = train[idx[q], g, 0]
                py = train[idx[q], g, 1]
                if rotate:
                    px, py = px * ca - py * sa, px * sa + py * ca
                profile[f, g, 0] += wts[q] * px
                profile[f, g, 1] += wts[q] * py
        acc = 0.0
        for g in range(st, n):
            dx = curvature[f, g, 0] - profile[f, g, 0]
            dy = curvature[f, g, 1] - profile[f, g, 1]
            acc += dx * dx + dy * dy
        residual[f] = np.sqrt(acc / (n - st))
    return residual


if njit is not None:
    _segment_minimum = njit(cache=True, nogil=True)(_segment_minimum)
    _match_segment = njit(cache=True, nogil=True, error_model="numpy")(_match_segment)


def segment_minimum(zz, ww, zw, rotate):
    """min over training frames m of zz[f, j] + ww[m, j] - 2 (|zw| or Re zw)[f, m, j], (F, N).

    Parameters
    ----------
    zz : ndarray, shape (F, N); ww : ndarray, shape (M, N); zw : complex ndarray, (F, M, N)
        Suffix sums (:class:`cathsense.contact.models.SegmentSums`).
    rotate : bool
    """
    out = np.empty(zz.shape)
    return _segment_minimum(zz, ww, zw, bool(rotate), out)


def match_segment(zz, ww, zw, start, train, k, uniform, rotate, curvature):
    """The joint match of segments start..N-1 (:meth:`FreeSpaceModel.match_segments`).

    Parameters
    ----------
    zz, ww : suffix sums, shapes (F, N), (M, N)
    zw : complex ndarray, shape (F, M)
        The cross suffix sums at each frame's start (:func:`cross_at`).
    start : ndarray of int, shape (F,)
    train : ndarray, shape (M, N, 2), 1/mm
    k : int
    uniform : bool
        Uniform weights, else inverse distance (exact matches win).
    rotate : bool
    curvature : ndarray, shape (F, N, 2), 1/mm

    Returns
    -------
    profile : ndarray, shape (F, N, 2), 1/mm; residual : ndarray, shape (F,), 1/mm
    """
    n_frames = zz.shape[0]
    profile = np.empty((n_frames, zz.shape[1], 2))
    residual = np.empty(n_frames)
    _match_segment(zz, ww, zw, np.ascontiguousarray(start, dtype=np.int64), train, int(k),
                   bool(uniform), bool(rotate), np.ascontiguousarray(curvature, dtype=float),
                   profile, residual)
    return profile, residual


def _suffix_cross_min(zx, zy, wxt, wyt, zz, wwt, out, dmin, dmin_rot, store,
                      out0):  # pragma: no cover
    # training parts transposed (N, M) and out (F, N, M): the inner loop runs over training
    # frames, contiguously; each zw element is summed over g in the same order as
    # _suffix_cross
    n_frames, n = zx.shape
    m_train = wxt.shape[1]
    re = np.empty(m_train)
    im = np.empty(m_train)
    dp = np.empty(m_train)
    mag2 = np.empty(m_train)
    for f in range(n_frames):
        re[:] = 0.0
        im[:] = 0.0
        for g in range(n - 1, -1, -1):
            zzg = zz[f, g]
            cross_step_kernel(re, im, re, im, zx[f, g], zy[f, g], zzg, wxt[g], wyt[g], wwt[g], dp,
                              mag2)
            if store:
                for m in range(m_train):
                    out[f, g, m] = complex(re[m], im[m])
            lo = plain_minimum_kernel(dp)
            arg_rot = rotated_argmin_kernel(zzg, wwt[g], mag2)
            dmin[f, g] = lo
            # the winner's value again with hypot, as the reference computes |zw|
            dmin_rot[f, g] = zzg + wwt[g, arg_rot] - 2.0 * np.hypot(re[arg_rot], im[arg_rot])
        for m in range(m_train):
            out0[f, m] = complex(re[m], im[m])
    return out


def _cross_at(zx, zy, wxt, wyt, start, out):  # pragma: no cover - compiled
    # the cross suffix sums at one start per frame, summed exactly as _suffix_cross_min
    # (from the last grating down, the same operations): the same bits
    n_frames, n = zx.shape
    m_train = wxt.shape[1]
    re = np.empty(m_train)
    im = np.empty(m_train)
    for f in range(n_frames):
        re[:] = 0.0
        im[:] = 0.0
        for g in range(n - 1, start[f] - 1, -1):
            ax = zx[f, g]
            ay = zy[f, g]
            for m in range(m_train):
                r = re[m] + (ax * wxt[g, m] + ay * wyt[g, m])
                i = im[m] + (ay * wxt[g, m] - ax * wyt[g, m])
                re[m] = r
                im[m] = i
        for m in range(m_train):
            out[f, m] = complex(re[m], im[m])
    return out


if njit is not None:
    _suffix_cross_min = njit(cache=True, nogil=True)(_suffix_cross_min)
    _cross_at = njit(cache=True, nogil=True)(_cross_at)

# plain names for the fused kernels of other modules (contact._joint_kernel, _frame_kernel)
match_segment_kernel = _match_segment
cross_at_kernel = _cross_at


def cross_at(zx, zy, wxt, wyt, start):
    """The cross suffix sums zw[f, :, start[f]] (F, M) from the parts of
    :func:`suffix_cross_min`, bit-identical to its values, for the frames whose pass kept
    only the first start."""
    out = np.empty((zx.shape[0], wxt.shape[1]), dtype=np.complex128)
    return _cross_at(zx, zy, wxt, wyt, np.ascontiguousarray(start, dtype=np.int64), out)


def suffix_cross_min(zx, zy, wxt, wyt, zz, wwt, *, store=True):
    """:func:`suffix_cross` from the real and imaginary parts (zx, zy (F, N); the training
    parts transposed, wxt, wyt (N, M), C-contiguous, cached by the model) and, in the same
    pass, :func:`segment_minimum` without and with rotation (zz (F, N), wwt (N, M): the
    suffix sums of |z|^2 and |w|^2). The search for the rotated minimum uses
    sqrt(re^2 + im^2) (hypot, as in the reference, would double the time); the winner's
    value is then recomputed with hypot, because the cancellation in zz + ww - 2 |zw|
    amplifies the rounding of |zw| for a close match.

    With ``store=False`` the (F, M, N) sums are not kept (their 1.3 MB per frame at 2,100 x
    38 cost more than recomputing the few starts needed, :func:`cross_at`): zw is None.

    Returns
    -------
    zw : complex ndarray, shape (F, M, N) (a view of an (F, N, M) array), or None
    d2_min, d2_min_rotated : ndarray, shape (F, N)
    zw0 : complex ndarray, shape (F, M)
        The sums from the first grating (zw[:, :, 0]).
    """
    shape = (zx.shape[0], zx.shape[1], wxt.shape[1]) if store else (1, 1, 1)
    out = np.empty(shape, dtype=np.complex128)
    out0 = np.empty((zx.shape[0], wxt.shape[1]), dtype=np.complex128)
    dmin = np.empty(zx.shape)
    dmin_rot = np.empty(zx.shape)
    _suffix_cross_min(zx, zy, wxt, wyt, zz, wwt, out, dmin, dmin_rot, bool(store), out0)
    return (np.swapaxes(out, 1, 2) if store else None), dmin, dmin_rot, out0


# ----------------------------------------------------------------- shape integration
# cathsense.contact.moments.fiber_shape, compiled: the same rotation steps (Rodrigues), their
# product taken sequentially instead of by the reference's log-depth scan (equal up to
# rounding), and the same trapezoidal centreline.

def _fiber_shape(ds, k, R, r):  # pragma: no cover - compiled
    n_frames, n_s, _ = k.shape
    E = np.empty((3, 3))
    for f in range(n_frames):
        for a in range(3):
            for b in range(3):
                R[f, 0, a, b] = 1.0 if a == b else 0.0
            r[f, 0, a] = 0.0
        for i in range(n_s - 1):
            kx = 0.5 * (k[f, i + 1, 0] + k[f, i, 0])
            ky = 0.5 * (k[f, i + 1, 1] + k[f, i, 1])
            w0 = -ky * ds[i]
            w1 = kx * ds[i]
            th = np.sqrt(w0 * w0 + w1 * w1)
            if th > 1e-12:
                ca = np.sin(th) / max(th, 1e-300)
                cb = (1 - np.cos(th)) / max(th, 1e-300) ** 2
            else:
                ca = 1.0 - th**2 / 6
                cb = 0.5 - th**2 / 24
            # W = [w]x with w = (w0, w1, 0); W @ W = w w^T - |w|^2 I
            E[0, 0] = 1.0 + cb * (w0 * w0 - th * th)
            E[0, 1] = cb * (w0 * w1)
            E[0, 2] = ca * w1
            E[1, 0] = cb * (w1 * w0)
            E[1, 1] = 1.0 + cb * (w1 * w1 - th * th)
            E[1, 2] = -ca * w0
            E[2, 0] = -ca * w1
            E[2, 1] = ca * w0
            E[2, 2] = 1.0 - cb * (th * th)
            for a in range(3):
                for b in range(3):
                    R[f, i + 1, a, b] = (R[f, i, a, 0] * E[0, b] + R[f, i, a, 1] * E[1, b]
                                         + R[f, i, a, 2] * E[2, b])
            for a in range(3):
                r[f, i + 1, a] = r[f, i, a] + 0.5 * (R[f, i + 1, a, 2] + R[f, i, a, 2]) * ds[i]
    return R


if njit is not None:
    _fiber_shape = njit(cache=True, nogil=True)(_fiber_shape)


def fiber_shape_compiled(ds, curvature_grid):
    """Frames R (F, S, 3, 3) and centreline r (F, S, 3), mm, as
    :func:`cathsense.contact.moments.fiber_shape` (ds (S - 1,) mm, curvature_grid (F, S, 2)
    1/mm)."""
    k = np.ascontiguousarray(curvature_grid, dtype=float)
    n_frames, n_s, _ = k.shape
    R = np.empty((n_frames, n_s, 3, 3))
    r = np.empty((n_frames, n_s, 3))
    _fiber_shape(np.ascontiguousarray(ds, dtype=float), k, R, r)
    return R, r


# ----------------------------------------------------------------- force fit
# The normal equations of cathsense.contact.moments.fit_forces (G = A^T W A, b = A^T W y for
# the moment design A of equation (1) there), compiled: the same design, summed in loops
# instead of einsum (equal up to rounding).

def _force_normal_equations(s, at, r, R, sc, gi, w, y, G, b):  # pragma: no cover - compiled
    n_frames, m = sc.shape
    n = s.size
    p = 3 * m
    A = np.zeros((2, p))
    for f in range(n_frames):
        G[f] = 0.0
        b[f] = 0.0
        for j in range(n):
            g = at[j]
            A[:] = 0.0
            for k in range(m):
                if not s[j] < sc[f, k]:
                    continue
                d0 = r[f, gi[f, k], 0] - r[f, g, 0]
                d1 = r[f, gi[f, k], 1] - r[f, g, 1]
                d2 = r[f, gi[f, k], 2] - r[f, g, 2]
                for c in range(2):
                    # row c of P = R^T[:2] times [d]x
                    r0 = R[f, g, 0, c]
                    r1 = R[f, g, 1, c]
                    r2 = R[f, g, 2, c]
                    A[c, 3 * k] = r1 * d2 - r2 * d1
                    A[c, 3 * k + 1] = -r0 * d2 + r2 * d0
                    A[c, 3 * k + 2] = r0 * d1 - r1 * d0
            wj = w[f, j]
            for c in range(2):
                for u in range(p):
                    au = A[c, u] * wj
                    if au == 0.0:
                        continue
                    b[f, u] += au * y[f, j, c]
                    for v in range(p):
                        G[f, u, v] += au * A[c, v]
    return G


if njit is not None:
    _force_normal_equations = njit(cache=True, nogil=True)(_force_normal_equations)


def force_normal_equations(s, at, r, R, sc, gi, w, y):
    """G (F, 3m, 3m) and b (F, 3m) of the force fit.

    Parameters
    ----------
    s : ndarray, shape (N,), mm; at : ndarray of int, shape (N,)
        Gratings and their indices on the integration grid.
    r, R : ndarray, shapes (F, S, 3), (F, S, 3, 3)
        Centreline (mm) and frames on the grid (:func:`fiber_shape_compiled`).
    sc : ndarray, shape (F, m), mm
        Contacts (-inf where none); gi : ndarray of int, shape (F, m), their grid indices.
    w : ndarray, shape (F, N); y : ndarray, shape (F, N, 2), N mm
    """
    n_frames, m = sc.shape
    G = np.empty((n_frames, 3 * m, 3 * m))
    b = np.empty((n_frames, 3 * m))
    _force_normal_equations(np.ascontiguousarray(s, dtype=float),
                            np.ascontiguousarray(at, dtype=np.int64),
                            np.ascontiguousarray(r), np.ascontiguousarray(R),
                            np.ascontiguousarray(sc, dtype=float),
                            np.ascontiguousarray(gi, dtype=np.int64),
                            np.ascontiguousarray(w, dtype=float),
                            np.ascontiguousarray(y, dtype=float), G, b)
    return G, b


def _shape_forces(s, grid, at, k, m_ext, cand, w, pen, ridge, force, normal):  # pragma: no cover
    n_frames, n, _ = k.shape
    n_s = grid.size
    m = cand.shape[1]
    p = 3 * m
    ds = np.empty(n_s - 1)
    for i in range(n_s - 1):
        ds[i] = grid[i + 1] - grid[i]
    # linear interpolation of the grating curvature onto the grid (moments.curvature_on_grid)
    lo = np.empty(n_s, dtype=np.int64)
    u = np.empty(n_s)
    for q in range(n_s):
        i = np.searchsorted(s, grid[q], side="right") - 1
        i = min(max(i, 0), n - 2)
        lo[q] = i
        u[q] = (grid[q] - s[i]) / (s[i + 1] - s[i])
    kg = np.empty((1, n_s, 2))
    R = np.empty((1, n_s, 3, 3))
    r = np.empty((1, n_s, 3))
    y = np.empty((1, n, 2))
    sc = np.empty((1, m))
    gi = np.empty((1, m), dtype=np.int64)
    G = np.empty((1, p, p))
    b = np.empty((1, p))
    for f in range(n_frames):
        for q in range(n_s):
            for c in range(2):
                kg[0, q, c] = k[f, lo[q], c] * (1 - u[q]) + k[f, lo[q] + 1, c] * u[q]
        _fiber_shape(ds, kg, R, r)
        for j in range(n):
            y[0, j, 0] = -m_ext[f, j, 1]
            y[0, j, 1] = m_ext[f, j, 0]
        for c in range(m):
            ok = np.isfinite(cand[f, c])
            sc[0, c] = cand[f, c] if ok else -np.inf
            g = np.searchsorted(grid, (cand[f, c] if ok else 0.0) - 1e-9)
            gi[0, c] = min(max(g, 0), n_s - 1)
        _force_normal_equations(s, at, r, R, sc, gi, w[f:f + 1], y, G, b)
        for c in range(m):
            if not np.isfinite(cand[f, c]):
                for a in range(3):
                    G[0, 3 * c + a, 3 * c + a] += 1.0
        trace = 0.0
        for a in range(p):
            trace += G[0, a, a]
        if pen > 0:
            scale = trace / p
            for c in range(m):
                for a in range(3):
                    for e in range(3):
                        G[0, 3 * c + a, 3 * c + e] += pen * scale * (
                            R[0, gi[0, c], a, 2] * R[0, gi[0, c], e, 2])
        trace = 0.0
        for a in range(p):
            trace += G[0, a, a]
        A = G[0].copy()
        reg = ridge * max(trace, 1e-300)
        for a in range(p):
            A[a, a] += reg
        x = np.linalg.solve(A, b[0].copy())
        for c in range(m):
            if not np.isfinite(cand[f, c]):
                force[f, c] = np.nan
                normal[f, c, 0] = np.nan
                normal[f, c, 1] = np.nan
                continue
            fx = x[3 * c]
            fy = x[3 * c + 1]
            fz = x[3 * c + 2]
            force[f, c] = np.sqrt(fx * fx + fy * fy + fz * fz)
            # the force in the fiber frame at the contact (Geometry.to_fiber): R^T F
            g = gi[0, c]
            nx = R[0, g, 0, 0] * fx + R[0, g, 1, 0] * fy + R[0, g, 2, 0] * fz
            ny = R[0, g, 0, 1] * fx + R[0, g, 1, 1] * fy + R[0, g, 2, 1] * fz
            nn = np.sqrt(nx * nx + ny * ny)
            normal[f, c, 0] = nx / nn
            normal[f, c, 1] = ny / nn
    return force


if njit is not None:
    _shape_forces = njit(cache=True, nogil=True, error_model="numpy")(_shape_forces)
shape_forces_kernel = _shape_forces  # (plain name for contact._frame_kernel)


def shape_forces_compiled(s, grid, at, curvature, m_ext, contacts_s_mm, weights,
                          tangent_penalty, ridge):
    """:func:`cathsense.contact._core.shape_forces` in one compiled pass per frame: the shape
    on the grid, the normal equations of the force fit with its tangent penalty and ridge,
    the solve, the magnitudes and the fiber-frame directions (equal up to rounding).

    Parameters
    ----------
    s : ndarray, shape (N,), mm; grid, at : the integration grid (moments.shape_grid)
    curvature, m_ext : ndarray, shape (F, N, 2) (1/mm; N mm)
    contacts_s_mm : ndarray, shape (F, m), mm (NaN = none)
    weights : ndarray, shape (F, N)
    tangent_penalty, ridge : float

    Returns
    -------
    force : ndarray, shape (F, m), N; normal : ndarray, shape (F, m, 2)
    """
    n_frames, m = np.shape(contacts_s_mm)
    force = np.empty((n_frames, m))
    normal = np.empty((n_frames, m, 2))
    _shape_forces(np.ascontiguousarray(s, dtype=float), np.ascontiguousarray(grid, dtype=float),
                  np.ascontiguousarray(at, dtype=np.int64),
                  np.ascontiguousarray(curvature, dtype=float),
                  np.ascontiguousarray(m_ext, dtype=float),
                  np.ascontiguousarray(contacts_s_mm, dtype=float),
                  np.ascontiguousarray(np.broadcast_to(weights, (n_frames, np.shape(s)[0])),
                                       dtype=float),
                  float(tangent_penalty), float(ridge), force, normal)
    return force, normal


def _error_matrix_mean(k, profiles, valid, E, e_k):  # pragma: no cover - compiled
    n_frames, n, _ = k.shape
    for f in range(n_frames):
        total = 0.0
        count = 0
        for i in range(n):
            for j in range(n):
                dx = k[f, i, 0] - profiles[f, j, i, 0]
                dy = k[f, i, 1] - profiles[f, j, i, 1]
                e = np.sqrt(dx * dx + dy * dy)
                E[f, i, j] = e
                if valid[f, i] and valid[f, j] and np.isfinite(e):
                    total += e
                    count += 1
        e_k[f] = total / count if count > 0 else np.nan
    return e_k


if njit is not None:
    _error_matrix_mean = njit(cache=True, nogil=True)(_error_matrix_mean)
error_matrix_kernel = _error_matrix_mean  # (plain name for contact._frame_kernel)


def error_matrix_mean(curvature, profiles, valid):
    """E_k (eq. 6, :func:`cathsense.contact.detection.error_matrix`) and e_k (eq. 7, the mean
    of E_k over the pairs of valid gratings, :func:`~cathsense.contact.detection.mean_error`;
    summed in another order, equal up to rounding) in one pass.

    Parameters
    ----------
    curvature : ndarray, shape (F, N, 2), 1/mm; profiles : ndarray, shape (F, N, N, 2), 1/mm
    valid : ndarray of bool, shape (F, N)

    Returns
    -------
    E : ndarray, shape (F, N, N), 1/mm; e_k : ndarray, shape (F,), 1/mm
    """
    n_frames, n, _ = np.shape(curvature)
    E = np.empty((n_frames, n, n))
    e_k = np.empty(n_frames)
    _error_matrix_mean(np.ascontiguousarray(curvature, dtype=float),
                       np.ascontiguousarray(profiles, dtype=float),
                       np.ascontiguousarray(valid, dtype=np.bool_), E, e_k)
    return E, e_k
