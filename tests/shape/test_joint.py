"""The joint EM + FBG estimator on synthetic shapes with known twist, gain, offsets and pose.

Ground truth: a smooth random curvature (untwisted frame) at 39 gratings, integrated on a
0.25 mm grid with :func:`cathsense.curves.integrate_curvature`; the fiber reports it rotated by
-psi(s) and divided by the gain (docs/conventions.md); the EM sensors sit at their nominal arc
length plus a mounting offset; a random rigid motion maps the shape into {em}.
"""

import numpy as np
import pytest

from cathsense.curves import integrate_curvature
from cathsense.curves.interpolation import interpolation_matrix
from cathsense.registration.rigid import DEFAULT_LEVER_FRACTION
from cathsense.shape import reconstruct_classic
from cathsense.shape.joint import JointOptions, JointSolver, reconstruct_joint
from cathsense.shape.methods import (
    JOINT,
    get_shape_method,
    open_solver,
    reconstruct_frames,
)
from cathsense.status import STATUS_INCONSISTENT, STATUS_NO_EM, STATUS_OK

G = 14.0 * np.arange(39)
SENSORS = np.array([0.0, 266.0, 532.0])
FINE_MM = 0.25


def synthetic(seed=0, *, twist=(0.6, 0.3), gain=1.02, offsets=(0.0, 1.5, 0.0), sp=0.0,
              st_deg=0.0, n_frames=1, drift=0.0, sensors=SENSORS):
    """Frames (curvature (N, 2), positions (m, 3), tangents (m, 3), truth (533, 3) at 1 mm)."""
    rng = np.random.default_rng(seed)
    fine = np.arange(0.0, G[-1] + FINE_MM / 2, FINE_MM)
    amp = rng.uniform(0.004, 0.012, 4)
    fr = rng.uniform(1.0, 3.0, 4)
    ph = rng.uniform(0, 2 * np.pi, 4)
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    trans = rng.normal(0, 100, 3)
    u = G / G[-1]
    psi = twist[0] * u + twist[1] * u * u
    frames = []
    for f in range(n_frames):
        a = amp * (1 + drift * f)
        k_true = np.stack([
            a[0] * np.sin(fr[0] * 2 * np.pi * u + ph[0]) + a[1] * np.sin(fr[1] * 5 * u + ph[1]),
            a[2] * np.cos(fr[2] * 2 * np.pi * u + ph[2]) + a[3] * np.cos(fr[3] * 4 * u + ph[3]),
        ], axis=1)
        curve = integrate_curvature(fine, interpolation_matrix(G, fine) @ k_true)
        c, s = np.cos(psi), np.sin(psi)
        kf = np.stack([c * k_true[:, 0] + s * k_true[:, 1],
                       -s * k_true[:, 0] + c * k_true[:, 1]], axis=1) / gain
        at = np.clip(np.round((sensors + np.asarray(offsets)) / FINE_MM).astype(int), 0,
                     fine.size - 1)
        pos = curve.points_mm[at] @ rot.T + trans + rng.normal(0, sp, (len(sensors), 3))
        tan = curve.tangents[at] @ rot.T + rng.normal(0, np.deg2rad(st_deg), (len(sensors), 3))
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        frames.append((kf, pos, tan, curve.points_mm[::4] @ rot.T + trans))
    return frames


def _err(est, truth):
    return np.linalg.norm(est.points_mm - truth, axis=1)


def test_recovers_known_twist_gain_and_offset():
    """Noise-free data (tight sigmas so that the priors do not pull): the low-order twist,
    the gain and the middle sensor's 1.5 mm mounting offset come back."""
    kf, pos, tan, truth = synthetic(0)[0]
    est = reconstruct_joint(kf, G, SENSORS, pos, tan, position_sigma_mm=0.05,
                            tangent_sigma_deg=0.03)
    assert est.status == STATUS_OK and est.method == JOINT
    assert est.info["model"] == "low"
    u = est.s_mm / G[-1]
    np.testing.assert_allclose(est.info["twist_rad"], 0.6 * u + 0.3 * u * u, atol=np.deg2rad(0.5))
    assert abs(est.info["gain"] - 1.02) < 1e-3
    np.testing.assert_allclose(est.info["sensor_offset_mm"], [0.0, 1.5, 0.0], atol=0.05)
    assert _err(est, truth).max() < 0.05


