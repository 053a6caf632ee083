"""Tests for cathsense.curves.bezier (seed paper eqs. 6, 10, 12-13)."""

from __future__ import annotations

from math import comb

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.spatial.transform import Rotation

from cathsense.curves.bezier import (
    bernstein_matrix,
    bezier_arclength_parameters,
    bezier_cumulative_length,
    bezier_curvature,
    bezier_derivative,
    bezier_length,
    bezier_points,
    derivative_matrix,
    fit_bezier_segment,
    gauss_legendre_nodes,
    tangent_parameterization,
)

RNG = np.random.default_rng(20260114)
#: Round-off tolerance for exact polynomial identities.
EXACT = 1e-10


def _random_curve(rng, degree, scale=50.0):
    """Random control points, rotated and offset, away from any axis or plane."""
    cp = np.cumsum(rng.normal(scale=scale, size=(degree + 1, 3)) + [scale, 0, 0], axis=0)
    rot = Rotation.random(random_state=rng).as_matrix()
    return cp @ rot.T + rng.normal(scale=100.0, size=3)


def _de_casteljau(cp, t):
    """Independent reference evaluation of eq. 6 by repeated linear interpolation."""
    pts = np.array(cp, dtype=float)
    while pts.shape[0] > 1:
        pts = (1 - t) * pts[:-1] + t * pts[1:]
    return pts[0]


@pytest.mark.parametrize("degree", [2, 3, 4, 5, 7])
def test_points_match_de_casteljau(degree):
    cp = _random_curve(RNG, degree)
    t = RNG.uniform(0, 1, 17)
    got = bezier_points(cp, t)
    want = np.array([_de_casteljau(cp, ti) for ti in t])
    np.testing.assert_allclose(got, want, atol=EXACT * 1e3)


def test_bernstein_matrix_rows_sum_to_one_and_match_binomial_formula():
    t = np.linspace(0, 1, 11)
    B = bernstein_matrix(4, t)
    np.testing.assert_allclose(B.sum(axis=1), 1.0, atol=EXACT)
    k = 2
    np.testing.assert_allclose(B[:, k], comb(4, k) * (1 - t) ** 2 * t**2, atol=EXACT)


def test_bernstein_matrix_is_cached_and_read_only():
    t = np.linspace(0, 1, 7)
    a = bernstein_matrix(3, t)
    b = bernstein_matrix(3, t.copy())
    assert a is b
    with pytest.raises(ValueError, match="read-only"):
        a[0, 0] = 2.0


def test_batch_axes_broadcast():
    cps = np.stack([_random_curve(RNG, 4) for _ in range(6)]).reshape(2, 3, 5, 3)
    t = np.linspace(0, 1, 9)
    got = bezier_points(cps, t)
    assert got.shape == (2, 3, 9, 3)
    np.testing.assert_allclose(got[1, 2], bezier_points(cps[1, 2], t), atol=EXACT)
    assert bezier_length(cps).shape == (2, 3)
    assert bezier_curvature(cps, t).shape == (2, 3, 9)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_derivatives_match_finite_differences(order):
    """Central differences of order 'order-1' derivative, h = 1e-5 (error O(h^2))."""
    cp = _random_curve(RNG, 5)
    t = RNG.uniform(0.05, 0.95, 8)
    h = 1e-5
    lower_plus = bezier_derivative(cp, t + h, order - 1)
    lower_minus = bezier_derivative(cp, t - h, order - 1)
    fd = (lower_plus - lower_minus) / (2 * h)
    got = bezier_derivative(cp, t, order)
    np.testing.assert_allclose(got, fd, rtol=1e-5, atol=1e-4 * np.abs(got).max())


def test_derivative_beyond_degree_is_zero():
    cp = _random_curve(RNG, 3)
    np.testing.assert_array_equal(bezier_derivative(cp, np.linspace(0, 1, 4), 4), 0.0)


