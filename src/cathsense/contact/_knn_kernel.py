"""The compiled single-grating kNN models (numba): the queries of all N models by brute
force and their weighted average, with their references in
:meth:`cathsense.contact.models.FreeSpaceModel.predict` (``with numpy_reference():``, see
:mod:`cathsense.contact._kernels`; tests/contact/test_kernels.py compares them). Private to
the package, plain names (STYLE.md).
"""

from __future__ import annotations

import numpy as np

from cathsense.contact._kernels import njit


# ----------------------------------------------------------------- the k nearest so far
def _insert_nearest(dk, ik, filled, k, dm, m):  # pragma: no cover - compiled
    # (dm, m) into the k best (dk, ik) so far, ordered by (squared distance, index): the
    # brute force's first-index-on-ties whatever order the candidates come in; returns the
    # new count of filled places. Callers reject the candidates that cannot enter first
    # (most of them), inline: a call per candidate costs the brute force 7x.
    if filled < k:
        pos = filled
        filled += 1
    else:
        pos = k - 1
    while pos > 0 and (dk[pos - 1] > dm or (dk[pos - 1] == dm and ik[pos - 1] > m)):
        dk[pos] = dk[pos - 1]
        ik[pos] = ik[pos - 1]
        pos -= 1
    dk[pos] = dm
    ik[pos] = m
    return filled


if njit is not None:
    _insert_nearest = njit(cache=True, nogil=True)(_insert_nearest)


# ----------------------------------------------------------------- single-grating models
# The weighted neighbour average of FreeSpaceModel.predict (weights as models._weights,
# then einsum "cik,cikjd->cijd"), compiled.

def _knn_profiles(idx, dist, train, uniform, out):  # pragma: no cover - compiled
    n_frames, n, k = idx.shape
    n_g = train.shape[1]
    wts = np.empty(k)
    for f in range(n_frames):
        for i in range(n):
            any_zero = False
            for q in range(k):
                if dist[f, i, q] <= 0.0:
                    any_zero = True
            total = 0.0
            for q in range(k):
                if uniform:
                    wts[q] = 1.0 / k
                elif any_zero:
                    wts[q] = 1.0 if dist[f, i, q] <= 0.0 else 0.0
                else:
                    wts[q] = 1.0 / dist[f, i, q]
                total += wts[q]
            if not uniform:
                for q in range(k):
                    wts[q] = wts[q] / total
            for j in range(n_g):
                ax = 0.0
                ay = 0.0
                for q in range(k):
                    ax += wts[q] * train[idx[f, i, q], j, 0]
                    ay += wts[q] * train[idx[f, i, q], j, 1]
                out[f, i, j, 0] = ax
                out[f, i, j, 1] = ay
    return out


if njit is not None:
    _knn_profiles = njit(cache=True, nogil=True)(_knn_profiles)


def knn_profiles(idx, dist, train, uniform):
    """Predicted profiles (F, N, N, 2) from the neighbours idx, dist (F, N, k) of every
    grating's model and the training curvature (M, N, 2) (C-contiguous)."""
    out = np.empty((idx.shape[0], idx.shape[1], train.shape[1], 2))
    return _knn_profiles(np.ascontiguousarray(idx, dtype=np.int64),
                         np.ascontiguousarray(dist, dtype=float), train, bool(uniform), out)


def _knn_query(q, train_t, k, idx, dist):  # pragma: no cover - compiled
    n_frames, n, _ = q.shape
    m_train = train_t.shape[2]
    d = np.empty(m_train)
    dk = np.empty(k)
    ik = np.empty(k, dtype=np.int64)
    for f in range(n_frames):
        for i in range(n):
            qx = q[f, i, 0]
            qy = q[f, i, 1]
            for m in range(m_train):  # no branch: this loop vectorises
                dx = train_t[i, 0, m] - qx
                dy = train_t[i, 1, m] - qy
                d[m] = dx * dx + dy * dy
            filled = 0
            for m in range(m_train):  # the k nearest, increasing (first index on ties)
                if filled < k or d[m] < dk[k - 1]:
                    filled = _insert_nearest(dk, ik, filled, k, d[m], m)
            for j in range(k):
                idx[f, i, j] = ik[j]
                dist[f, i, j] = np.sqrt(dk[j])
    return idx


if njit is not None:
    _knn_query = njit(cache=True, nogil=True)(_knn_query)


