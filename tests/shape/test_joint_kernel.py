"""The joint estimator's compiled kernel against its NumPy reference and finite differences."""

import dataclasses

import numpy as np
import pytest

from cathsense.curves import integrate_curvature
from cathsense.shape.joint import _kernel
from cathsense.shape.joint._reference import sensor_model_reference
from cathsense.so3 import matrix_from_rotation_vector

#: Kernel and reference follow different algorithms (running sums vs propagated dR, dp):
#: they agree to rounding, accumulated over ~300 steps.
REFERENCE_RTOL = 1e-9
#: Central differences with step 1e-6 on smooth functions: truncation ~1e-12, rounding
#: ~1e-10 / 1e-6 of values of order 100 mm.
FD_RTOL = 1e-6


def _problem(seed, *, n=301, n_corr=3, offsets=True):
    rng = np.random.default_rng(seed)
    s = np.sort(np.concatenate([[0.0, 500.0], rng.uniform(0.0, 500.0, n - 2)]))
    h = np.diff(s)
    f = rng.uniform(0.5, 3.0, 4)
    kf = np.stack([0.02 * np.sin(f[0] * s / 100 + f[1]), 0.015 * np.cos(f[2] * s / 80 + f[3])],
                  axis=1)
    u = s / 500.0
    psi_basis = np.ascontiguousarray(np.stack([u, u * u, np.sin(3 * u)], axis=1))
    corr_basis = np.ascontiguousarray(
        np.stack([np.exp(-((s - c) / 120.0) ** 2) for c in np.linspace(0, 500, n_corr)],
                 axis=1)) if n_corr else np.zeros((n, 0))
    idx = np.array(sorted(rng.choice(np.arange(1, n), 3, replace=False)) + [n - 1])
    idx[0] = 0
    theta = rng.normal(0, 0.8, 3)
    gain = 0.03
    corr = rng.normal(0, 2e-3, 2 * n_corr)
    off = rng.uniform(-2.0, 2.0, idx.size) if offsets else np.zeros(0)
    return kf, h, psi_basis, corr_basis, idx, theta, gain, corr, off


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("offsets", [True, False])
def test_kernel_equals_numpy_reference(seed, offsets):
    """Poses and Jacobians of the compiled kernel equal the forward-mode NumPy reference."""
    args = _problem(seed, offsets=offsets)
    got = _kernel.sensor_model(*args, True)
    ref = sensor_model_reference(*args)
    for name, a, b in zip(("pos", "tan", "dpos", "dtan", "psi"), got, ref, strict=True):
        scale = max(float(np.abs(b).max()), 1.0)
        np.testing.assert_allclose(a, b, rtol=0, atol=REFERENCE_RTOL * scale, err_msg=name)


