"""Compiled (numba) kernel of the joint estimator: the fiber's shape at chosen nodes and its
analytic Jacobian with respect to the curvature model's parameters.

The curvature model, at every integration node ``i`` (``model.py``)::

    psi_i = B_i . theta                                    twist (material-frame roll), rad
    k_i   = (1 + gain) R(psi_i) kf_i + (C_i . cx, C_i . cy)   true curvature, 1/mm

with ``kf`` the fiber's measured curvature vector (both components), ``R(psi)`` the rotation of
the cross-section by ``psi`` (docs/conventions.md: the fiber sees the true vector rotated by
``-psi``), ``B`` the twist basis and ``C`` the basis of the optional curvature correction.

The shape is integrated as in :mod:`cathsense.curves.integration` (seed paper eq. 5, exponential
map with the mid-step curvature): ``a_i = h_i (-kbar_y, kbar_x, 0)``, ``R_{i+1} = R_i exp([a_i])``,
``p_{i+1} = p_i + R_i h_i V(a_i) e_z``.

Jacobian (no per-parameter propagation of 3x3 matrices): a change ``da_i`` of one step's
rotation vector turns everything after the step rigidly, by the world rotation vector
``phi_i = R_{i+1} J_r(a_i) da_i`` about the point ``p_{i+1}``, and moves the step's own end by
``R_i dd_i/da da_i``. For a node ``J`` after step ``i``::

    dp_J = R_i (dd_i/da) da_i + phi_i x (p_J - p_{i+1}),     dR_J = [phi_i]_x R_J

so three running sums per parameter over the steps (``sum phi``, ``sum phi x p_{i+1}``,
``sum R_i dd/da da``) give the derivatives at every node in one pass (about 25 flops per step
and parameter). ``J_r`` is the right Jacobian of SO(3). The NumPy reference
(``_reference.py``) propagates dR and dp step by step instead; the tests compare the two and
both with finite differences.

Sensor mounting offsets ``d_j`` move a sensor along the fiber from its node ``J``; the pose
there is the second-order expansion ``p = p_J + d t_J + d^2/2 w``,
``t = t_J (1 - d^2 kappa^2 / 2) + d w`` with ``w = R_J (k_x, k_y, 0)`` (error ~ d^3 kappa^2 / 6,
0.002 mm for d = 3 mm at a 50 mm bend radius).
"""

from __future__ import annotations

import numba
import numpy as np

from cathsense._compile_notice import announce_compilation

announce_compilation()  # a one-line notice before the first (uncached) compilation

#: Below this squared rotation angle per step (rad^2) the Taylor series are used.
SERIES_T = 2.5e-3


@numba.njit(cache=True)
def step_functions(t):
    """sinc, cosc, tsin of theta = sqrt(t) and the derivatives of sinc and cosc in t.

    sinc = sin(th)/th, cosc = (1 - cos th)/th^2, tsin = (th - sin th)/th^3.
    """
    if t < SERIES_T:
        t2 = t * t
        sinc = 1.0 - t / 6.0 + t2 / 120.0 - t2 * t / 5040.0 + t2 * t2 / 362880.0
        cosc = 0.5 - t / 24.0 + t2 / 720.0 - t2 * t / 40320.0 + t2 * t2 / 3628800.0
        tsin = 1.0 / 6.0 - t / 120.0 + t2 / 5040.0 - t2 * t / 362880.0 + t2 * t2 / 39916800.0
        dsinc = -1.0 / 6.0 + t / 60.0 - t2 / 1680.0 + t2 * t / 90720.0
        dcosc = -1.0 / 24.0 + t / 360.0 - t2 / 13440.0 + t2 * t / 907200.0
    else:
        th = np.sqrt(t)
        s = np.sin(th)
        c = np.cos(th)
        sinc = s / th
        cosc = (1.0 - c) / t
        tsin = (th - s) / (t * th)
        dsinc = (c - sinc) / (2.0 * t)
        dcosc = (sinc - 2.0 * cosc) / (2.0 * t)
    return sinc, cosc, tsin, dsinc, dcosc