def knn_query(q, train_t, k):
    """The k nearest training inputs of every grating's query input, by brute force: the same
    neighbours and distances as the cKDTree of FreeSpaceModel.neighbours (its reference),
    up to the order of exact ties.

    Parameters
    ----------
    q : ndarray, shape (F, N, 2), 1/mm (finite)
    train_t : ndarray, shape (N, 2, M), 1/mm
        The training curvature transposed, C-contiguous (cached by the model).
    k : int

    Returns
    -------
    index : ndarray of int, shape (F, N, k); distance : ndarray, shape (F, N, k), 1/mm
    """
    n_frames, n, _ = q.shape
    idx = np.empty((n_frames, n, k), dtype=np.int64)
    dist = np.empty((n_frames, n, k))
    _knn_query(np.ascontiguousarray(q, dtype=float), train_t, int(k), idx, dist)
    return idx, dist


#: Training inputs per grid cell (on average) of :func:`grid_layout`.
GRID_POINTS_PER_CELL = 4.0


def grid_layout(train):
    """Per grating, the training inputs bucketed in a uniform grid of square cells over their
    bounding box (row-major cells, points sorted by cell), for :func:`knn_query_grid`:
    origin (N, 2), cell size (N,), cells per axis (N, 2), cell starts (N, C + 1),
    coordinates (N, 2, M) and original training indices (N, M) in cell order."""
    m_train, n, _ = train.shape
    target = max(1.0, np.sqrt(m_train / GRID_POINTS_PER_CELL))
    origin = train.min(axis=0)  # (N, 2)
    span = np.maximum(train.max(axis=0) - origin, 1e-300)
    h = span.max(axis=1) / target
    cells = np.minimum(np.floor(span / h[:, None]).astype(np.int64) + 1, int(4 * target) + 1)
    h = np.maximum(h, (span / cells).max(axis=1) * (1 + 1e-12))
    n_cells = int((cells[:, 0] * cells[:, 1]).max())
    starts = np.zeros((n, n_cells + 1), dtype=np.int64)
    coords = np.empty((n, 2, m_train))
    order = np.empty((n, m_train), dtype=np.int64)
    for i in range(n):
        c = np.minimum(((train[:, i] - origin[i]) / h[i]).astype(np.int64), cells[i] - 1)
        cell = c[:, 0] * cells[i, 1] + c[:, 1]
        o = np.argsort(cell, kind="stable")
        order[i], coords[i] = o, train[o, i].T
        starts[i, 1:] = np.cumsum(np.bincount(cell, minlength=n_cells))
    return origin, h, cells, starts, np.ascontiguousarray(coords), order


def _cell_gap2(qx, qy, x0, x1, y0, y1, slack):  # pragma: no cover - compiled
    # squared distance from (qx, qy) to the rectangle [x0, x1] x [y0, y1], each side moved
    # out by slack (a lower bound whatever the rounding of the cell edges)
    dx = max(max(x0 - qx, qx - x1) - slack, 0.0)
    dy = max(max(y0 - qy, qy - y1) - slack, 0.0)
    return dx * dx + dy * dy


def _scan_cell(i, cell, starts, coords, order, qx, qy, dk, ik, filled,
               k):  # pragma: no cover - compiled
    for j in range(starts[i, cell], starts[i, cell + 1]):
        dx = coords[i, 0, j] - qx
        dy = coords[i, 1, j] - qy
        dm = dx * dx + dy * dy
        m = order[i, j]
        if filled < k or dm < dk[k - 1] or (dm == dk[k - 1] and m < ik[k - 1]):
            filled = _insert_nearest(dk, ik, filled, k, dm, m)
    return filled