def test_kernel_shape_equals_classic_integration():
    """Without twist, gain or correction the kernel integrates as curves.integrate_curvature
    (the classic method's integrator) at every node."""
    kf, h, _, _, _, _, _, _, _ = _problem(3)
    s = np.concatenate([[0.0], np.cumsum(h)])
    curve = integrate_curvature(s, kf)
    pos, dpos = _kernel.curve_points(h, kf, np.zeros((s.size, 2, 0)), False)
    np.testing.assert_allclose(pos, curve.points_mm, rtol=0, atol=1e-9)
    idx = np.arange(s.size)
    p2, t2, _, _, _ = _kernel.sensor_model(kf, h, np.zeros((s.size, 1)), np.zeros((s.size, 0)),
                                          idx, np.zeros(1), 0.0, np.zeros(0), np.zeros(0),
                                          False)
    np.testing.assert_allclose(p2, curve.points_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(t2, curve.tangents, rtol=0, atol=1e-12)


def test_curve_points_jacobian_equals_sensor_model():
    """The all-nodes output kernel has the same derivatives as the sensor kernel."""
    kf, h, pb, cb, _, theta, gain, corr, _ = _problem(4)
    n = kf.shape[0]
    k, dk, _ = _kernel.node_curvature(kf, pb, cb, theta, gain, corr, True)
    pos, dpos = _kernel.curve_points(h, k, dk, True)
    p2, _, dp2, _, _ = _kernel.sensor_model(kf, h, pb, cb, np.arange(n), theta, gain, corr,
                                           np.zeros(0), True)
    np.testing.assert_allclose(pos, p2, rtol=0, atol=1e-10)
    np.testing.assert_allclose(dpos, dp2, rtol=0, atol=1e-9 * np.abs(dp2).max())


@pytest.mark.parametrize("seed", [0, 5])
def test_kernel_jacobian_equals_finite_differences(seed):
    """d(pos, tan)/d(theta, gain, corr, offsets) from the kernel equal central differences."""
    kf, h, pb, cb, idx, theta, gain, corr, off = _problem(seed)
    q = np.concatenate([theta, [gain], corr, off])
    npsi, nc = pb.shape[1], cb.shape[1]

    def f(x):
        p, t, _, _, _ = _kernel.sensor_model(kf, h, pb, cb, idx, x[:npsi], x[npsi],
                                             x[npsi + 1:npsi + 1 + 2 * nc],
                                             x[npsi + 1 + 2 * nc:], False)
        return np.concatenate([p.ravel(), t.ravel()])

    _, _, dp, dt, _ = _kernel.sensor_model(kf, h, pb, cb, idx, theta, gain, corr, off, True)
    jac = np.concatenate([dp.reshape(-1, q.size), dt.reshape(-1, q.size)])
    # scale the steps to the parameters (corrections are ~1e-3 1/mm)
    steps = np.where(np.arange(q.size) >= npsi + 1, 1e-6, 1e-6)
    steps[npsi + 1:npsi + 1 + 2 * nc] = 1e-8
    fd = np.empty_like(jac)
    for i in range(q.size):
        e = np.zeros(q.size)
        e[i] = steps[i]
        fd[:, i] = (f(q + e) - f(q - e)) / (2 * steps[i])
    for i in range(q.size):
        scale = max(float(np.abs(jac[:, i]).max()), 1e-3)
        np.testing.assert_allclose(jac[:, i], fd[:, i], rtol=0, atol=FD_RTOL * scale,
                                   err_msg=f"column {i}")


def test_linearise_gradient_and_information_equal_finite_differences():
    """The fit's gradient (robust Cauchy cost) equals central differences of its cost, and the
    information is J^T W J + L^T L with the kernel's Jacobian."""
    kf, h, pb, cb, idx, theta, gain, corr, off = _problem(6, n_corr=0)
    rng = np.random.default_rng(6)
    m = idx.size
    q = np.concatenate([theta, [gain], off])
    nq = q.size
    prior = np.diag(rng.uniform(0.5, 2.0, nq))
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    trans = rng.normal(0, 50, 3)
    p, t, _, _, _ = _kernel.sensor_model(kf, h, pb, cb, idx, theta, gain, corr[:0], off, False)
    y_pos = p @ rot.T + trans + rng.normal(0, 2.0, (m, 3))
    y_tan = t @ rot.T + rng.normal(0, 0.02, (m, 3))
    y_tan /= np.linalg.norm(y_tan, axis=1, keepdims=True)
    args = (kf, h, pb, cb, idx)

    def cost(x):
        r2 = matrix_from_rotation_vector(x[nq:nq + 3]) @ rot
        return _kernel.linearise(*args, x[:nq], r2, trans + x[nq + 3:], y_pos, y_tan, 2.0,
                                 100.0, prior, _kernel.LOSS_CAUCHY, 45.0, np.ones(m))[0]

    x0 = np.concatenate([q, np.zeros(6)])
    c0, block, weight, info, grad = _kernel.linearise(*args, q, rot, trans, y_pos, y_tan, 2.0,
                                                      100.0, prior, _kernel.LOSS_CAUCHY, 45.0,
                                                      np.ones(m))
    assert np.isclose(c0, cost(x0))
    assert np.all(weight < 1.0) and np.all(weight > 0.0)
    fd = np.empty(x0.size)
    for i in range(x0.size):
        e = np.zeros(x0.size)
        e[i] = 1e-6
        fd[i] = (cost(x0 + e) - cost(x0 - e)) / 2e-6
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(grad).max())
    assert np.allclose(info, info.T)
    assert np.all(np.linalg.eigvalsh(info) > 0)