@numba.njit(cache=True)
def _step(hi, kx0, ky0, kx1, ky1):
    """One integration step of length hi between nodes of curvature (kx0, ky0), (kx1, ky1):
    a = hi (-kbar_y, kbar_x, 0), its step functions, the Rodrigues exp([a]) (e10 = e01,
    e20 = -e02, e21 = -e12) and the displacement hi V(a) e_z in the body frame at the step's
    start (d0, d1, d2); the one step of sensor_model and curve_points."""
    ax = -hi * 0.5 * (ky0 + ky1)
    ay = hi * 0.5 * (kx0 + kx1)
    t = ax * ax + ay * ay
    sinc, cosc, tsin, dsinc, dcosc = step_functions(t)
    e00 = 1.0 - cosc * ay * ay
    e01 = cosc * ax * ay
    e02 = sinc * ay
    e11 = 1.0 - cosc * ax * ax
    e12 = -sinc * ax
    e22 = 1.0 - cosc * t
    d0 = hi * cosc * ay
    d1 = -hi * cosc * ax
    d2 = hi * sinc
    return ax, ay, cosc, tsin, dsinc, dcosc, e00, e01, e02, e11, e12, e22, d0, d1, d2


@numba.njit(cache=True)
def _step_derivatives(hi, ax, ay, cosc, tsin, dsinc, dcosc):
    """The body-frame derivatives of the step's displacement in (ax, ay) (dd..) and the first
    two columns of the right Jacobian J_r(a) = I - cosc [a] + tsin [a]^2 (j..)."""
    dd00 = hi * dcosc * 2.0 * ax * ay
    dd10 = -hi * (cosc + dcosc * 2.0 * ax * ax)
    dd20 = hi * dsinc * 2.0 * ax
    dd01 = hi * (cosc + dcosc * 2.0 * ay * ay)
    dd11 = -hi * dcosc * 2.0 * ax * ay
    dd21 = hi * dsinc * 2.0 * ay
    j00 = 1.0 - tsin * ay * ay
    j10 = tsin * ax * ay
    j20 = cosc * ay
    j01 = tsin * ax * ay
    j11 = 1.0 - tsin * ax * ax
    j21 = -cosc * ax
    return dd00, dd10, dd20, dd01, dd11, dd21, j00, j10, j20, j01, j11, j21


@numba.njit(cache=True)
def node_curvature(kf, psi_basis, corr_basis, theta, gain, corr, want_jac):
    """True curvature at the nodes and its derivative in (theta, gain, corr).

    Parameters
    ----------
    kf : ndarray, shape (n, 2), 1/mm, fiber frame
    psi_basis : ndarray, shape (n, P)
    corr_basis : ndarray, shape (n, C)
    theta : ndarray, shape (P,), rad; gain : float; corr : ndarray, shape (2 C,), 1/mm
    want_jac : bool

    Returns
    -------
    k : ndarray, shape (n, 2), 1/mm
    dk : ndarray, shape (n, 2, P + 1 + 2 C) (or (n, 2, 0) without ``want_jac``)
    psi : ndarray, shape (n,), rad
    """
    n = kf.shape[0]
    npsi = psi_basis.shape[1]
    nc = corr_basis.shape[1]
    nq = npsi + 1 + 2 * nc
    k = np.empty((n, 2))
    psi = np.empty(n)
    dk = np.zeros((n, 2, nq if want_jac else 0))
    g1 = 1.0 + gain
    for i in range(n):
        ps = 0.0
        for p in range(npsi):
            ps += psi_basis[i, p] * theta[p]
        psi[i] = ps
        c = np.cos(ps)
        s = np.sin(ps)
        rx = c * kf[i, 0] - s * kf[i, 1]
        ry = s * kf[i, 0] + c * kf[i, 1]
        cx = 0.0
        cy = 0.0
        for p in range(nc):
            cx += corr_basis[i, p] * corr[p]
            cy += corr_basis[i, p] * corr[nc + p]
        k[i, 0] = g1 * rx + cx
        k[i, 1] = g1 * ry + cy
        if want_jac:
            # d R(psi) kf / d psi = R(psi + pi/2) kf = (-ry, rx)
            for p in range(npsi):
                dk[i, 0, p] = -g1 * ry * psi_basis[i, p]
                dk[i, 1, p] = g1 * rx * psi_basis[i, p]
            dk[i, 0, npsi] = rx
            dk[i, 1, npsi] = ry
            for p in range(nc):
                dk[i, 0, npsi + 1 + p] = corr_basis[i, p]
                dk[i, 1, npsi + 1 + nc + p] = corr_basis[i, p]
    return k, dk, psi