def test_planar_shape_with_localized_twist_is_read_off_the_fiber():
    """A planar shape (curvature about one axis, changing sign) under a twist of 80 deg over
    100 mm: the planar hypothesis wins, its twist (from the fiber's bending-plane angle) is the
    true one, and the shape is far better than the best twist model's."""
    rng = np.random.default_rng(11)
    fine = np.arange(0.0, G[-1] + FINE_MM / 2, FINE_MM)
    u = G / G[-1]
    k_true = np.stack([0.012 * np.sin(2.5 * np.pi * u + 0.3), np.zeros_like(u)], axis=1)
    curve = integrate_curvature(fine, interpolation_matrix(G, fine) @ k_true)
    x = np.clip((u - 0.45) / 0.2, 0.0, 1.0)
    psi = np.deg2rad(80.0) * x * x * (3 - 2 * x)
    c, s = np.cos(psi), np.sin(psi)
    kf = np.stack([c * k_true[:, 0] + s * k_true[:, 1], -s * k_true[:, 0] + c * k_true[:, 1]],
                  axis=1)
    at = np.round(SENSORS / FINE_MM).astype(int)
    pos = curve.points_mm[at] + rng.normal(0, 0.3, (3, 3))
    tan = curve.tangents[at] + rng.normal(0, np.deg2rad(0.2), (3, 3))
    truth = curve.points_mm[::4]
    est = reconstruct_joint(kf, G, SENSORS, pos, tan)
    rich = reconstruct_joint(kf, G, SENSORS, pos, tan, model="rich")
    assert est.info["model"] == "planar"
    bent = np.abs(np.interp(est.s_mm, G, k_true[:, 0])) > 0.004
    np.testing.assert_allclose(est.info["twist_rad"][bent], np.interp(est.s_mm, G, psi)[bent],
                               atol=np.deg2rad(2.0))
    assert _err(est, truth).mean() < 0.5 * _err(rich, truth).mean()
    assert _err(est, truth).mean() < 0.5


def test_twist_recovery_beats_classic_under_noise():
    """With the bench's EM noise the twist still comes back within a few degrees, and the
    shape is far better than the classic method's (which cannot see the 52 deg of twist)."""
    kf, pos, tan, truth = synthetic(1, sp=0.3, st_deg=0.2)[0]
    est = reconstruct_joint(kf, G, SENSORS, pos, tan)
    classic = reconstruct_classic(kf, G, SENSORS, pos, tan)
    assert abs(np.rad2deg(est.info["twist_rad"][-1]) - np.rad2deg(0.9)) < 3.0
    assert _err(est, truth).mean() < 1.0 < 5.0 < _err(classic, truth).mean()


def test_vanishing_em_weights_equal_classic():
    """EM sigmas x 1e6 (tangent sigma matched to the classic method's lever): the priors hold
    twist 0 and gain 1 and the pose is the classic weighted registration (fit integrated on
    the classic method's 1 mm grid, so that the registered points are the same)."""
    kf, pos, tan, _ = synthetic(2, sp=0.3, st_deg=0.2)[0]
    lever = DEFAULT_LEVER_FRACTION * float(np.mean(np.diff(SENSORS)))
    big = 1e6
    est = reconstruct_joint(kf, G, SENSORS, pos, tan, position_sigma_mm=big,
                            tangent_sigma_deg=float(np.rad2deg(big / lever)), fit_step_mm=1.0)
    classic = reconstruct_classic(kf, G, SENSORS, pos, tan)
    np.testing.assert_array_equal(est.s_mm, classic.s_mm)
    np.testing.assert_allclose(est.points_mm, classic.points_mm, rtol=0, atol=1e-6)
    assert abs(est.info["gain"] - 1.0) < 1e-9


def test_vanishing_fiber_weight_interpolates_em_poses():
    """A fiber 20 % off in gain beyond its prior: with fiber_weight -> 0 the curvature
    correction is free and the shape passes through every EM pose."""
    kf, pos, tan, _ = synthetic(0)[0]
    kw = dict(correction_knots=8, model="low", fit_step_mm=1.0)  # fit grid = output grid
    trusted = reconstruct_joint(0.8 * kf, G, SENSORS, pos, tan, **kw)
    free = reconstruct_joint(0.8 * kf, G, SENSORS, pos, tan, fiber_weight=1e-4, **kw)
    assert trusted.info["sensor_consistency"].max() > 0.2
    assert free.info["sensor_consistency"].max() < 1e-2  # < 5 um at sigma 0.5 mm
    at = np.searchsorted(free.s_mm, SENSORS)
    np.testing.assert_allclose(free.points_mm[at], pos, atol=0.01)