def _knn_query_grid(q, origin, h, cells, starts, coords, order, k, idx,
                    dist):  # pragma: no cover - compiled
    # the k nearest as _knn_query, visiting grid cells ring by ring around the query's cell
    # (only the ring's cells) and stopping once every unvisited cell is farther than the k-th
    # best (the distance to the rectangles of unvisited cells, a lower bound); a cell farther
    # than the k-th best is not scanned. The k best by (distance, index) do not depend on the
    # order of the candidates: the brute force's neighbours, the distance computed as there
    # (the same bits)
    n_frames, n, _ = q.shape
    dk = np.empty(k)
    ik = np.empty(k, dtype=np.int64)
    for f in range(n_frames):
        for i in range(n):
            qx = q[f, i, 0]
            qy = q[f, i, 1]
            gx = cells[i, 0]
            gy = cells[i, 1]
            ox = origin[i, 0]
            oy = origin[i, 1]
            hi = h[i]
            slack = 1e-9 * hi
            cx = min(max(int(np.floor((qx - ox) / hi)), 0), gx - 1)
            cy = min(max(int(np.floor((qy - oy) / hi)), 0), gy - 1)
            filled = 0
            r = 0
            while True:
                a0 = max(cx - r, 0)
                a1 = min(cx + r, gx - 1)
                b0 = max(cy - r, 0)
                b1 = min(cy + r, gy - 1)
                for a in range(a0, a1 + 1):
                    if a == cx - r or a == cx + r:
                        b_first, b_last, b_step = b0, b1, 1  # a whole row of the ring
                    else:  # the ring's two ends of this row (inside: visited already)
                        b_first, b_last, b_step = cy - r, cy + r, 2 * r
                    for b in range(b_first, b_last + 1, b_step):
                        if b < 0 or b >= gy:
                            continue
                        if filled < k or _cell_gap2(
                                qx, qy, ox + a * hi, ox + (a + 1) * hi, oy + b * hi,
                                oy + (b + 1) * hi, slack) <= dk[k - 1] * (1.0 + 1e-9):
                            filled = _scan_cell(i, a * gy + b, starts, coords, order, qx, qy,
                                                dk, ik, filled, k)
                # every cell not yet visited lies in one of the four regions beyond the
                # block's sides
                bound = np.inf
                x_lo = ox
                x_hi = ox + gx * hi
                y_lo = oy
                y_hi = oy + gy * hi
                if cx - r > 0:
                    bound = min(bound, _cell_gap2(qx, qy, x_lo, ox + (cx - r) * hi, y_lo, y_hi,
                                                  slack))
                if cx + r < gx - 1:
                    bound = min(bound, _cell_gap2(qx, qy, ox + (cx + r + 1) * hi, x_hi, y_lo,
                                                  y_hi, slack))
                if cy - r > 0:
                    bound = min(bound, _cell_gap2(qx, qy, x_lo, x_hi, y_lo, oy + (cy - r) * hi,
                                                  slack))
                if cy + r < gy - 1:
                    bound = min(bound, _cell_gap2(qx, qy, x_lo, x_hi, oy + (cy + r + 1) * hi,
                                                  y_hi, slack))
                if bound == np.inf:
                    break  # the whole grid was visited
                if filled == k and bound > dk[k - 1] * (1.0 + 1e-9):
                    break
                r += 1
            for j in range(k):
                idx[f, i, j] = ik[j]
                dist[f, i, j] = np.sqrt(dk[j])
    return idx


if njit is not None:
    _cell_gap2 = njit(cache=True, nogil=True)(_cell_gap2)
    _scan_cell = njit(cache=True, nogil=True)(_scan_cell)
    _knn_query_grid = njit(cache=True, nogil=True)(_knn_query_grid)


def knn_query_grid(q, layout, k):
    """:func:`knn_query` (the same neighbours, order and distances, ties included) with the
    search pruned by a grid per grating (``layout`` from :func:`grid_layout`): a few cells of
    training inputs per grating instead of all M."""
    n_frames, n, _ = q.shape
    idx = np.empty((n_frames, n, k), dtype=np.int64)
    dist = np.empty((n_frames, n, k))
    _knn_query_grid(np.ascontiguousarray(q, dtype=float), *layout, int(k), idx, dist)
    return idx, dist


# ----------------------------------------------------------------- the contact GLRT
# cathsense.contact.detection.glrt_statistic, compiled: the same k nearest training profiles
# (first index on ties), the same ridge-regularised local affine model plus the tension
# direction, and the generalised likelihood ratio of one contact's hinge over every
# template; the template projections in closed form (the reference forms them explicitly).