@numba.njit(cache=True)
def shape_at_nodes(h, k, dk, node_idx, offsets, want_jac):
    """Integrate the curvature and return the poses (and derivatives) at chosen nodes.

    Parameters
    ----------
    h : ndarray, shape (n - 1,), mm
        Steps between the integration nodes.
    k : ndarray, shape (n, 2), 1/mm
        True curvature at the nodes.
    dk : ndarray, shape (n, 2, Qc)
        Its derivatives in the Qc curvature parameters (ignored without ``want_jac``).
    node_idx : ndarray of int, shape (m,)
        Nodes to report, non-decreasing.
    offsets : ndarray, shape (m,) or (0,), mm
        Arc-length offsets of the reported poses from their nodes (sensor mounting offsets);
        empty: none, and no offset columns in the Jacobian.
    want_jac : bool

    Returns
    -------
    pos : ndarray, shape (m, 3), mm, fiber frame {f}
    tan : ndarray, shape (m, 3), fiber frame {f}
    dpos, dtan : ndarray, shape (m, 3, Qc + m_off)
        Derivatives in the curvature parameters, then in each offset (``m_off`` = m or 0).
    rot : ndarray, shape (m, 3, 3)
        Material frames at the nodes (before the offsets).
    """
    n = k.shape[0]
    m = node_idx.shape[0]
    nqc = dk.shape[2] if want_jac else 0
    use_off = offsets.shape[0] > 0
    m_off = m if use_off else 0
    nq = nqc + m_off if want_jac else 0
    pos = np.empty((m, 3))
    tan = np.empty((m, 3))
    rot_out = np.empty((m, 3, 3))
    dpos = np.zeros((m, 3, nq))
    dtan = np.zeros((m, 3, nq))
    r = np.eye(3)  # R at the reported nodes (the loop keeps R_i in r00 .. r22)
    p = np.zeros(3)
    sa = np.zeros((3, nqc))  # sum phi
    sb = np.zeros((3, nqc))  # sum phi x p_{i+1}
    sd = np.zeros((3, nqc))  # sum R_i dd/da da
    r00, r01, r02 = 1.0, 0.0, 0.0
    r10, r11, r12 = 0.0, 1.0, 0.0
    r20, r21, r22 = 0.0, 0.0, 1.0
    tj = np.empty(3)
    w = np.empty(3)
    p0 = p1 = p2 = 0.0
    nxt = 0
    for i in range(n):
        # report node i (all the steps before it are in the sums)
        while nxt < m and node_idx[nxt] == i:
            p[0] = p0
            p[1] = p1
            p[2] = p2
            r[0, 0], r[0, 1], r[0, 2] = r00, r01, r02
            r[1, 0], r[1, 1], r[1, 2] = r10, r11, r12
            r[2, 0], r[2, 1], r[2, 2] = r20, r21, r22
            _report(nxt, r, p, k[i, 0], k[i, 1], dk, i, sa, sb, sd, offsets, use_off,
                    want_jac, nqc, pos, tan, dpos, dtan, rot_out, tj, w)
            nxt += 1
        if i == n - 1 or nxt >= m:
            break
        # one step, scalar form (as curve_points): a = h (-kbar_y, kbar_x, 0)
        hi = h[i]
        (ax, ay, cosc, tsin, dsinc, dcosc, e00, e01, e02, e11, e12, e22, d0, d1,
         d2) = _step(hi, k[i, 0], k[i, 1], k[i + 1, 0], k[i + 1, 1])
        p0 += r00 * d0 + r01 * d1 + r02 * d2
        p1 += r10 * d0 + r11 * d1 + r12 * d2
        p2 += r20 * d0 + r21 * d1 + r22 * d2
        n00 = r00 * e00 + r01 * e01 - r02 * e02
        n01 = r00 * e01 + r01 * e11 - r02 * e12
        n02 = r00 * e02 + r01 * e12 + r02 * e22
        n10 = r10 * e00 + r11 * e01 - r12 * e02
        n11 = r10 * e01 + r11 * e11 - r12 * e12
        n12 = r10 * e02 + r11 * e12 + r12 * e22
        n20 = r20 * e00 + r21 * e01 - r22 * e02
        n21 = r20 * e01 + r21 * e11 - r22 * e12
        n22 = r20 * e02 + r21 * e12 + r22 * e22
        if want_jac:
            (dd00, dd10, dd20, dd01, dd11, dd21, j00, j10, j20, j01, j11,
             j21) = _step_derivatives(hi, ax, ay, cosc, tsin, dsinc, dcosc)
            # world-frame phi = R_{i+1} J_r da and R_i dd/da da, as matrices of da
            f00 = n00 * j00 + n01 * j10 + n02 * j20
            f01 = n00 * j01 + n01 * j11 + n02 * j21
            f10 = n10 * j00 + n11 * j10 + n12 * j20
            f11 = n10 * j01 + n11 * j11 + n12 * j21
            f20 = n20 * j00 + n21 * j10 + n22 * j20
            f21 = n20 * j01 + n21 * j11 + n22 * j21
            g00 = r00 * dd00 + r01 * dd10 + r02 * dd20
            g01 = r00 * dd01 + r01 * dd11 + r02 * dd21
            g10 = r10 * dd00 + r11 * dd10 + r12 * dd20
            g11 = r10 * dd01 + r11 * dd11 + r12 * dd21
            g20 = r20 * dd00 + r21 * dd10 + r22 * dd20
            g21 = r20 * dd01 + r21 * dd11 + r22 * dd21
            for q in range(nqc):
                # da = h (-dkbar_y, dkbar_x); p0..p2 hold p_{i+1}
                dax = -0.5 * hi * (dk[i, 1, q] + dk[i + 1, 1, q])
                day = 0.5 * hi * (dk[i, 0, q] + dk[i + 1, 0, q])
                f0 = f00 * dax + f01 * day
                f1 = f10 * dax + f11 * day
                f2 = f20 * dax + f21 * day
                sa[0, q] += f0
                sa[1, q] += f1
                sa[2, q] += f2
                sb[0, q] += f1 * p2 - f2 * p1
                sb[1, q] += f2 * p0 - f0 * p2
                sb[2, q] += f0 * p1 - f1 * p0
                sd[0, q] += g00 * dax + g01 * day
                sd[1, q] += g10 * dax + g11 * day
                sd[2, q] += g20 * dax + g21 * day
        r00, r01, r02 = n00, n01, n02
        r10, r11, r12 = n10, n11, n12
        r20, r21, r22 = n20, n21, n22
    return pos, tan, dpos, dtan, rot_out