def test_end_tangents_follow_first_and_last_legs():
    """b'(0) = n (P1 - P0), b'(1) = n (Pn - P(n-1)) (standard Bezier property)."""
    cp = _random_curve(RNG, 4)
    d = bezier_derivative(cp, np.array([0.0, 1.0]))
    np.testing.assert_allclose(d[0], 4 * (cp[1] - cp[0]), atol=EXACT * 1e3)
    np.testing.assert_allclose(d[1], 4 * (cp[4] - cp[3]), atol=EXACT * 1e3)


def test_curvature_of_parabola_vertex():
    """The quadratic Bezier with control points (-a, a^2/(2p)), (0, -a^2/(2p)), (a, a^2/(2p))
    is the parabola y = x^2 / (2p) - a^2/(4p); at its vertex (t = 1/2) the curvature is 1/p
    (curvature of y = x^2/(2p) at x = 0: y'' / (1 + y'^2)^(3/2) = 1/p)."""
    a, p = 30.0, 12.0
    cp = np.array([[-a, a**2 / (2 * p), 0], [0, -(a**2) / (2 * p), 0], [a, a**2 / (2 * p), 0]])
    rot = Rotation.random(random_state=RNG).as_matrix()
    kappa = bezier_curvature(cp @ rot.T + [5, -3, 2], np.array([0.5]))
    np.testing.assert_allclose(kappa, 1 / p, rtol=1e-12)


def test_curvature_of_straight_line_is_zero_and_invariant_under_rigid_motion():
    cp = np.outer([0, 0.2, 0.9, 1.0], [3.0, -1.0, 2.0])
    np.testing.assert_allclose(bezier_curvature(cp, np.linspace(0, 1, 5)), 0.0, atol=EXACT)
    cp = _random_curve(RNG, 4)
    t = np.linspace(0, 1, 13)
    rot = Rotation.random(random_state=RNG).as_matrix()
    np.testing.assert_allclose(
        bezier_curvature(cp @ rot.T + 7.0, t), bezier_curvature(cp, t), rtol=1e-10
    )


def test_length_of_straight_bezier_with_uneven_control_points():
    """Collinear monotone control points: the curve is the segment, length = |Pn - P0|,
    whatever the (uneven) spacing of the control points."""
    direction = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5])
    cp = 10.0 + np.outer([0.0, 3.0, 4.0, 40.0, 100.0], direction)
    np.testing.assert_allclose(bezier_length(cp), 100.0, rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), degree=st.integers(2, 6))
def test_length_matches_adaptive_quadrature(seed, degree):
    """Requirement: relative error <= 1e-6 against a high-accuracy adaptive quad reference."""
    rng = np.random.default_rng(seed)
    cp = _random_curve(rng, degree)

    def speed(t):
        return float(np.linalg.norm(bezier_derivative(cp, np.array([t]))[0]))

    ref, _ = quad(speed, 0.0, 1.0, epsabs=0, epsrel=1e-13, limit=500)
    np.testing.assert_allclose(bezier_length(cp), ref, rtol=1e-6)


def test_length_near_cusp_refines_panels():
    """A degree-6 curve whose speed drops to 1 % of its mean (found by hypothesis): the fixed
    8 x 16 rule misses 1e-6, the default panel doubling meets it."""
    cp = _random_curve(np.random.default_rng(133939), 6)

    def speed(t):
        return float(np.linalg.norm(bezier_derivative(cp, np.array([t]))[0]))

    ref, _ = quad(speed, 0.0, 1.0, epsabs=0, epsrel=1e-13, limit=500)
    assert abs(bezier_length(cp, rtol=None) - ref) / ref > 1e-6
    np.testing.assert_allclose(bezier_length(cp), ref, rtol=1e-7)