def test_displaced_sensor_is_inconsistent_and_ignored():
    """The middle sensor bumped 10 mm off the catheter: the frame is 'inconsistent' (that
    sensor's z is the outlier), and away from it (> 150 mm) the shape stays within 2x of its
    undisturbed error."""
    kf, pos, tan, truth = synthetic(1, sp=0.3, st_deg=0.2)[0]
    clean = reconstruct_joint(kf, G, SENSORS, pos, tan)
    bumped = pos.copy()
    side = np.cross(tan[1], [0.0, 0.0, 1.0])
    bumped[1] += 10.0 * side / np.linalg.norm(side)
    est = reconstruct_joint(kf, G, SENSORS, bumped, tan)
    assert clean.status == STATUS_OK
    assert est.status == STATUS_INCONSISTENT
    z = est.info["sensor_consistency"]
    assert int(np.argmax(z)) == 1 and z[1] > JointOptions().consistency_threshold
    far = np.abs(est.s_mm - SENSORS[1]) > 150.0
    assert _err(est, truth)[far].mean() <= 2.0 * _err(clean, truth)[far].mean()


@pytest.mark.parametrize("bumped", [0, 1, 2, 3])
def test_any_displaced_sensor_of_four_is_found(bumped):
    """Four sensors: whichever one is bumped 10 mm sideways is named the outlier, the frame is
    'inconsistent', and away from it the shape stays within 2x of its undisturbed error."""
    sensors = np.array([0.0, 177.0, 355.0, 532.0])
    kf, pos, tan, truth = synthetic(1, sp=0.3, st_deg=0.2, sensors=sensors,
                                    offsets=(0.0, 1.5, 0.0, 0.0))[0]
    clean = reconstruct_joint(kf, G, sensors, pos, tan)
    moved = pos.copy()
    side = np.cross(tan[bumped], [0.0, 0.0, 1.0])
    moved[bumped] += 10.0 * side / np.linalg.norm(side)
    est = reconstruct_joint(kf, G, sensors, moved, tan)
    assert clean.status == STATUS_OK
    assert est.status == STATUS_INCONSISTENT and est.info["outlier_sensor"] == bumped
    far = np.abs(est.s_mm - sensors[bumped]) > 150.0
    assert _err(est, truth)[far].mean() <= 2.0 * _err(clean, truth)[far].mean()


def test_model_reduction_drops_only_unsupported_blocks(monkeypatch):
    """Savage-Dickey reduction over every subset of the blocks it may drop: with no twist, no
    gain error and no mounting offsets in the data the twist and offsets are dropped (the
    default blocks, REDUCE_BLOCKS) and, once the gain is among the blocks, the gain too (gain
    exactly 1: the classic shape with the fit's registration); a real 2 % gain and a 1.5 mm
    offset are kept either way."""
    from cathsense.shape.joint import api

    flat = synthetic(7, twist=(0.0, 0.0), gain=1.0, offsets=(0.0, 0.0, 0.0), sp=0.3,
                     st_deg=0.2)[0][:3]
    real = synthetic(7, twist=(0.0, 0.0), gain=1.02, offsets=(0.0, 1.5, 0.0), sp=0.05,
                     st_deg=0.03)[0][:3]
    assert api.REDUCE_BLOCKS == ("twist", "offsets")
    est = reconstruct_joint(*flat[:1], G, SENSORS, *flat[1:])
    assert est.info["model"] in ("none", "planar")
    np.testing.assert_array_equal(est.info["sensor_offset_mm"], 0.0)
    assert est.info["gain"] != 1.0
    monkeypatch.setattr(api, "REDUCE_BLOCKS", ("twist", "gain", "offsets"))
    est = reconstruct_joint(*flat[:1], G, SENSORS, *flat[1:])
    assert est.info["gain"] == 1.0
    np.testing.assert_array_equal(est.info["sensor_offset_mm"], 0.0)
    kept = reconstruct_joint(*real[:1], G, SENSORS, *real[1:], position_sigma_mm=0.05,
                             tangent_sigma_deg=0.03)
    assert abs(kept.info["gain"] - 1.02) < 2e-3
    assert abs(kept.info["sensor_offset_mm"][1] - 1.5) < 0.2