@numba.njit(cache=True)
def _report(j, r, p, kx, ky, dk, i, sa, sb, sd, offsets, use_off, want_jac, nqc, pos, tan,
            dpos, dtan, rot_out, tj, w):
    """Pose (and derivatives) of reported node j at integration node i (see shape_at_nodes)."""
    for a in range(3):
        for b in range(3):
            rot_out[j, a, b] = r[a, b]
    d = offsets[j] if use_off else 0.0
    kap2 = kx * kx + ky * ky
    for a in range(3):
        tj[a] = r[a, 2]
        w[a] = r[a, 0] * kx + r[a, 1] * ky
    ft = 1.0 - 0.5 * d * d * kap2
    for a in range(3):
        pos[j, a] = p[a] + d * tj[a] + 0.5 * d * d * w[a]
        tan[j, a] = tj[a] * ft + d * w[a]
    if not want_jac:
        return
    for q in range(nqc):
        f0, f1, f2 = sa[0, q], sa[1, q], sa[2, q]
        # dp_J = sum R dd da + (sum phi) x p_J - sum phi x p
        dp0 = sd[0, q] + f1 * p[2] - f2 * p[1] - sb[0, q]
        dp1 = sd[1, q] + f2 * p[0] - f0 * p[2] - sb[1, q]
        dp2 = sd[2, q] + f0 * p[1] - f1 * p[0] - sb[2, q]
        # dt_J = phi x t_J
        dt0 = f1 * tj[2] - f2 * tj[1]
        dt1 = f2 * tj[0] - f0 * tj[2]
        dt2 = f0 * tj[1] - f1 * tj[0]
        if d == 0.0:
            dpos[j, 0, q] = dp0
            dpos[j, 1, q] = dp1
            dpos[j, 2, q] = dp2
            dtan[j, 0, q] = dt0
            dtan[j, 1, q] = dt1
            dtan[j, 2, q] = dt2
            continue
        dkx = dk[i, 0, q]
        dky = dk[i, 1, q]
        # dw = phi x w + R (dkx, dky, 0)
        dw0 = f1 * w[2] - f2 * w[1] + r[0, 0] * dkx + r[0, 1] * dky
        dw1 = f2 * w[0] - f0 * w[2] + r[1, 0] * dkx + r[1, 1] * dky
        dw2 = f0 * w[1] - f1 * w[0] + r[2, 0] * dkx + r[2, 1] * dky
        dkap2 = 2.0 * (kx * dkx + ky * dky)
        hd2 = 0.5 * d * d
        dpos[j, 0, q] = dp0 + d * dt0 + hd2 * dw0
        dpos[j, 1, q] = dp1 + d * dt1 + hd2 * dw1
        dpos[j, 2, q] = dp2 + d * dt2 + hd2 * dw2
        dtan[j, 0, q] = dt0 * ft - tj[0] * hd2 * dkap2 + d * dw0
        dtan[j, 1, q] = dt1 * ft - tj[1] * hd2 * dkap2 + d * dw1
        dtan[j, 2, q] = dt2 * ft - tj[2] * hd2 * dkap2 + d * dw2
    if use_off:
        for a in range(3):
            dpos[j, a, nqc + j] = tj[a] + d * w[a]
            dtan[j, a, nqc + j] = -tj[a] * d * kap2 + w[a]


