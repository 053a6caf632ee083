"""Weighted, robust Levenberg-Marquardt (MAP) fit of the joint estimator's model.

Cost of one fit (half the negative log posterior up to a constant)::

    C(q, pose) = 1/2 sum_j rho(b_j) + 1/2 |L q|^2,
    b_j = |R p_j(q) + T - y_j|^2 / sigma_p^2 + |R t_j(q) - u_j|^2 / sigma_t^2

with p_j, t_j the fiber's pose at sensor j (``_kernel.sensor_model``), y_j, u_j the measured
EM position and tangent, ``L`` the prior matrix (``model.py``) and rho the robust loss of the
per-sensor block (``"cauchy"`` default, ``"huber"`` or ``"none"``), scaled so that it is
quadratic for b_j up to about ``5 robust_scale^2`` (5 = the degrees of freedom of one 5-DOF
pose). The robust loss is minimised by iteratively reweighted Gauss-Newton steps (the weights
rho'(b_j) recomputed at every linearisation, steps accepted on the true robust cost), damped
with Marquardt's scaling (Nielsen's update of the damping). The rotation is updated on SO(3)
(``R <- exp([w]) R``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cathsense.shape.joint._kernel import em_residuals, map_cost, point_sigma, sensor_model
from cathsense.shape.joint._lm import (
    condition_on_zero,
    inverse_spd,
    levenberg_marquardt,
    logdet_spd,
    sigma_from_information,
)
from cathsense.shape.joint.model import JointGrid, TwistModel
from cathsense.shape.methods import JOINT_ROBUST_LOSSES

#: Robust losses of the per-sensor EM residual block (the order of ``_kernel.LOSS_*``).
ROBUST_LOSSES = JOINT_ROBUST_LOSSES
#: Degrees of freedom of one 5-DOF sensor pose (3 position + 2 tangent components).
POSE_DOF = 5


@dataclass(frozen=True)
class FitSettings:
    """Numbers of one fit: noise, robust loss, iteration limits, bounds."""

    position_sigma_mm: float
    tangent_sigma_rad: float
    robust: str
    robust_scale: float
    offset_bound_mm: float
    max_iter: int
    ftol: float = 1e-12
    xtol: float = 1e-4


@dataclass(frozen=True)
class Fit:
    """Result of one fit.

    Attributes
    ----------
    q : ndarray, shape (Q,)
        Shape parameters (theta, gain, correction, offsets).
    rotation : ndarray, shape (3, 3); translation : ndarray, shape (3,), mm
        Pose {f} -> {em}.
    cost : float
        Robust MAP cost at the solution (``C`` of the module docstring).
    chi2 : float
        Sum of the per-sensor blocks b_j (not robust).
    block : ndarray, shape (m,)
        The b_j.
    weights : ndarray, shape (m,)
        Robust weights rho'(b_j) at the solution.
    information : ndarray, shape (Q + 6, Q + 6)
        Gauss-Newton information J^T W J + L^T L at the solution (pose increment last).
    log_evidence_term : float
        ``2 C + log det(information) - log det(L^T L)``: minus twice the Laplace log evidence
        of the model up to a constant shared by the models of one frame (the pose has a flat
        prior; its term cancels to first order).
    n_iter : int
    converged : bool
    """

    q: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    cost: float
    chi2: float
    block: np.ndarray
    weights: np.ndarray
    information: np.ndarray
    n_iter: int
    converged: bool
    log_evidence_term: float = 0.0


def robust_rho(b: np.ndarray, loss: str, scale: float):
    """Robust loss rho(b) and its derivative rho'(b) of per-sensor blocks b (>= 0)."""
    c2 = POSE_DOF * scale * scale
    if loss == "cauchy":
        return c2 * np.log1p(b / c2), 1.0 / (1.0 + b / c2)
    if loss == "huber":
        root = np.sqrt(b)
        k = np.sqrt(c2)
        inside = root <= k
        return (np.where(inside, b, 2.0 * k * root - c2),
                np.where(inside, 1.0, k / np.maximum(root, 1e-300)))
    return b.copy(), np.ones_like(b)


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """exp([w]_x) (Rodrigues), w shape (3,), rad."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    t = x * x + y * y + z * z
    if t < 1e-8:
        a, b = 1.0 - t / 6.0, 0.5 - t / 24.0
    else:
        th = np.sqrt(t)
        a, b = np.sin(th) / th, (1.0 - np.cos(th)) / t
    return np.array([
        [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
        [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
        [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)],
    ])


class Problem:
    """One frame's data on one twist model: evaluates residuals, Jacobians and costs."""

    def __init__(self, model: TwistModel, grid: JointGrid, kf_fit: np.ndarray,
                 y_pos: np.ndarray, y_tan: np.ndarray, settings: FitSettings,
                 sensor_weight: np.ndarray | None = None):
        self.model = model
        self.grid = grid
        self.kf = kf_fit
        self.y_pos = y_pos
        self.y_tan = y_tan
        self.settings = settings
        self.inv_sp = 1.0 / settings.position_sigma_mm
        self.inv_st = 1.0 / settings.tangent_sigma_rad
        self.sensor_weight = (_ones(y_pos.shape[0]) if sensor_weight is None
                              else np.asarray(sensor_weight, dtype=np.float64))
        self.prior = np.ascontiguousarray(model.prior)
        self.prior_logdet = model.prior_logdet
        self.loss = ROBUST_LOSSES.index(settings.robust)
        self.c2 = POSE_DOF * settings.robust_scale**2

    def sensors(self, q: np.ndarray, want_jac: bool):
        th, gain, corr, off = self.model.split(q)
        pos, tan, dpos, dtan, _ = sensor_model(
            self.kf, self.grid.fit_steps, self.model.psi_fit, self.model.corr_fit,
            self.grid.fit_sensor_idx, th, gain, corr, off, want_jac)
        return pos, tan, dpos, dtan

    def residuals(self, q, rot, trans, want_jac: bool):
        pos, tan, dpos, dtan = self.sensors(q, want_jac)
        return em_residuals(pos, tan, dpos, dtan, rot, trans, self.y_pos, self.y_tan,
                                    self.inv_sp, self.inv_st, want_jac)

    def blocks(self, r: np.ndarray) -> np.ndarray:
        rr = r.reshape(-1, 6)
        return np.einsum("jk,jk->j", rr, rr)

    def cost(self, q, rot, trans):
        """Robust MAP cost (every sensor counted, whatever its weight) and the blocks b_j."""
        cost, b = map_cost(self.kf, self.grid.fit_steps, self.model.psi_fit,
                           self.model.corr_fit, self.grid.fit_sensor_idx,
                           np.asarray(q, dtype=np.float64), rot, trans, self.y_pos,
                           self.y_tan, self.inv_sp, self.inv_st, self.prior, self.loss, self.c2)
        return float(cost), b

    def reference_cost(self, q, rot, trans):
        """:meth:`cost` evaluated in NumPy (kernel poses, NumPy residuals, loss and priors):
        what the tests compare the compiled cost with."""
        r, _ = self.residuals(q, rot, trans, False)
        b = self.blocks(r)
        rho, _ = robust_rho(b, self.settings.robust, self.settings.robust_scale)
        pr = self.prior @ q
        return 0.5 * (float(rho.sum()) + float(pr @ pr)), b


