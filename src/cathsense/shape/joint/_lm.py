"""Compiled Levenberg-Marquardt loop of the joint estimator (``solver.fit`` calls it).

Marquardt's scaled damping with Nielsen's update, every trial point linearised by
``_kernel.linearise`` (cost, weights, information, gradient in one call), the rotation updated
on SO(3) (``R <- exp([w]) R``), the sensor offsets clipped to their bound. Converged when the
next Gauss-Newton step, or an accepted step, is below ``xtol`` in the metric of the
information (``dx^T I dx``: squared multiples of the posterior sigma), or an accepted step
lowers the cost by less than ``ftol`` relative.
"""

from __future__ import annotations

import numba
import numpy as np

from cathsense.shape.joint._kernel import linearise


@numba.njit(cache=True)
def _cholesky(a):
    """Lower Cholesky factor of a symmetric positive definite ``a``; ok False if it is not."""
    n = a.shape[0]
    low = np.zeros((n, n))
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= low[j, k] * low[j, k]
        if not d > 0.0:
            return low, False
        low[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = a[i, j]
            for k in range(j):
                v -= low[i, k] * low[j, k]
            low[i, j] = v / low[j, j]
    return low, True


@numba.njit(cache=True)
def _cholesky_solve(a, b):
    """Solve a x = b for symmetric positive definite a (n <= ~30); ok False if not SPD."""
    n = a.shape[0]
    low, ok = _cholesky(a)
    if not ok:
        return np.zeros(n), False
    y = np.empty(n)
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= low[i, k] * y[k]
        y[i] = v / low[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        v = y[i]
        for k in range(i + 1, n):
            v -= low[k, i] * x[k]
        x[i] = v / low[i, i]
    return x, True


@numba.njit(cache=True)
def _rotation(w):
    x, y, z = w[0], w[1], w[2]
    t = x * x + y * y + z * z
    if t < 1e-8:
        a = 1.0 - t / 6.0
        b = 0.5 - t / 24.0
    else:
        th = np.sqrt(t)
        a = np.sin(th) / th
        b = (1.0 - np.cos(th)) / t
    r = np.empty((3, 3))
    r[0, 0] = 1.0 - b * (y * y + z * z)
    r[0, 1] = b * x * y - a * z
    r[0, 2] = b * x * z + a * y
    r[1, 0] = b * x * y + a * z
    r[1, 1] = 1.0 - b * (x * x + z * z)
    r[1, 2] = b * y * z - a * x
    r[2, 0] = b * x * z - a * y
    r[2, 1] = b * y * z + a * x
    r[2, 2] = 1.0 - b * (x * x + y * y)
    return r


@numba.njit(cache=True)
def levenberg_marquardt(kf, h, psi_basis, corr_basis, node_idx, q0, rot0, trans0, y_pos, y_tan,
                        inv_sp, inv_st, prior, loss, c2, sensor_weight, bound, max_iter, ftol,
                        xtol, free):
    """Minimise the joint MAP cost from (q0, rot0, trans0).

    Arguments as :func:`cathsense.shape.joint._kernel.linearise`, plus the offset ``bound``
    (mm), ``max_iter``, the tolerances (module docstring) and ``free`` (bool, shape (Q + 6,)):
    parameters held at their start value where False.

    Returns
    -------
    q, rot, trans, cost, block, weight, info, n_iter, converged
    """
    q = q0.copy()
    rot = rot0.copy()
    trans = trans0.copy()
    nq = q.shape[0]
    m = y_pos.shape[0]
    nx = nq + 6
    cost, block, weight, info, grad = linearise(kf, h, psi_basis, corr_basis, node_idx, q, rot,
                                                trans, y_pos, y_tan, inv_sp, inv_st, prior,
                                                loss, c2, sensor_weight)
    lam = 1e-6
    nu = 2.0
    n_iter = 0
    converged = False
    a = np.empty((nx, nx))
    rhs = np.empty(nx)
    full = np.empty(nx)
    while n_iter < max_iter:
        gmax = 0.0
        for i in range(nx):
            if free[i]:
                gmax = max(gmax, abs(grad[i]))
        if gmax < 1e-12:
            converged = True
            break
        n_iter += 1
        dmax = 1.0
        for i in range(nx):
            dmax = max(dmax, info[i, i])
        for i in range(nx):
            for j in range(nx):
                a[i, j] = info[i, j] if free[i] and free[j] else 0.0
            a[i, i] = a[i, i] + lam * max(info[i, i], 1e-12 * dmax) if free[i] else 1.0
            rhs[i] = -grad[i] if free[i] else 0.0
        step, ok = _cholesky_solve(a, rhs)
        if not ok:
            lam *= nu
            nu *= 2.0
            continue
        if lam < 1e-3 and np.dot(step, info @ step) < xtol:
            converged = True  # the next (Gauss-Newton) step is below tolerance: done
            break
        q_new = q + step[:nq]
        for i in range(nq - m, nq):
            q_new[i] = min(max(q_new[i], -bound), bound)
        for i in range(nq):
            full[i] = q_new[i] - q[i]
        for i in range(6):
            full[nq + i] = step[nq + i]
        rot_new = _rotation(step[nq:nq + 3]) @ rot
        trans_new = trans + step[nq + 3:]
        c_new, b_new, w_new, info_new, grad_new = linearise(
            kf, h, psi_basis, corr_basis, node_idx, q_new, rot_new, trans_new, y_pos, y_tan,
            inv_sp, inv_st, prior, loss, c2, sensor_weight)
        if c_new < cost:
            ifull = info @ full
            predicted = -(np.dot(grad, full) + 0.5 * np.dot(full, ifull))
            ratio = (cost - c_new) / predicted if predicted > 0 else 0.0
            step_m2 = np.dot(full, ifull)
            tiny = cost - c_new <= ftol * max(cost, 1e-300)
            q, rot, trans = q_new, rot_new, trans_new
            cost, block, weight, info, grad = c_new, b_new, w_new, info_new, grad_new
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)
            nu = 2.0
            if step_m2 < xtol or tiny:
                converged = True
                break
        else:
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                converged = True  # no descent possible: a (numerically) stationary point
                break
    return q, rot, trans, cost, block, weight, info, n_iter, converged


@numba.njit(cache=True)
def savage_dickey(cov, mu, prior_var):
    """log of the Savage-Dickey density ratio of a parameter block nested at 0.

    ``log N(0; mu, cov) - log N(0; 0, diag(prior_var))`` (the posterior density of the block
    at 0 over its prior's); ``-inf`` when ``cov`` is not positive definite.
    """
    n = mu.shape[0]
    low, ok = _cholesky(cov)
    if not ok:
        return -np.inf
    y = np.empty(n)
    quad = 0.0
    logdet = 0.0
    for i in range(n):
        v = mu[i]
        for k in range(i):
            v -= low[i, k] * y[k]
        y[i] = v / low[i, i]
        quad += y[i] * y[i]
        logdet += 2.0 * np.log(low[i, i])
    prior = 0.0
    for i in range(n):
        prior += np.log(prior_var[i])
    return -0.5 * quad - 0.5 * logdet + 0.5 * prior


@numba.njit(cache=True)
def logdet_spd(a):
    """log det of a symmetric positive definite ``a`` (Cholesky); ok False if it is not."""
    low, ok = _cholesky(a)
    if not ok:
        return 0.0, False
    val = 0.0
    for i in range(a.shape[0]):
        val += 2.0 * np.log(low[i, i])
    return val, True


@numba.njit(cache=True)
def inverse_spd(a):
    """Inverse of a symmetric positive definite ``a`` (Cholesky); ok False if it is not."""
    n = a.shape[0]
    low, ok = _cholesky(a)
    inv = np.zeros((n, n))
    if not ok:
        return inv, False
    # L^-1 (lower), then a^-1 = L^-T L^-1
    li = np.zeros((n, n))
    for j in range(n):
        li[j, j] = 1.0 / low[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= low[i, k] * li[k, j]
            li[i, j] = v / low[i, i]
    for i in range(n):
        for j in range(i + 1):
            v = 0.0
            for k in range(i, n):
                v += li[k, i] * li[k, j]
            inv[i, j] = v
            inv[j, i] = v
    return inv, True


@numba.njit(cache=True)
def condition_on_zero(info, q, rot, drop, removed, held):
    """Gaussian conditioning of a fit on the parameters ``drop`` being 0 (``solver.condition``).

    ``x_R = x_R^ + I_RR^-1 I_RS x_S^`` for the kept parameters R (q, then the pose increment),
    the dropped ones S set to 0; ``removed`` parameters leave q and the information, ``held``
    ones stay with an identity row and column.

    Returns
    -------
    q : ndarray, shape (Q - len(removed),); rot : ndarray, shape (3, 3); dtrans : ndarray,
    shape (3,); info : ndarray, the reduced information; ok : bool (False: I_RR not SPD)
    """
    nx = info.shape[0]
    nq = q.shape[0]
    is_drop = np.zeros(nx, dtype=np.bool_)
    for i in drop:
        is_drop[i] = True
    keep = np.flatnonzero(~is_drop)
    nk = keep.shape[0]
    a = np.empty((nk, nk))
    b = np.zeros(nk)
    for i in range(nk):
        for j in range(nk):
            a[i, j] = info[keep[i], keep[j]]
        for d in drop:
            b[i] += info[keep[i], d] * q[d]
    step, ok = _cholesky_solve(a, b)
    x = np.zeros(nx)
    for i in range(nk):
        x[keep[i]] = step[i]
    for d in drop:
        x[d] = -q[d]
    q_full = q + x[:nq]
    for d in drop:
        q_full[d] = 0.0
    rot_new = _rotation(x[nq:nq + 3]) @ rot
    is_removed = np.zeros(nx, dtype=np.bool_)
    for i in removed:
        is_removed[i] = True
    out = np.flatnonzero(~is_removed)
    no = out.shape[0]
    info_red = np.empty((no, no))
    for i in range(no):
        for j in range(no):
            info_red[i, j] = info[out[i], out[j]]
    pos = np.searchsorted(out, held)
    for i in pos:
        for j in range(no):
            info_red[i, j] = 0.0
            info_red[j, i] = 0.0
    for i in pos:
        info_red[i, i] = 1.0
    q_out = q_full[~is_removed[:nq]]
    return q_out, rot_new, x[nq + 3:].copy(), info_red, ok


@numba.njit(cache=True)
def sigma_from_information(info, n_curv, nq, scale, rot, dpos_f, lever):
    """Per-point 1-sigma position uncertainty sqrt(trace(G S G^T)) from the fit's information.

    S = scale * the inverse of ``info`` restricted to the first ``n_curv`` shape parameters
    and the pose (the parameters the points depend on); G = [R D_i, -[l_i]_x, I] the point's
    derivative (``_kernel.point_sigma``, which takes a square root of S instead). Evaluated in
    the fiber frame, where G' = [D_i, -[p_i]_x, I] (p_i = R^T l_i) and the pose blocks of S
    are rotated once per frame, in closed form per point::

        tr(G' S' G'^T) = sum_cc' C_cc' d_c.d_c' + 2 sum_c (X_c.(p x d_c) + Y_c.d_c)
                         + |p|^2 tr W - p^T W p + 2 p.(Z_21 - Z_12, Z_02 - Z_20, Z_10 - Z_01)
                         + tr U

    with d_c the columns of D_i and C, X, Y, W, Z, U the blocks (curvature, rotation,
    translation) of S'. ok False (and no sigma) when ``info`` is not numerically positive
    definite (``solver.point_sigma_mm`` then takes the pseudo-inverse path).

    Parameters
    ----------
    info : ndarray, shape (nq + 6, nq + 6)
    n_curv, nq : int
    scale : float
    rot : ndarray, shape (3, 3)
    dpos_f : ndarray, shape (n, 3, n_curv)
    lever : ndarray, shape (n, 3), mm
        Points in {em} minus the translation.
    """
    cov, ok = inverse_spd(info)
    n = dpos_f.shape[0]
    if not ok:
        return np.zeros(0), False
    nc = n_curv
    cc = np.empty((nc, nc))
    cx = np.zeros((nc, 3))
    cy = np.zeros((nc, 3))
    for i in range(nc):
        for j in range(nc):
            cc[i, j] = cov[i, j] * scale
        # X = S_cw R, Y = S_ct R
        for b in range(3):
            vx = 0.0
            vy = 0.0
            for a in range(3):
                vx += cov[i, nq + a] * rot[a, b]
                vy += cov[i, nq + 3 + a] * rot[a, b]
            cx[i, b] = vx * scale
            cy[i, b] = vy * scale
    # W = R^T S_ww R, Z = R^T S_wt R; tr U = tr S_tt
    ww = np.zeros((3, 3))
    zz = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            vw = 0.0
            vz = 0.0
            for u in range(3):
                for v in range(3):
                    vw += rot[u, a] * cov[nq + u, nq + v] * rot[v, b]
                    vz += rot[u, a] * cov[nq + u, nq + 3 + v] * rot[v, b]
            ww[a, b] = vw * scale
            zz[a, b] = vz * scale
    ww = 0.5 * (ww + ww.T)
    tr_w = ww[0, 0] + ww[1, 1] + ww[2, 2]
    tr_u = (cov[nq + 3, nq + 3] + cov[nq + 4, nq + 4] + cov[nq + 5, nq + 5]) * scale
    z0 = zz[2, 1] - zz[1, 2]
    z1 = zz[0, 2] - zz[2, 0]
    z2 = zz[1, 0] - zz[0, 1]
    out = np.empty(n)
    for i in range(n):
        # p = R^T l (the point in the fiber frame)
        p0 = rot[0, 0] * lever[i, 0] + rot[1, 0] * lever[i, 1] + rot[2, 0] * lever[i, 2]
        p1 = rot[0, 1] * lever[i, 0] + rot[1, 1] * lever[i, 1] + rot[2, 1] * lever[i, 2]
        p2 = rot[0, 2] * lever[i, 0] + rot[1, 2] * lever[i, 1] + rot[2, 2] * lever[i, 2]
        wp0 = ww[0, 0] * p0 + ww[0, 1] * p1 + ww[0, 2] * p2
        wp1 = ww[1, 0] * p0 + ww[1, 1] * p1 + ww[1, 2] * p2
        wp2 = ww[2, 0] * p0 + ww[2, 1] * p1 + ww[2, 2] * p2
        var = ((p0 * p0 + p1 * p1 + p2 * p2) * tr_w - (p0 * wp0 + p1 * wp1 + p2 * wp2)
               + 2.0 * (p0 * z0 + p1 * z1 + p2 * z2) + tr_u)
        for c in range(nc):
            d0 = dpos_f[i, 0, c]
            d1 = dpos_f[i, 1, c]
            d2 = dpos_f[i, 2, c]
            # C: the diagonal once, the pairs twice
            t = cc[c, c] * (d0 * d0 + d1 * d1 + d2 * d2)
            for c2 in range(c):
                t += (cc[c, c2] + cc[c2, c]) * (d0 * dpos_f[i, 0, c2] + d1 * dpos_f[i, 1, c2]
                                                + d2 * dpos_f[i, 2, c2])
            # p x d_c
            x0 = p1 * d2 - p2 * d1
            x1 = p2 * d0 - p0 * d2
            x2 = p0 * d1 - p1 * d0
            t += 2.0 * (cx[c, 0] * x0 + cx[c, 1] * x1 + cx[c, 2] * x2
                        + cy[c, 0] * d0 + cy[c, 1] * d1 + cy[c, 2] * d2)
            var += t
        out[i] = np.sqrt(max(var, 0.0))
    return out, True


@numba.njit(cache=True)
def savage_dickey_at(cov, mu, idx, prior_var):
    """:func:`savage_dickey` of the block ``idx`` (int array) of a full covariance ``cov`` and
    mean ``mu``."""
    n = idx.shape[0]
    sub = np.empty((n, n))
    m = np.empty(n)
    for i in range(n):
        m[i] = mu[idx[i]]
        for j in range(n):
            sub[i, j] = cov[idx[i], idx[j]]
    return savage_dickey(sub, m, prior_var)