@numba.njit(cache=True)
def sensor_model(kf, h, psi_basis, corr_basis, node_idx, theta, gain, corr, offsets,
                 want_jac):
    """Sensor poses in the fiber frame and their Jacobian in the shape parameters.

    Parameter order of the Jacobian columns: theta (P), gain, corr (2 C), offsets (m or 0).
    See :func:`node_curvature` and :func:`shape_at_nodes` for the arguments.

    Returns
    -------
    pos, tan : ndarray, shape (m, 3); dpos, dtan : ndarray, shape (m, 3, Q); psi : (n,) rad
    """
    k, dk, psi = node_curvature(kf, psi_basis, corr_basis, theta, gain, corr, want_jac)
    pos, tan, dpos, dtan, _ = shape_at_nodes(h, k, dk, node_idx, offsets, want_jac)
    return pos, tan, dpos, dtan, psi


@numba.njit(cache=True)
def em_residuals(pos_f, tan_f, dpos_f, dtan_f, rot, trans, y_pos, y_tan, inv_sp, inv_st,
                 want_jac):
    """Normalised EM residuals and their Jacobian in (shape parameters, pose increment).

    The pose is ``x_em = exp([w]) rot x_f + trans + dT`` linearised at ``w = dT = 0``.

    Returns
    -------
    r : ndarray, shape (6 m,)
        Per sensor ``(rot p + trans - y) / sigma_p`` (3) then ``(rot t - u) / sigma_t`` (3).
    jac : ndarray, shape (6 m, Q + 6)
        Columns: shape parameters (Q), rotation vector w (3, rad), translation (3, mm).
    """
    m = pos_f.shape[0]
    nq = dpos_f.shape[2]
    r = np.empty(6 * m)
    jac = np.zeros((6 * m, nq + 6 if want_jac else 0))
    wp = np.empty(3)
    wt = np.empty(3)
    for j in range(m):
        for a in range(3):
            wp[a] = rot[a, 0] * pos_f[j, 0] + rot[a, 1] * pos_f[j, 1] + rot[a, 2] * pos_f[j, 2]
            wt[a] = rot[a, 0] * tan_f[j, 0] + rot[a, 1] * tan_f[j, 1] + rot[a, 2] * tan_f[j, 2]
            r[6 * j + a] = (wp[a] + trans[a] - y_pos[j, a]) * inv_sp
            r[6 * j + 3 + a] = (wt[a] - y_tan[j, a]) * inv_st
        if not want_jac:
            continue
        for a in range(3):
            for q in range(nq):
                jac[6 * j + a, q] = (rot[a, 0] * dpos_f[j, 0, q] + rot[a, 1] * dpos_f[j, 1, q]
                                     + rot[a, 2] * dpos_f[j, 2, q]) * inv_sp
                jac[6 * j + 3 + a, q] = (rot[a, 0] * dtan_f[j, 0, q]
                                         + rot[a, 1] * dtan_f[j, 1, q]
                                         + rot[a, 2] * dtan_f[j, 2, q]) * inv_st
        # d (exp([w]) v) / dw = -[v]_x
        for rows, v, s in ((6 * j, wp, inv_sp), (6 * j + 3, wt, inv_st)):
            jac[rows + 0, nq + 1] = v[2] * s
            jac[rows + 0, nq + 2] = -v[1] * s
            jac[rows + 1, nq + 0] = -v[2] * s
            jac[rows + 1, nq + 2] = v[0] * s
            jac[rows + 2, nq + 0] = v[1] * s
            jac[rows + 2, nq + 1] = -v[0] * s
        for a in range(3):
            jac[6 * j + a, nq + 3 + a] = inv_sp
    return r, jac