def fit(problem: Problem, q0: np.ndarray, rot0: np.ndarray, trans0: np.ndarray,
        *, max_iter: int | None = None, fixed=None) -> Fit:
    """Levenberg-Marquardt from (q0, rot0, trans0) (``_lm.levenberg_marquardt``).

    Every trial point is evaluated with its Jacobian (one kernel call per iteration). The fit
    has converged when the next Gauss-Newton step or an accepted step is below ``xtol`` in the
    metric of the information (``dx^T I dx``, squared multiples of the posterior sigma) or an
    accepted step lowers the cost by less than ``ftol`` relative.
    """
    st = problem.settings
    max_iter = st.max_iter if max_iter is None else max_iter
    q0 = np.asarray(q0, dtype=np.float64)
    m = problem.y_pos.shape[0]
    if st.offset_bound_mm <= 0.0:
        # no sensor offsets: held at 0 as fixed parameters (clipping every step to a bound of
        # 0 stalls the damped steps: warm fits stopped up to 0.7 mm from the optimum)
        q0 = q0.copy()
        q0[q0.size - m:] = 0.0
        fixed = list(range(q0.size - m, q0.size)) + ([] if fixed is None else list(fixed))
    if fixed is None:
        free = _all_free(q0.size + 6)
    else:
        free = np.ones(q0.size + 6, dtype=np.bool_)
        free[np.asarray(fixed, dtype=np.int64)] = False
    q, rot, trans, cost, b, w, info, n_iter, converged = levenberg_marquardt(
        problem.kf, problem.grid.fit_steps, problem.model.psi_fit, problem.model.corr_fit,
        problem.grid.fit_sensor_idx, q0,
        np.ascontiguousarray(rot0, dtype=np.float64), np.asarray(trans0, dtype=np.float64),
        problem.y_pos, problem.y_tan, problem.inv_sp, problem.inv_st, problem.prior,
        problem.loss, problem.c2, problem.sensor_weight, float(st.offset_bound_mm),
        int(max_iter), float(st.ftol), float(st.xtol), free)
    if fixed is not None:  # the information of the free parameters only
        info = info.copy()
        info[~free, :] = 0.0
        info[:, ~free] = 0.0
        info[~free, ~free] = 1.0
    ev = 2.0 * cost + _logdet(info) - problem.prior_logdet
    return Fit(q=q, rotation=rot, translation=trans, cost=float(cost),
               chi2=float(problem.sensor_weight @ b), block=b, weights=w, information=info,
               n_iter=int(n_iter), converged=bool(converged), log_evidence_term=ev)