def test_warm_and_cold_starts_agree_on_a_recording():
    """A slowly changing shape over 8 frames: the warm-started solver gives the shapes of a
    global start on every frame."""
    frames = synthetic(3, sp=0.3, st_deg=0.2, n_frames=8, drift=0.03)
    solver = JointSolver(G, SENSORS)
    starts = []
    for kf, pos, tan, _ in frames:
        warm = solver.solve(kf, pos, tan)
        cold = reconstruct_joint(kf, G, SENSORS, pos, tan)
        starts.append(warm.info["start"])
        np.testing.assert_allclose(warm.points_mm, cold.points_mm, rtol=0, atol=0.02)
    assert starts[0] == "cold" and set(starts[1:]) == {"warm"}


def test_offsets_off_converges_warm_and_cold_alike():
    """offset_bound_mm = 0 (no sensor offsets) holds the offsets at 0 as fixed parameters:
    warm-started fits converge in a few iterations to the global start's shapes (clipping
    each step to a bound of 0 stalled them: up to 0.17 mm apart here, 40-95 iterations)."""
    frames = synthetic(3, sp=0.3, st_deg=0.2, n_frames=8, drift=0.03, offsets=(0.0, 0.0, 0.0))
    solver = JointSolver(G, SENSORS, offset_bound_mm=0.0)
    for kf, pos, tan, _ in frames:
        warm = solver.solve(kf, pos, tan)
        cold = reconstruct_joint(kf, G, SENSORS, pos, tan, offset_bound_mm=0.0)
        np.testing.assert_array_equal(warm.info["sensor_offset_mm"], 0.0)
        assert warm.info["n_iter"] <= 10
        np.testing.assert_allclose(warm.points_mm, cold.points_mm, rtol=0, atol=0.01)


def test_results_are_deterministic():
    kf, pos, tan, _ = synthetic(4, sp=0.3, st_deg=0.2)[0]
    a = reconstruct_joint(kf, G, SENSORS, pos, tan)
    b = reconstruct_joint(kf, G, SENSORS, pos, tan)
    np.testing.assert_array_equal(a.points_mm, b.points_mm)
    np.testing.assert_array_equal(a.sigma_mm, b.sigma_mm)


def test_sigma_matches_the_spread_over_noise():
    """The 1-sigma uncertainty (sqrt of the trace of each point's covariance) matches the
    RMS error over 24 noise draws within a factor 1.6 (the priors are not the truth)."""
    errs, sig = [], []
    for seed in range(24):
        rng_frames = synthetic(5, sp=0.0)[0]
        kf, pos0, tan0, truth = rng_frames
        rng = np.random.default_rng(100 + seed)
        pos = pos0 + rng.normal(0, 0.5, pos0.shape)
        tan = tan0 + rng.normal(0, np.deg2rad(0.3), tan0.shape)
        est = reconstruct_joint(kf, G, SENSORS, pos, tan / np.linalg.norm(tan, axis=1)[:, None])
        errs.append(_err(est, truth) ** 2)
        sig.append(est.sigma_mm ** 2)
    rms = np.sqrt(np.mean(errs))
    sigma = np.sqrt(np.mean(sig))
    assert sigma / 1.6 < rms < 1.6 * sigma
    assert est.sigma_mm.shape == est.s_mm.shape and np.all(est.sigma_mm > 0)