#: Robust loss codes of :func:`linearise` (``solver.ROBUST_LOSSES`` order).
LOSS_CAUCHY, LOSS_HUBER, LOSS_NONE = 0, 1, 2


@numba.njit(cache=True)
def _robust(b, loss, c2, sj):
    """sj rho(b) and sj rho'(b) of one sensor's block b (Cauchy, Huber or plain squares)."""
    if loss == LOSS_CAUCHY:
        return sj * c2 * np.log1p(b / c2), sj / (1.0 + b / c2)
    if loss == LOSS_HUBER:
        root = np.sqrt(b)
        k = np.sqrt(c2)
        if root <= k:
            return sj * b, sj
        return sj * (2.0 * k * root - c2), sj * k / root
    return sj * b, sj


@numba.njit(cache=True)
def _em_blocks(kf, h, psi_basis, corr_basis, node_idx, q, rot, trans, y_pos, y_tan, inv_sp,
               inv_st, with_jacobian):
    """The whitened EM residuals at (q, rot, trans), their Jacobian (when asked) and each
    sensor's block b_j (the sum of its squared residuals)."""
    npsi = psi_basis.shape[1]
    nc = corr_basis.shape[1]
    theta = q[:npsi].copy()
    corr = q[npsi + 1:npsi + 1 + 2 * nc].copy()
    off = q[npsi + 1 + 2 * nc:].copy()
    pos, tan, dpos, dtan, _ = sensor_model(kf, h, psi_basis, corr_basis, node_idx, theta,
                                           q[npsi], corr, off, with_jacobian)
    r, jac = em_residuals(pos, tan, dpos, dtan, rot, trans, y_pos, y_tan, inv_sp, inv_st,
                          with_jacobian)
    m = y_pos.shape[0]
    block = np.empty(m)
    for j in range(m):
        b = 0.0
        for a in range(6):
            b += r[6 * j + a] * r[6 * j + a]
        block[j] = b
    return r, jac, block


@numba.njit(cache=True)
def linearise(kf, h, psi_basis, corr_basis, node_idx, q, rot, trans, y_pos, y_tan, inv_sp,
              inv_st, prior, loss, c2, sensor_weight):
    """Robust MAP cost of one fit and its Gauss-Newton linearisation at (q, rot, trans).

    Parameters
    ----------
    kf, h, psi_basis, corr_basis, node_idx
        As in :func:`sensor_model`.
    q : ndarray, shape (Q,)
        Shape parameters: theta (P), gain, correction (2 C), offsets (m).
    rot : ndarray, shape (3, 3); trans : ndarray, shape (3,), mm
        Pose {f} -> {em}.
    y_pos, y_tan : ndarray, shape (m, 3)
        Measured EM positions (mm) and unit tangents, {em}.
    inv_sp, inv_st : float
        1 / sigma of the positions (1/mm) and tangents (1/rad).
    prior : ndarray, shape (n_prior, Q)
        Prior residual matrix (residual ``prior @ q``).
    loss : int
        :data:`LOSS_CAUCHY`, :data:`LOSS_HUBER` or :data:`LOSS_NONE`.
    c2 : float
        Scale of the robust loss in units of the per-sensor block b_j.
    sensor_weight : ndarray, shape (m,)
        1 for a sensor in the fit, 0 for one left out (its b_j is still reported).

    Returns
    -------
    cost : float
        1/2 (sum_j s_j rho(b_j) + |prior q|^2), s_j the sensor weights.
    block : ndarray, shape (m,)
        b_j (normalised squared residual of sensor j).
    weight : ndarray, shape (m,)
        rho'(b_j).
    info : ndarray, shape (Q + 6, Q + 6)
        J^T W J + prior^T prior (columns: q, rotation increment, translation increment).
    grad : ndarray, shape (Q + 6,)
        Gradient of the cost.
    """
    nq = q.shape[0]
    r, jac, block = _em_blocks(kf, h, psi_basis, corr_basis, node_idx, q, rot, trans, y_pos,
                               y_tan, inv_sp, inv_st, True)
    m = y_pos.shape[0]
    weight = np.empty(m)
    rho_sum = 0.0
    for j in range(m):
        rho, weight[j] = _robust(block[j], loss, c2, sensor_weight[j])
        rho_sum += rho
        sw = np.sqrt(weight[j])
        for a in range(6):
            r[6 * j + a] *= sw
            for c in range(nq + 6):
                jac[6 * j + a, c] *= sw
    pr = prior @ q
    cost = 0.5 * (rho_sum + np.dot(pr, pr))
    info = jac.T @ jac
    grad = jac.T @ r
    info[:nq, :nq] += prior.T @ prior
    grad[:nq] += prior.T @ pr
    return cost, block, weight, info, grad