def _glrt(q, d2, train, sw, hw, hnorm2, tension, k, ridge, out):  # pragma: no cover
    n_frames, n, _ = q.shape
    m_train = d2.shape[1]
    n_t = hw.shape[0]
    p = k  # k - 1 neighbour differences and the tension direction
    dk = np.empty(k)
    ik = np.empty(k, dtype=np.int64)
    ax = np.empty((n, p))
    ay = np.empty((n, p))
    bx = np.empty(n)
    by = np.empty(n)
    G = np.empty((p, p))
    rhs = np.empty((p, 2 * n_t + 1))
    for f in range(n_frames):
        filled = 0
        for m in range(m_train):  # the k nearest, increasing (first index on ties)
            if filled < k or d2[f, m] < dk[k - 1]:
                filled = _insert_nearest(dk, ik, filled, k, d2[f, m], m)
        i0 = ik[0]
        for g in range(n):
            bx[g] = (q[f, g, 0] - train[i0, g, 0]) / sw[g]
            by[g] = (q[f, g, 1] - train[i0, g, 1]) / sw[g]
            for j in range(k - 1):
                ax[g, j] = (train[ik[j + 1], g, 0] - train[i0, g, 0]) / sw[g]
                ay[g, j] = (train[ik[j + 1], g, 1] - train[i0, g, 1]) / sw[g]
            ax[g, k - 1] = tension[g, 0]
            ay[g, k - 1] = tension[g, 1]
        for a in range(p):
            for b in range(a, p):
                acc = 0.0
                for g in range(n):
                    acc += ax[g, a] * ax[g, b] + ay[g, a] * ay[g, b]
                G[a, b] = acc
                G[b, a] = acc
        tr = 0.0
        for a in range(k - 1):
            tr += G[a, a]
        reg = ridge * max(tr, 1e-300) / max(k - 1, 1)
        for a in range(k - 1):
            G[a, a] += reg
        # right-hand sides: A^T b and A^T B for every template and component
        for a in range(p):
            acc = 0.0
            for g in range(n):
                acc += ax[g, a] * bx[g] + ay[g, a] * by[g]
            rhs[a, 2 * n_t] = acc
            for t in range(n_t):
                cx = 0.0
                cy = 0.0
                for g in range(n):
                    cx += ax[g, a] * hw[t, g]
                    cy += ay[g, a] * hw[t, g]
                rhs[a, 2 * t] = cx
                rhs[a, 2 * t + 1] = cy
        Z = np.linalg.solve(G, rhs)
        # whitened residual r = b - A x; u = B^T r - Z^T R x (A^T r = R x, R the ridge)
        for g in range(n):
            rx = bx[g]
            ry = by[g]
            for a in range(p):
                rx -= ax[g, a] * Z[a, 2 * n_t]
                ry -= ay[g, a] * Z[a, 2 * n_t]
            bx[g] = rx
            by[g] = ry
        best = 0.0
        for t in range(n_t):
            u0 = 0.0
            u1 = 0.0
            for g in range(n):
                u0 += hw[t, g] * bx[g]
                u1 += hw[t, g] * by[g]
            g00 = hnorm2[t]
            g11 = hnorm2[t]
            g01 = 0.0
            for a in range(p):
                z0 = Z[a, 2 * t]
                z1 = Z[a, 2 * t + 1]
                y0 = rhs[a, 2 * t]
                y1 = rhs[a, 2 * t + 1]
                g00 -= y0 * z0
                g11 -= y1 * z1
                g01 -= y0 * z1
                if a < k - 1:
                    xr = reg * Z[a, 2 * n_t]
                    u0 -= z0 * xr
                    u1 -= z1 * xr
                    g00 -= reg * z0 * z0
                    g11 -= reg * z1 * z1
                    g01 -= reg * z0 * z1
            det = g00 * g11 - g01 * g01
            if not det > GLRT_MIN_DET * hnorm2[t] * hnorm2[t]:
                continue  # the template lies (almost) in the free-space model
            T = (g11 * u0 * u0 - 2.0 * g01 * u0 * u1 + g00 * u1 * u1) / det
            if T > best:
                best = T
        out[f] = np.sqrt(0.5 * best)
    return out


#: Templates with a projected Gram determinant below this fraction of |h|^4 are skipped
#: (absorbed by the local free-space model; their ratio would be rounding).
GLRT_MIN_DET = 1e-9

if njit is not None:
    _glrt = njit(cache=True, nogil=True)(_glrt)


def glrt_compiled(q, d2, train, sw, hw, hnorm2, tension, k, ridge):
    """:func:`cathsense.contact.detection.glrt_statistic` compiled (equal up to rounding).

    Parameters
    ----------
    q : ndarray, shape (F, N, 2), 1/mm; d2 : ndarray, shape (F, M)
        Query curvature and its squared distances to the training frames (inf = excluded).
    train : ndarray, shape (M, N, 2); sw : ndarray, shape (N,)
        Training curvature and the per-grating noise (whitening).
    hw : ndarray, shape (L, N); hnorm2 : ndarray, shape (L,)
        Whitened hinge templates and their squared norms.
    tension : ndarray, shape (N, 2)
        The whitened tension direction.
    k : int; ridge : float

    Returns
    -------
    ndarray, shape (F,)
    """
    out = np.empty(q.shape[0])
    return _glrt(np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(d2, dtype=float),
                 train, sw, hw, hnorm2, tension, int(k), float(ridge), out)

# plain names for the fused kernels of contact._frame_kernel
knn_grid_kernel = _knn_query_grid
knn_profiles_kernel = _knn_profiles
glrt_kernel = _glrt