def test_registry_solver_and_invalid_frames():
    """open_solver('joint') is the JointSolver; reconstruct_frames gives no_em on an invalid
    frame, and the solver's results equal the registry's."""
    frames = synthetic(6, sp=0.3, st_deg=0.2, n_frames=3, drift=0.02)
    k = np.stack([f[0] for f in frames])
    pos = np.stack([f[1] for f in frames])
    tan = np.stack([f[2] for f in frames])
    spec = get_shape_method(JOINT)
    assert spec.stateful and spec.has_sigma
    assert spec.defaults() == {name: getattr(JointOptions(), name) for name in spec.defaults()}
    solver = open_solver(JOINT, G, SENSORS)
    assert isinstance(solver, JointSolver)
    ests = reconstruct_frames(JOINT, k, G, SENSORS, pos, tan,
                              valid=np.array([True, False, True]))
    assert ests[1].status == STATUS_NO_EM
    one = [solver.solve(k[i], pos[i], tan[i]) for i in (0, 2)]
    np.testing.assert_allclose(ests[2].points_mm, one[1].points_mm, atol=1e-9)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"twist_knots": 4}, "twist_knots >= 6"),
    ({"robust": "l1"}, "robust in"),
    ({"model": "spline"}, "model in"),
    ({"position_sigma_mm": 0.0}, "position_sigma_mm"),
    ({"correction_knots": 2}, "correction_knots 0 or >= 4"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        JointSolver(G, SENSORS, **kwargs)


def test_bad_inputs():
    kf, pos, tan, _ = synthetic(0)[0]
    with pytest.raises(ValueError, match="at least 2 EM sensors"):
        JointSolver(G, [100.0])
    with pytest.raises(ValueError, match="outside the gratings' range"):
        JointSolver(G, [0.0, G[-1] + 0.3 * (G[-1] - G[0])])
    solver = JointSolver(G, SENSORS)
    with pytest.raises(ValueError, match="curvature"):
        solver.solve(kf[:, :1], pos, tan)
    with pytest.raises(ValueError, match="non-zero tangents"):
        solver.solve(kf, pos, np.zeros_like(tan))
    with pytest.raises(ValueError, match="positions_mm"):
        solver.solve(kf, pos[:2], tan)


def test_straight_catheter_is_well_defined(recwarn):
    """A straight catheter (zero curvature, sensors on a line: twist and the roll about the
    axis unobservable): a straight line through the sensors, finite uncertainty, no warning."""
    pos = np.stack([np.zeros(3), np.zeros(3), SENSORS], axis=1) + [5.0, -3.0, 10.0]
    tan = np.tile([0.0, 0.0, 1.0], (3, 1))
    solver = JointSolver(G, SENSORS)
    for _ in range(2):
        est = solver.solve(np.zeros((G.size, 2)), pos, tan)
        np.testing.assert_allclose(est.points_mm[:, :2], [[5.0, -3.0]] * est.s_mm.size,
                                   atol=1e-6)
        assert np.all(np.isfinite(est.sigma_mm)) and est.status == STATUS_OK
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


def test_previous_winner_is_refitted_after_one_lost_frame():
    """The warm recheck schedule skips a hypothesis that lost by strong evidence, but not the
    previous frame's winner on the frame after it first loses: on this reporting-bench draw
    (planar-3 seed 2, 55 deg, planar-3-3, no EM errors) the planar hypothesis loses frames 2
    and 4 to noise in the twist read off the fiber; skipped for 8 frames it left the low
    model (0.54 mm, bezier 0.30). Warm and per-frame global starts now pick the same models."""
    from cathsense.experiments.shape_sweep import bench_scenario, polyline_distances
    from cathsense.fiber import curvature_from_wavelengths
    from cathsense.tracker import em_poses_at

    sc = bench_scenario("planar-3", seed=2, twist_deg=55.0, duration_s=0.2)
    fiber, tracker = sc.config.fiber, sc.config.tracker
    case = next(c for c in sc.cases if c.name == "planar-3-3")
    poses = em_poses_at(case.fbg_time_s, case.em_time_s, case.em_sensor,
                        case.em_positions_mm, case.em_tangents, tracker.n_sensors)
    frames = np.flatnonzero(poses.valid)[:10]
    k = curvature_from_wavelengths(case.wavelengths_nm[frames], sc.reference_nm, fiber)
    pos, tan = poses.positions_mm[frames], poses.tangents[frames]
    g, s = fiber.grating_s_mm, tracker.sensor_s_mm
    warm_solver, cold_solver = JointSolver(g, s), JointSolver(g, s)
    warm_models, cold_models, errs = [], [], []
    for i in range(frames.size):
        warm = warm_solver.solve(k[i], pos[i], tan[i])
        cold_solver.reset()
        cold = cold_solver.solve(k[i], pos[i], tan[i])
        warm_models.append(warm.info["model"])
        cold_models.append(cold.info["model"])
        errs.append(polyline_distances(case.truth_points_mm, warm.points_mm).mean())
    assert warm_models == cold_models
    assert warm_models.count("planar") >= 8
    assert np.mean(errs) < 0.35  # 0.30 (bezier 0.30); 0.54 with the planar model skipped