@numba.njit(cache=True)
def map_cost(kf, h, psi_basis, corr_basis, node_idx, q, rot, trans, y_pos, y_tan, inv_sp, inv_st,
             prior, loss, c2):
    """Robust MAP cost ``1/2 (sum_j rho(b_j) + |prior q|^2)`` (every sensor counted) and the
    blocks b_j at (q, rot, trans), without the Jacobian (``solver.Problem.cost``). Arguments as
    :func:`linearise`."""
    _, _, block = _em_blocks(kf, h, psi_basis, corr_basis, node_idx, q, rot, trans, y_pos, y_tan,
                             inv_sp, inv_st, False)
    rho_sum = 0.0
    for j in range(y_pos.shape[0]):
        rho_sum += _robust(block[j], loss, c2, 1.0)[0]
    pr = prior @ q
    return 0.5 * (rho_sum + np.dot(pr, pr)), block


@numba.njit(cache=True)
def point_sigma(rot, dpos_f, lever, chol, nq):
    """1-sigma position uncertainty of each point, sqrt(trace(G S G^T)) with S = chol chol^T.

    Parameters
    ----------
    rot : ndarray, shape (3, 3)
        Rotation {f} -> {em}.
    dpos_f : ndarray, shape (n, 3, Qc)
        Derivatives of the fiber-frame points in the first Qc shape parameters.
    lever : ndarray, shape (n, 3), mm
        Points minus the translation ({em}, the arm of the rotation increment).
    chol : ndarray, shape (nq + 6, nq + 6)
        Cholesky factor of the parameter covariance (q, rotation, translation).
    nq : int
        Number of shape parameters.

    Returns
    -------
    ndarray, shape (n,), mm
    """
    n = dpos_f.shape[0]
    nqc = dpos_f.shape[2]
    nx = nq + 6
    out = np.empty(n)
    g = np.zeros((3, nx))
    for i in range(n):
        for a in range(3):
            for c in range(nqc):
                g[a, c] = (rot[a, 0] * dpos_f[i, 0, c] + rot[a, 1] * dpos_f[i, 1, c]
                           + rot[a, 2] * dpos_f[i, 2, c])
        x0, x1, x2 = lever[i, 0], lever[i, 1], lever[i, 2]
        g[0, nq + 1] = x2
        g[0, nq + 2] = -x1
        g[1, nq + 0] = -x2
        g[1, nq + 2] = x0
        g[2, nq + 0] = x1
        g[2, nq + 1] = -x0
        g[0, nq + 3] = 1.0
        g[1, nq + 4] = 1.0
        g[2, nq + 5] = 1.0
        # (G L)[a, c] for the three rows at once (independent sums; chol lower triangular)
        v0 = 0.0
        v1 = 0.0
        v2 = 0.0
        for c in range(nx):
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            for e in range(c, nx):
                lc = chol[e, c]
                acc0 += g[0, e] * lc
                acc1 += g[1, e] * lc
                acc2 += g[2, e] * lc
            v0 += acc0 * acc0
            v1 += acc1 * acc1
            v2 += acc2 * acc2
        out[i] = np.sqrt(v0 + v1 + v2)
    return out