def test_length_quadrature_converges_with_panels():
    """Composite Gauss-Legendre error falls as panels are added (spectral for smooth speed)."""
    cp = np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 50], [10, -40, 0.0]])

    def speed(t):
        return float(np.linalg.norm(bezier_derivative(cp, np.array([t]))[0]))

    ref, _ = quad(speed, 0.0, 1.0, epsabs=0, epsrel=1e-13, limit=500)
    errs = [abs(bezier_length(cp, n_nodes=4, n_panels=p, rtol=None) - ref) for p in (1, 2, 4, 8)]
    assert all(b < a for a, b in zip(errs[:-1], errs[1:], strict=True))
    assert errs[-1] / ref < 1e-6


def test_cumulative_length_ends_at_total_and_is_monotone():
    cp = _random_curve(RNG, 4)
    grid = np.linspace(0, 1, 33)
    cum = bezier_cumulative_length(cp, grid)
    assert cum[0] == 0.0
    assert np.all(np.diff(cum) > 0)
    np.testing.assert_allclose(cum[-1], bezier_length(cp), rtol=1e-10)


@pytest.mark.parametrize("degree", [3, 4, 6])
def test_arclength_parameters_give_equal_arc_lengths(degree):
    cp = _random_curve(RNG, degree)
    fractions = np.sort(RNG.uniform(0, 1, 20))
    t = bezier_arclength_parameters(cp, fractions)
    total = float(bezier_length(cp))
    for f, ti in zip(fractions, t, strict=True):
        # reference: adaptive quad of the speed from 0 to t
        ref, _ = quad(
            lambda u: float(np.linalg.norm(bezier_derivative(cp, np.array([u]))[0])),
            0.0, ti, epsabs=0, epsrel=1e-12,
        )
        np.testing.assert_allclose(ref, f * total, rtol=1e-6, atol=1e-6)


def test_gauss_legendre_integrates_polynomial_exactly():
    nodes, weights = gauss_legendre_nodes(5, 3, 0.0, 2.0)
    np.testing.assert_allclose(weights @ nodes**9, 2.0**10 / 10, rtol=1e-12)


@pytest.mark.parametrize("degree", [2, 3, 4, 6])
def test_fit_recovers_exact_curve_free_and_pinned(degree):
    cp = _random_curve(RNG, degree)
    t = np.linspace(0, 1, 40)
    pts = bezier_points(cp, t)
    np.testing.assert_allclose(fit_bezier_segment(pts, t, degree, pin_ends=False), cp, atol=1e-7)
    np.testing.assert_allclose(fit_bezier_segment(pts, t, degree), cp, atol=1e-7)


@pytest.mark.parametrize("degree", [3, 4, 5])
def test_fit_with_tangents_recovers_exact_curve(degree):
    cp = _random_curve(RNG, degree)
    t = np.sort(RNG.uniform(0, 1, 30))
    t[0], t[-1] = 0.0, 1.0
    pts = bezier_points(cp, t)
    t0 = (cp[1] - cp[0]) * 3.7  # any positive scale: only the direction matters
    t1 = cp[-1] - cp[-2]
    got = fit_bezier_segment(pts, t, degree, start_tangent=t0, end_tangent=t1)
    np.testing.assert_allclose(got, cp, atol=1e-7)


def test_fit_pinned_at_given_points_and_tangents_keep_constraints():
    """Noisy samples: the pinned ends and the tangent directions hold exactly."""
    cp = _random_curve(RNG, 4)
    t = np.linspace(0, 1, 50)
    pts = bezier_points(cp, t) + RNG.normal(scale=2.0, size=(50, 3))
    p0, pn = cp[0] + 1.0, cp[-1] - 0.5
    t0 = np.array([1.0, 0.2, 0.1])
    t1 = np.array([0.0, 1.0, 0.3])
    got = fit_bezier_segment(pts, t, 4, start_tangent=t0, end_tangent=t1, start_point=p0,
                             end_point=pn)
    np.testing.assert_allclose(got[0], p0, atol=EXACT)
    np.testing.assert_allclose(got[-1], pn, atol=EXACT)
    np.testing.assert_allclose(np.cross(got[1] - got[0], t0), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.cross(got[-1] - got[-2], t1), 0.0, atol=1e-9)