def test_point_sigma_equals_dense_formula():
    """sqrt(trace(G S G^T)) of the kernel equals the dense NumPy product."""
    rng = np.random.default_rng(7)
    n, nqc, nq = 20, 3, 3
    dpos = rng.normal(size=(n, 3, nqc))
    lever = rng.normal(0, 100, (n, 3))
    a = rng.normal(size=(nq + 6, nq + 6))
    cov = a @ a.T + np.eye(nq + 6)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    got = _kernel.point_sigma(rot, dpos, lever, np.linalg.cholesky(cov), nq)
    g = np.zeros((n, 3, nq + 6))
    g[:, :, :nqc] = np.einsum("ab,nbq->naq", rot, dpos)
    for i in range(n):
        x = lever[i]
        g[i, :, nq:nq + 3] = -np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
        g[i, :, nq + 3:] = np.eye(3)
    want = np.sqrt(np.einsum("naq,qr,nar->n", g, cov, g))
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_fit_is_a_minimum_of_the_numpy_cost():
    """The compiled Levenberg-Marquardt ends at a minimum of the cost evaluated in NumPy
    (``Problem.reference_cost``: kernel poses, NumPy robust loss and priors): no small move
    of any parameter lowers it, and the compiled costs (the fit's, ``Problem.cost``) equal it
    there."""
    from cathsense.shape.joint import JointSolver
    from cathsense.shape.joint.solver import fit, pose_start

    kf, h, pb, cb, idx, theta, gain, corr, off = _problem(8, n_corr=0)
    s = np.concatenate([[0.0], np.cumsum(h)])
    g = np.linspace(0.0, 500.0, 26)
    sensors = s[idx[[0, 2, 3]]]
    solver = JointSolver(g, sensors)
    rng = np.random.default_rng(8)
    k_g = np.stack([0.01 * np.sin(g / 70.0), 0.008 * np.cos(g / 90.0)], axis=1)
    kf_fit = np.ascontiguousarray(solver.grid.fit_matrix @ k_g)
    truth = solver._problem("low", kf_fit, np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)))
    q_true = np.array([0.5, 0.2, 0.01, 0.0, 0.0, 0.0])
    pos, tan, _, _ = truth.sensors(q_true, False)
    pos = pos + rng.normal(0, 0.4, pos.shape)
    problem = solver._problem("low", kf_fit, pos, tan)
    # converge far below the default tolerance (0.01 sigma) so that the minimum is exact
    problem.settings = dataclasses.replace(problem.settings, xtol=1e-14, ftol=0.0)
    q0 = np.zeros(6)
    rot, trans = pose_start(problem, q0)
    f = fit(problem, q0, rot, trans)
    c_np, _ = problem.reference_cost(f.q, f.rotation, f.translation)
    assert f.converged and np.isclose(f.cost, c_np, rtol=1e-12)
    assert np.isclose(problem.cost(f.q, f.rotation, f.translation)[0], c_np, rtol=1e-12)
    for i in range(6):
        for d in (-1e-4, 1e-4):
            q = f.q.copy()
            q[i] += d
            assert problem.reference_cost(q, f.rotation, f.translation)[0] >= c_np - 1e-9
    for d in (-1e-3, 1e-3):
        for axis in range(3):
            t = f.translation.copy()
            t[axis] += d
            assert problem.reference_cost(f.q, f.rotation, t)[0] >= c_np - 1e-9


def _low_fit(seed=8, robust="cauchy"):
    """A converged low-model fit of a synthetic frame (solver, problem, fit)."""
    from cathsense.shape.joint import JointSolver
    from cathsense.shape.joint.solver import fit, pose_start

    g = np.linspace(0.0, 500.0, 26)
    solver = JointSolver(g, np.array([0.0, 260.0, 500.0]), robust=robust)
    rng = np.random.default_rng(seed)
    k_g = np.stack([0.01 * np.sin(g / 70.0), 0.008 * np.cos(g / 90.0)], axis=1)
    kf_fit = np.ascontiguousarray(solver.grid.fit_matrix @ k_g)
    truth = solver._problem("low", kf_fit, np.zeros((3, 3)), np.tile([0, 0, 1.0], (3, 1)))
    pos, tan, _, _ = truth.sensors(np.array([0.5, 0.2, 0.01, 0.3, -0.2, 0.1]), False)
    pos = pos + rng.normal(0, 0.4, pos.shape)
    tan = tan + rng.normal(0, 0.004, tan.shape)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    problem = solver._problem("low", kf_fit, pos, tan)
    q0 = np.zeros(6)
    rot, trans = pose_start(problem, q0)
    return solver, problem, fit(problem, q0, rot, trans)