@numba.njit(cache=True)
def curve_points(h, k, dk, want_jac):
    """Points of the integrated shape at every node and their derivatives (no offsets).

    Parameters
    ----------
    h : ndarray, shape (n - 1,), mm
    k : ndarray, shape (n, 2), 1/mm
        True curvature at the nodes.
    dk : ndarray, shape (n, 2, Qc)
        Its derivatives (ignored without ``want_jac``).
    want_jac : bool

    Returns
    -------
    pos : ndarray, shape (n, 3), mm, fiber frame {f}
    dpos : ndarray, shape (n, 3, Qc) (or (n, 3, 0))
    """
    n = k.shape[0]
    nqc = dk.shape[2] if want_jac else 0
    pos = np.empty((n, 3))
    dpos = np.zeros((n, 3, nqc))
    r = np.eye(3)
    rn = np.empty((3, 3))
    sa = np.zeros((3, nqc))
    sb = np.zeros((3, nqc))
    sd = np.zeros((3, nqc))
    p0 = p1 = p2 = 0.0
    pos[0, 0] = pos[0, 1] = pos[0, 2] = 0.0
    for i in range(n - 1):
        hi = h[i]
        (ax, ay, cosc, tsin, dsinc, dcosc, e00, e01, e02, e11, e12, e22, d0, d1,
         d2) = _step(hi, k[i, 0], k[i, 1], k[i + 1, 0], k[i + 1, 1])
        q0 = p0
        q1 = p1
        q2 = p2
        p0 = q0 + r[0, 0] * d0 + r[0, 1] * d1 + r[0, 2] * d2
        p1 = q1 + r[1, 0] * d0 + r[1, 1] * d1 + r[1, 2] * d2
        p2 = q2 + r[2, 0] * d0 + r[2, 1] * d1 + r[2, 2] * d2
        pos[i + 1, 0] = p0
        pos[i + 1, 1] = p1
        pos[i + 1, 2] = p2
        for a in range(3):
            r0, r1, r2 = r[a, 0], r[a, 1], r[a, 2]
            rn[a, 0] = r0 * e00 + r1 * e01 - r2 * e02
            rn[a, 1] = r0 * e01 + r1 * e11 - r2 * e12
            rn[a, 2] = r0 * e02 + r1 * e12 + r2 * e22
        if want_jac:
            (dd00, dd10, dd20, dd01, dd11, dd21, j00, j10, j20, j01, j11,
             j21) = _step_derivatives(hi, ax, ay, cosc, tsin, dsinc, dcosc)
            for q in range(nqc):
                dax = -0.5 * hi * (dk[i, 1, q] + dk[i + 1, 1, q])
                day = 0.5 * hi * (dk[i, 0, q] + dk[i + 1, 0, q])
                # body-frame vectors, then into the world by rn (phi) and r (dd)
                u0 = j00 * dax + j01 * day
                u1 = j10 * dax + j11 * day
                u2 = j20 * dax + j21 * day
                v0 = dd00 * dax + dd01 * day
                v1 = dd10 * dax + dd11 * day
                v2 = dd20 * dax + dd21 * day
                f0 = rn[0, 0] * u0 + rn[0, 1] * u1 + rn[0, 2] * u2
                f1 = rn[1, 0] * u0 + rn[1, 1] * u1 + rn[1, 2] * u2
                f2 = rn[2, 0] * u0 + rn[2, 1] * u1 + rn[2, 2] * u2
                sa[0, q] += f0
                sa[1, q] += f1
                sa[2, q] += f2
                sb[0, q] += f1 * p2 - f2 * p1
                sb[1, q] += f2 * p0 - f0 * p2
                sb[2, q] += f0 * p1 - f1 * p0
                sd[0, q] += r[0, 0] * v0 + r[0, 1] * v1 + r[0, 2] * v2
                sd[1, q] += r[1, 0] * v0 + r[1, 1] * v1 + r[1, 2] * v2
                sd[2, q] += r[2, 0] * v0 + r[2, 1] * v1 + r[2, 2] * v2
                dpos[i + 1, 0, q] = sd[0, q] + sa[1, q] * p2 - sa[2, q] * p1 - sb[0, q]
                dpos[i + 1, 1, q] = sd[1, q] + sa[2, q] * p0 - sa[0, q] * p2 - sb[1, q]
                dpos[i + 1, 2, q] = sd[2, q] + sa[0, q] * p1 - sa[1, q] * p0 - sb[2, q]
        for a in range(3):
            for b in range(3):
                r[a, b] = rn[a, b]
    return pos, dpos