def _logdet(a: np.ndarray) -> float:
    val, ok = logdet_spd(a)  # an information is SPD: Cholesky (LU below, if it is not)
    if ok:
        return float(val)
    sign, val = np.linalg.slogdet(a)
    return float(val) if sign > 0 else float("inf")


_ONES: dict[int, np.ndarray] = {}
_FREE: dict[int, np.ndarray] = {}


def _ones(m: int) -> np.ndarray:
    """A read-only vector of m ones (the default sensor weights), shared."""
    out = _ONES.get(m)
    if out is None:
        out = np.ones(m)
        out.setflags(write=False)
        _ONES[m] = out
    return out


def _all_free(n: int) -> np.ndarray:
    out = _FREE.get(n)
    if out is None:
        out = np.ones(n, dtype=np.bool_)
        out.setflags(write=False)
        _FREE[n] = out
    return out


def _index(a) -> np.ndarray:
    return np.asarray(a, dtype=np.int64).reshape(-1)


def covariance(information: np.ndarray) -> np.ndarray:
    """Inverse of an information matrix (Cholesky; LU when it is not numerically SPD, raising
    ``LinAlgError`` as :func:`numpy.linalg.inv` when it is singular)."""
    cov, ok = inverse_spd(information)
    return cov if ok else np.linalg.inv(information)


def condition(problem: Problem, f: Fit, drop, removed, held) -> Fit:
    """The reduced model's solution by Gaussian conditioning of the full fit ``f`` on the
    parameters ``drop`` (indices into q) being 0: ``x_R = x_R^ + I_RR^-1 I_RS x_S^`` with I
    the information, and the reduced information I_RR (exact for a quadratic cost; no kernel
    Jacobian). ``removed`` parameters leave the model (the twist of "none"), ``held`` ones
    stay at 0 with an identity row and column (sensor offsets). ``problem`` is the reduced
    model's (its cost and blocks are evaluated at the result)."""
    drop, removed, held = _index(drop), _index(removed), _index(held)
    q, rot, dtrans, info_red, ok = condition_on_zero(f.information, f.q, f.rotation, drop,
                                                     removed, held)
    if not ok:  # I_RR not numerically SPD: the LU solve (as before the compiled path)
        return _condition_lu(problem, f, drop, removed, held)
    return _conditioned_fit(problem, f, q, rot, f.translation + dtrans, info_red)