@pytest.mark.parametrize("robust", ["cauchy", "huber", "none"])
def test_compiled_cost_equals_numpy_cost(robust):
    _, problem, f = _low_fit(robust=robust)
    q = f.q + 0.05
    got, gb = problem.cost(q, f.rotation, f.translation + 1.0)
    want, wb = problem.reference_cost(q, f.rotation, f.translation + 1.0)
    assert np.isclose(got, want, rtol=1e-12)
    np.testing.assert_allclose(gb, wb, rtol=1e-12)


def test_spd_helpers_equal_lapack():
    """Cholesky inverse and log det of the compiled helpers equal NumPy's LU ones, and report a
    matrix that is not positive definite instead of returning garbage."""
    from cathsense.shape.joint._lm import inverse_spd, logdet_spd

    _, _, f = _low_fit()
    info = f.information
    inv, ok = inverse_spd(info)
    assert ok
    np.testing.assert_allclose(inv, np.linalg.inv(info), rtol=1e-9,
                               atol=1e-12 * np.abs(np.linalg.inv(info)).max())
    val, ok = logdet_spd(info)
    assert ok and np.isclose(val, np.linalg.slogdet(info)[1], rtol=1e-12)
    bad = np.diag([1.0, -1.0, 2.0])
    assert not inverse_spd(bad)[1] and not logdet_spd(bad)[1]


@pytest.mark.parametrize("drop, removed, held", [
    ([0, 1, 3, 4, 5], [0, 1], [3, 4, 5]),  # twist and offsets: the "none" model, offsets held
    ([3, 4, 5], [], [3, 4, 5]),            # offsets only
    ([0, 1], [0, 1], []),                  # twist only
])
def test_compiled_conditioning_equals_lu(drop, removed, held):
    """``solver.condition`` (compiled) equals the NumPy LU conditioning it replaced."""
    from cathsense.shape.joint import solver as sol

    solver, problem, f = _low_fit()
    name = "none" if removed else "low"
    red = sol.Problem(solver.models[name], solver.grid, problem.kf, problem.y_pos,
                      problem.y_tan, problem.settings)
    got = sol.condition(red, f, drop, removed, held)
    want = sol._condition_lu(red, f, drop, removed, held)
    for a, b in ((got.q, want.q), (got.rotation, want.rotation),
                 (got.translation, want.translation), (got.block, want.block),
                 (got.weights, want.weights)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(got.information, want.information)
    assert np.isclose(got.cost, want.cost, rtol=1e-12)


def test_sigma_from_information_equals_dense_formula():
    """The closed-form fiber-frame sigma equals sqrt(trace(G S G^T)) with S the (scaled)
    restricted inverse of the information, computed densely in NumPy."""
    from cathsense.shape.joint._lm import sigma_from_information

    rng = np.random.default_rng(9)
    n, nqc, nq = 30, 3, 5
    dpos = rng.normal(size=(n, 3, nqc))
    lever = rng.normal(0, 100, (n, 3))
    a = rng.normal(size=(nq + 6, nq + 6))
    info = a @ a.T + 0.1 * np.eye(nq + 6)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    scale = 1.7
    got, ok = sigma_from_information(info, nqc, nq, scale, rot, dpos, lever)
    keep = np.r_[0:nqc, nq:nq + 6]
    cov = np.linalg.inv(info)[np.ix_(keep, keep)] * scale
    g = np.zeros((n, 3, nqc + 6))
    g[:, :, :nqc] = np.einsum("ab,nbq->naq", rot, dpos)
    for i in range(n):
        x = lever[i]
        g[i, :, nqc:nqc + 3] = -np.array([[0, -x[2], x[1]], [x[2], 0, -x[0]], [-x[1], x[0], 0]])
        g[i, :, nqc + 3:] = np.eye(3)
    want = np.sqrt(np.einsum("naq,qr,nar->n", g, cov, g))
    assert ok
    np.testing.assert_allclose(got, want, rtol=1e-10)
    assert not sigma_from_information(-info, nqc, nq, scale, rot, dpos, lever)[1]
