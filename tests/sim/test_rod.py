"""Rod mechanics against analytic references and an independent scipy integration."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import fsolve

from cathsense.sim.rod import (
    Rod,
    RodConvergenceError,
    RodLoads,
    StiffnessProfile,
    Tendon,
    TendonState,
    solve_rod,
)

EI = 1000.0  # N mm^2
GJ = 770.0
L = 400.0  # mm


def _random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return q


def _rod(rng=None, **kw) -> Rod:
    rot = np.eye(3) if rng is None else _random_rotation(rng)
    pos = np.zeros(3) if rng is None else rng.uniform(-100, 100, 3)
    return Rod(L, StiffnessProfile.uniform(EI, GJ), base_position_mm=pos, base_rotation=rot,
               **kw)


def _to_local(rod: Rod, p: np.ndarray) -> np.ndarray:
    return (p - rod.base_position_mm) @ rod.base_rotation


def test_cantilever_small_tip_deflection():
    """Tip force P: deflection P L^3 / (3 EI) (Euler-Bernoulli, Timoshenko & Gere) within 1 %.

    P L^2 / EI = 0.01, so the geometric nonlinearity is far below 1 %; randomised base pose.
    """
    rng = np.random.default_rng(1)
    rod = _rod(rng)
    P = 0.01 * EI / L**2
    d1 = rod.base_rotation[:, 0]
    sol = solve_rod(rod, RodLoads(force_s_mm=[L], forces_N=[P * d1]))
    tip = _to_local(rod, sol.positions_mm[-1])
    expected = P * L**3 / (3 * EI)
    assert tip[0] == pytest.approx(expected, rel=0.01)
    assert abs(tip[1]) < 1e-9 * L


def test_pure_tip_moment_gives_circle():
    """A tip moment M bends a uniform rod into an arc of radius EI / M (exact), within 0.1 %."""
    rng = np.random.default_rng(2)
    rod = _rod(rng)
    M = 4.0
    axis = rod.base_rotation @ np.array([np.cos(0.7), np.sin(0.7), 0.0])  # in the cross-section
    sol = solve_rod(rod, RodLoads(moment_s_mm=[L], moments_Nmm=[M * axis]))
    R = EI / M
    # centre of curvature: from the base towards  axis x d3 ... found from the first frame
    d3 = rod.base_rotation[:, 2]
    centre = rod.base_position_mm + R * np.cross(axis, d3)
    r = np.linalg.norm(sol.positions_mm - centre, axis=1)
    np.testing.assert_allclose(r, R, rtol=1e-3)
    kappa = np.linalg.norm(sol.bend_curvature, axis=1)
    np.testing.assert_allclose(kappa, 1.0 / R, rtol=1e-3)


def test_large_deflection_cantilever_elastica():
    """P L^2 / EI = 1: tip deflection 0.302 L vertical, 0.056 L horizontal shortening.

    Reference: K. E. Bisshopp and D. C. Drucker, "Large deflection of cantilever beams",
    Quart. Appl. Math. 3 (1945) 272-275, table: delta_v / L = 0.3017, delta_h / L = 0.0564.
    """
    rod = _rod(np.random.default_rng(3))
    P = EI / L**2
    sol = solve_rod(rod, RodLoads(force_s_mm=[L], forces_N=[P * rod.base_rotation[:, 1]]))
    tip = _to_local(rod, sol.positions_mm[-1])
    assert tip[1] / L == pytest.approx(0.3017, abs=5e-4)
    assert 1.0 - tip[2] / L == pytest.approx(0.0564, abs=5e-4)


def test_frictionless_tendon_constant_curvature():
    """A frictionless tendon at offset r with tension T: uniform curvature T r / EI toward it."""
    rng = np.random.default_rng(4)
    off = rng.uniform(-2, 2, 2)
    rod = _rod(rng, tendons=(Tendon(off, L, 0.0),))
    T = 3.0
    sol = solve_rod(rod, RodLoads(tendon_tension_N=[T]))
    k = sol.bend_curvature
    expected = T * off / EI  # k points toward the tendon (dT/ds toward it)
    np.testing.assert_allclose(k, np.broadcast_to(expected, k.shape), rtol=1e-9, atol=1e-15)


def test_friction_curvature_decreases_and_hysteresis():
    """Capstan friction: pulling gives T0 exp(-mu theta), curvature falling along s; releasing
    to a lower tension leaves the distal part stuck at the pulled profile (hysteresis)."""
    mu = 0.2
    rod = _rod(tendons=(Tendon(np.array([2.0, 0.0]), L, mu),))
    pull = solve_rod(rod, RodLoads(tendon_tension_N=[6.0]))
    k = pull.bend_curvature[:, 0]
    assert np.all(np.diff(k) < 0)
    theta = np.concatenate([[0.0], np.cumsum(np.diff(pull.s_mm) * 0.5 * (k[1:] + k[:-1]))])
    np.testing.assert_allclose(pull.tendon_tension_N[0], 6.0 * np.exp(-mu * theta), rtol=1e-3)
    # up to 4 N from slack vs down from 6 N to 4 N: same input, different shapes
    up = solve_rod(rod, RodLoads(tendon_tension_N=[4.0]))
    down = solve_rod(rod, RodLoads(tendon_tension_N=[4.0]), warm_start=pull,
                     tendon_state=pull.tendon_state)
    assert down.bend_curvature[-1, 0] > up.bend_curvature[-1, 0] * 1.05
    np.testing.assert_allclose(down.bend_curvature[0, 0], up.bend_curvature[0, 0], rtol=1e-9)
    # the distal (stuck) part keeps the pulled tension
    np.testing.assert_allclose(down.tendon_tension_N[0, -5:], pull.tendon_tension_N[0, -5:],
                               rtol=1e-12)


def _scipy_reference(rod: Rod, loads: RodLoads) -> np.ndarray:
    """Tip position from solve_ivp (RK45, tight tolerances) on the same Kirchhoff equations,
    shooting with fsolve, point forces handled by integrating piecewise. Frictionless tendons."""
    K = rod.stiffness.at([0.0])[0]
    s_tip = rod.s_tip_mm
    breaks = np.unique(np.concatenate([[rod.s_base_mm, s_tip], loads.force_s_mm]))

    def n_at(s):
        n = loads.weight_N_per_mm * (s_tip - s)
        for sk, fk in zip(loads.force_s_mm, loads.forces_N, strict=False):
            if sk > s:
                n = n + fk
        return n

    def rhs(s, y):
        R = y[3:12].reshape(3, 3)
        m = y[12:]
        v = R.T @ m
        for td, T in zip(rod.tendons, loads.tendon_tension_N, strict=False):
            v = v - T * np.array([td.offset_mm[1], -td.offset_mm[0], 0.0])
        u = v / K
        U = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
        return np.concatenate([R[:, 2], (R @ U).ravel(), -np.cross(R[:, 2], n_at(s))])

    def shoot(m0):
        y = np.concatenate([rod.base_position_mm, rod.base_rotation.ravel(), m0])
        for a, b in zip(breaks[:-1], breaks[1:], strict=False):
            y = solve_ivp(rhs, (a, b), y, rtol=1e-11, atol=1e-11,
                          args=(), t_eval=None, first_step=None).y[:, -1]
            y = y.copy()
        return y

    def res(m0):
        return shoot(m0)[12:]

    m0 = fsolve(res, np.zeros(3), xtol=1e-12)
    return shoot(m0)[:3]


@pytest.mark.slow
def test_random_3d_loads_match_scipy_integration():
    """Random world-fixed forces (out of plane), gravity and a frictionless tendon: the tip
    agrees with an independent solve_ivp shooting solution to 0.02 % of the length."""
    rng = np.random.default_rng(5)
    rod = _rod(rng, tendons=(Tendon(rng.uniform(-2, 2, 2), L, 0.0),), step_mm=2.0)
    scale = EI / L**2
    loads = RodLoads(force_s_mm=np.sort(rng.uniform(50, L, 2)),
                     forces_N=rng.uniform(-1.5, 1.5, (2, 3)) * scale,
                     tendon_tension_N=[1.5], weight_N_per_mm=rng.uniform(-1, 1, 3) * scale / L)
    sol = solve_rod(rod, loads)
    ref = _scipy_reference(rod, loads)
    assert np.linalg.norm(sol.positions_mm[-1] - ref) < 2e-4 * L


def test_second_order_convergence():
    """Halving the step divides the elastica tip error by about 4 (Heun, second order)."""
    P = 2.0 * EI / L**2
    tips = []
    for h in (8.0, 4.0, 2.0, 1.0):
        rod = _rod(step_mm=h)
        tips.append(solve_rod(rod, RodLoads(force_s_mm=[L], forces_N=[[P, 0.0, 0.0]]))
                    .positions_mm[-1])
    e = [np.linalg.norm(tips[i] - tips[-1]) for i in range(3)]
    # Richardson: e(h) - e(2h) ratios for a second order scheme approach 4
    ratio = (np.linalg.norm(tips[0] - tips[1])) / np.linalg.norm(tips[1] - tips[2])
    assert 3.3 < ratio < 4.7, (e, ratio)


def test_warm_start_matches_cold_start_and_positions_at_nodes():
    rng = np.random.default_rng(6)
    rod = _rod(rng, tendons=(Tendon([1.5, 0.0], L, 0.1), Tendon([-1.5, 0.0], L, 0.1)))
    f = rng.uniform(-0.5, 0.5, (2, 3)) * EI / L**2
    base = RodLoads(force_s_mm=[150.0, 320.0], forces_N=f, tendon_tension_N=[2.0, 0.2])
    sol1 = solve_rod(rod, base)
    loads = RodLoads(force_s_mm=[150.0, 320.0], forces_N=f * 1.1, tendon_tension_N=[2.2, 0.2])
    warm = solve_rod(rod, loads, warm_start=sol1, tendon_state=sol1.tendon_state)
    cold = solve_rod(rod, loads, tendon_state=sol1.tendon_state)
    np.testing.assert_allclose(warm.positions_mm, cold.positions_mm, atol=1e-7)
    assert warm.n_integrations < cold.n_integrations
    np.testing.assert_allclose(warm.positions_at(warm.s_mm), warm.positions_mm, atol=1e-12)
    np.testing.assert_allclose(warm.rotations_at(warm.s_mm[:-1]), warm.rotations[:-1],
                               atol=1e-12)
    # the untwisted frames are orthonormal and share the tangent with the material frames
    B = warm.untwisted_rotations()
    np.testing.assert_allclose(B[:, :, 2], warm.rotations[:, :, 2], atol=1e-12)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", B, B),
                               np.broadcast_to(np.eye(3), B.shape), atol=1e-12)


def test_untwisted_curvature_rebuilds_the_centreline():
    """Integrating the untwisted-frame curvature with zero torsion (independent fine RK on the
    Bishop frame equations) reproduces the rod centreline of a twisted 3D solution."""
    rng = np.random.default_rng(7)
    rod = _rod(rng, step_mm=2.0)
    scale = EI / L**2
    loads = RodLoads(force_s_mm=[200.0, L], forces_N=rng.uniform(-2, 2, (2, 3)) * scale,
                     moment_s_mm=[L], moments_Nmm=[rod.base_rotation[:, 2] * 0.5 * EI / L])
    sol = solve_rod(rod, loads)
    assert np.ptp(sol.torsion_angle_rad) > 0.2  # really twisted
    k = sol.untwisted_curvature()

    def rhs(s, y):
        kx, ky = np.interp(s, sol.s_mm, k[:, 0]), np.interp(s, sol.s_mm, k[:, 1])
        B = y[3:].reshape(3, 3)
        w = np.array([-ky, kx, 0.0])
        W = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate([B[:, 2], (B @ W).ravel()])

    y0 = np.concatenate([rod.base_position_mm, rod.base_rotation.ravel()])
    ys = solve_ivp(rhs, (0.0, L), y0, t_eval=sol.s_mm, rtol=1e-9, atol=1e-9, max_step=1.0).y
    # linear interpolation of k between 2 mm nodes: error O(h^2) ~ 1e-2 mm
    assert np.abs(ys[:3].T - sol.positions_mm).max() < 0.05


def test_stiffness_profile_and_anisotropy():
    """Two principal stiffnesses: a tip moment about each axis gives curvature M / EI_i."""
    st = StiffnessProfile.uniform(EI, GJ, bending_y_Nmm2=3 * EI)
    rod = Rod(L, st)
    sol = solve_rod(rod, RodLoads(moment_s_mm=[L], moments_Nmm=[[0.0, 3.0, 0.0]]))
    np.testing.assert_allclose(sol.curvature[:, 1], 3.0 / (3 * EI), rtol=1e-9)
    two = StiffnessProfile.two_section(100.0, (4000.0, 3000.0), (1000.0, 800.0))
    v = two.at([0.0, 100.0, 300.0])
    np.testing.assert_allclose(v[[0, 2], 0], [4000.0, 1000.0], rtol=1e-3)
    assert 1000.0 < v[1, 0] < 4000.0


def test_bad_parameters():
    with pytest.raises(ValueError, match="bending_x_Nmm2 > 0"):
        StiffnessProfile(np.array([0.0, 1.0]), np.array([1.0, -1.0]), np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="bending stiffness > 0"):
        StiffnessProfile.uniform(-5.0, 1.0)
    with pytest.raises(ValueError, match="length_mm > 0"):
        Rod(-1.0, StiffnessProfile.uniform(EI, GJ))
    with pytest.raises(ValueError, match="rotation matrix"):
        Rod(L, StiffnessProfile.uniform(EI, GJ), base_rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="tendon s_end_mm"):
        Rod(L, StiffnessProfile.uniform(EI, GJ), tendons=(Tendon([1.0, 0.0], L + 5.0),))
    with pytest.raises(ValueError, match="tendon offset"):
        Tendon([0.0, 0.0], L)
    with pytest.raises(ValueError, match="friction >= 0"):
        Tendon([1.0, 0.0], L, -0.1)
    rod = _rod()
    with pytest.raises(ValueError, match="force_s_mm within the rod"):
        solve_rod(rod, RodLoads(force_s_mm=[L + 1.0], forces_N=[[1.0, 0, 0]]))
    with pytest.raises(ValueError, match="tendon_tension_N of shape"):
        solve_rod(rod, RodLoads(tendon_tension_N=[1.0]))
    with pytest.raises(ValueError, match="tendon_tension_N >= 0"):
        RodLoads(tendon_tension_N=[-1.0])
    with pytest.raises(ValueError, match="forces_N of shape"):
        RodLoads(force_s_mm=[1.0, 2.0], forces_N=[[1.0, 0, 0]])
    with pytest.raises(ValueError, match="within the rod"):
        solve_rod(rod, RodLoads(), breakpoints_mm=[-3.0])
    sol = solve_rod(rod, RodLoads())
    with pytest.raises(ValueError, match="s_mm within the rod"):
        sol.positions_at([L + 10.0])


def test_unreachable_load_raises_with_residual():
    """A load Newton cannot reach within the allowed iterations and continuation steps raises
    RodConvergenceError carrying the residual (never a wrong shape)."""
    rod = _rod()
    P = 40.0 * EI / L**2
    with pytest.raises(RodConvergenceError, match="residual") as info:
        solve_rod(rod, RodLoads(force_s_mm=[L], forces_N=[[P, 0.0, 0.0]]), max_iter=1,
                  max_continuation=2)
    assert info.value.residual_Nmm > 0


def test_continuation_reaches_a_hard_load():
    """A very large tip force from a cold start converges (Newton with backtracking and load
    continuation) and the tip moment residual is tiny."""
    rod = _rod()
    P = 25.0 * EI / L**2
    sol = solve_rod(rod, RodLoads(force_s_mm=[L], forces_N=[[P, 0.0, 0.0]]))
    assert sol.residual_Nmm < 1e-8
    # the rod hangs nearly along the force: the tip tangent points close to +x
    assert sol.rotations[-1][0, 2] > 0.9


def test_tendon_state_resampling():
    st = TendonState(np.array([0.0, 10.0]), np.array([[1.0, 3.0]]))
    np.testing.assert_allclose(st.on(np.array([0.0, 5.0, 10.0])), [[1.0, 2.0, 3.0]])
    assert st.scaled(2.0).tension_N[0, 1] == 6.0