def test_fit_matches_paper_eq13_power_basis_form():
    """Eq. 13 (power basis [t^4 .. 1] times the 4th-order coefficient matrix) solved by least
    squares gives the same control points as the Bernstein fit without pinned ends."""
    M = np.array([[1, -4, 6, -4, 1], [-4, 12, -12, 4, 0], [6, -12, 6, 0, 0], [-4, 4, 0, 0, 0],
                  [1, 0, 0, 0, 0]], dtype=float)
    t = np.linspace(0, 1, 25)
    T = np.column_stack([t**4, t**3, t**2, t, np.ones_like(t)])
    pts = RNG.normal(size=(25, 3)) * 10
    want = np.linalg.pinv(T @ M) @ pts
    got = fit_bezier_segment(pts, t, 4, pin_ends=False)
    np.testing.assert_allclose(got, want, atol=1e-8)


def test_tangent_parameterization_counts_unknowns_as_paper():
    """3 (n - 1) - 4 unknowns (section II-C): 2 for n = 3, 5 for n = 4, 8 for n = 5."""
    for n, k in ((3, 2), (4, 5), (5, 8)):
        base, basis = tangent_parameterization(n, np.zeros(3), np.ones(3), [1, 0, 0], [0, 1, 0])
        assert base.shape == (n + 1, 3) and basis.shape == (n + 1, 3, k)


def test_bad_inputs():
    cp = _random_curve(RNG, 3)
    t = np.linspace(0, 1, 5)
    with pytest.raises(ValueError, match=r"control_points of shape"):
        bezier_points(np.zeros((4, 2)), t)
    with pytest.raises(ValueError, match="degree n >= 2"):
        bezier_points(np.zeros((2, 3)), t)
    with pytest.raises(ValueError, match="NaN"):
        bezier_points(cp, [0.0, np.nan])
    with pytest.raises(ValueError, match="derivative order"):
        derivative_matrix(3, t, -1)
    with pytest.raises(ValueError, match="integer Bezier degree"):
        bernstein_matrix(2.5, t)
    with pytest.raises(ValueError, match="n_nodes"):
        bezier_length(cp, n_nodes=0)
    with pytest.raises(ValueError, match="rtol > 0"):
        bezier_length(cp, rtol=0.0)
    with pytest.raises(ValueError, match="t of shape"):
        fit_bezier_segment(np.zeros((5, 3)), np.linspace(0, 1, 4), 3)
    with pytest.raises(ValueError, match="both start_tangent and end_tangent"):
        fit_bezier_segment(np.zeros((5, 3)), t, 3, start_tangent=[1, 0, 0])
    with pytest.raises(ValueError, match="pin_ends=True"):
        fit_bezier_segment(np.zeros((5, 3)), t, 3, pin_ends=False, start_tangent=[1, 0, 0],
                           end_tangent=[1, 0, 0])
    with pytest.raises(ValueError, match="degree >= 3"):
        fit_bezier_segment(np.zeros((5, 3)), t, 2, start_tangent=[1, 0, 0],
                           end_tangent=[1, 0, 0])
    with pytest.raises(ValueError, match="non-zero vector"):
        fit_bezier_segment(np.zeros((5, 3)), t, 3, start_tangent=[0, 0, 0],
                           end_tangent=[1, 0, 0])
    with pytest.raises(ValueError, match="at least 5 samples"):
        fit_bezier_segment(np.zeros((3, 3)), np.linspace(0, 1, 3), 4, pin_ends=False)
    with pytest.raises(ValueError, match="strictly increasing"):
        bezier_cumulative_length(cp, [0.0, 0.5, 0.5])
    with pytest.raises(ValueError, match="positive length"):
        bezier_arclength_parameters(np.zeros((4, 3)), [0.5])