def _condition_lu(problem: Problem, f: Fit, drop, removed, held) -> Fit:
    nx = f.information.shape[0]
    mask = np.ones(nx, dtype=bool)
    mask[drop] = False
    keep = np.flatnonzero(mask)
    info = f.information
    x_s = f.q[drop]
    step = np.linalg.solve(info[np.ix_(keep, keep)], info[np.ix_(keep, drop)] @ x_s)
    x = np.zeros(nx)
    x[keep] = step
    x[drop] = -x_s
    nq = f.q.size
    q_full = f.q + x[:nq]
    q_full[drop] = 0.0
    rot = rotation_from_vector(x[nq:nq + 3]) @ f.rotation
    trans = f.translation + x[nq + 3:]
    out_q = np.delete(np.arange(nx), removed)
    info_red = info[np.ix_(out_q, out_q)].copy()
    held_red = np.searchsorted(out_q, held)
    info_red[held_red, :] = 0.0
    info_red[:, held_red] = 0.0
    info_red[held_red, held_red] = 1.0
    return _conditioned_fit(problem, f, np.delete(q_full, removed), rot, trans, info_red)


def _conditioned_fit(problem: Problem, f: Fit, q, rot, trans, info_red) -> Fit:
    """The reduced model's Fit at (q, rot, trans): its cost, blocks and robust weights
    evaluated there, the information ``info_red``, the full fit's iteration record."""
    cost, block = problem.cost(q, rot, trans)
    _, weight = robust_rho(block, problem.settings.robust, problem.settings.robust_scale)
    return Fit(q=q, rotation=rot, translation=trans, cost=cost,
               chi2=float(problem.sensor_weight @ block), block=block, weights=weight,
               information=info_red, n_iter=f.n_iter, converged=f.converged,
               log_evidence_term=f.log_evidence_term)


def point_sigma_mm(f: Fit, rot: np.ndarray, lever: np.ndarray, dpos_f: np.ndarray,
                   scale: float) -> np.ndarray:
    """sqrt(trace) of each point's 3x3 position covariance, mm.

    The covariance is the inverse of the fit's information (its pseudo-inverse where a
    direction is unobservable, e.g. the roll of a straight catheter about its axis, which
    moves no point of the axis), restricted to the parameters the points depend on (the
    first ``dpos_f.shape[2]`` shape parameters and the pose) and multiplied by ``scale``
    (Birge: chi2 / dof when above 1).

    Parameters
    ----------
    f : Fit
    rot : ndarray, shape (3, 3)
        Rotation {f} -> {em}.
    lever : ndarray, shape (n, 3), mm
        Points in {em} minus the translation.
    dpos_f : ndarray, shape (n, 3, Qc)
        Derivatives of the fiber-frame points in the first Qc shape parameters.
    scale : float
    """
    n_curv, nq = dpos_f.shape[2], f.q.size
    lever = np.ascontiguousarray(lever)
    sigma, ok = sigma_from_information(f.information, n_curv, nq, float(scale), rot, dpos_f,
                                       lever)
    if ok:
        return sigma
    try:  # not numerically SPD: LU inverse, else pseudo-inverse; PSD square root
        cov = np.linalg.inv(f.information)
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(f.information)
    keep = np.r_[0:n_curv, nq:nq + 6]
    sub = cov[np.ix_(keep, keep)] * scale
    sub = 0.5 * (sub + sub.T)
    try:
        chol = np.linalg.cholesky(sub)
    except np.linalg.LinAlgError:  # positive semi-definite: a triangular square root
        w, v = np.linalg.eigh(sub)
        chol = np.linalg.qr((v * np.sqrt(np.maximum(w, 0.0))).T, mode="r").T
    return point_sigma(rot, dpos_f, lever, np.ascontiguousarray(chol), n_curv)


def pose_start(problem: Problem, q: np.ndarray):
    """Closed-form weighted registration (positions + tangents) of the shape q onto the EM poses.

    Minimises sum_j |R p_j + T - y_j|^2 / sigma_p^2 + |R t_j - u_j|^2 / sigma_t^2 exactly
    (Horn/Arun with the tangents as direction pairs of weight (sigma_p / sigma_t)^2).
    """
    pos, tan, _, _ = problem.sensors(q, False)
    wgt = problem.sensor_weight
    y, u = problem.y_pos, problem.y_tan
    pbar = (wgt @ pos) / wgt.sum()
    ybar = (wgt @ y) / wgt.sum()
    lever2 = (problem.settings.position_sigma_mm / problem.settings.tangent_sigma_rad) ** 2
    h = ((pos - pbar) * wgt[:, None]).T @ (y - ybar) + lever2 * (tan * wgt[:, None]).T @ u
    uu, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ uu.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ uu.T
    return rot, ybar - rot @ pbar
