"""Per-frame time of the classic shape method: 39 gratings over 532 mm, 1 mm step, 3 sensors.

Run: ``python benchmarks/bench_classic.py [--frames 1000] [--repeat 5] [--baseline-frames 20]``

Frames: random smooth, twist-free 3D curvature profiles (a different one per frame), the EM
poses at s = 0, 266, 532 mm taken from the exact shape (integrated at 0.1 mm) moved by a
random rigid motion per frame.

Measured (medians; the machine may be shared, so the numbers are pessimistic):

- ``batch``: ``reconstruct_classic_batch`` on ``--frames`` frames per call, time per frame;
- ``single``: ``reconstruct_classic`` one frame per call;
- ``fiber``: ``curvature_from_wavelengths`` on the batch (the step before), per frame.

Baselines in the same run, on the same frames:

- ``per-step``: an unvectorised implementation, one frame at a time: scipy ``CubicSpline``
  built per frame, a Python loop over the 532 steps with one Rodrigues rotation each, then
  ``register_poses``;
- ``solve_ivp``: scipy ``CubicSpline`` per frame, ``solve_ivp`` (RK45, rtol 1e-8) of the
  frame ODE dR/ds = R [omega], dc/ds = R e_z evaluated on the 1 mm grid, ``register_poses``.

The table gives each time per frame and its ratio to ``batch``; the last column is the
largest distance of each method's shape from the batch result (mm), as a sanity check.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from cathsense import FiberLayout
from cathsense.curves import arc_length_grid, integrate_curvature
from cathsense.fiber import bend_strain_from_curvature, curvature_from_wavelengths
from cathsense.registration import register_poses
from cathsense.shape import reconstruct_classic, reconstruct_classic_batch

GRATINGS = np.arange(39) * 14.0
SENSORS = np.array([0.0, 266.0, 532.0])
STEP = 1.0


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    amp = rng.uniform(0.001, 0.006, (n, 1, 2))
    freq = rng.uniform(1 / 150, 1 / 40, (n, 1, 2))
    phase = rng.uniform(0, 2 * np.pi, (n, 1, 2))
    offset = rng.uniform(-0.003, 0.003, (n, 1, 2))

    def curvature(s):
        return amp * np.sin(freq * s[None, :, None] + phase) + offset

    fine = arc_length_grid(0.0, 532.0, 0.1)
    rot = Rotation.random(n, random_state=rng).as_matrix()
    trans = rng.normal(scale=100.0, size=(n, 3))
    truth = integrate_curvature(fine, curvature(fine), base_position=trans, base_rotation=rot)
    idx = np.round(SENSORS / 0.1).astype(int)
    return curvature(GRATINGS), truth.points_mm[:, idx], truth.tangents[:, idx]


def _rodrigues(a):
    th = np.linalg.norm(a)
    if th < 1e-12:
        return np.eye(3)
    k = a / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def per_step_baseline(k, pos, tan):
    """Unvectorised: spline per frame, Python loop over steps, Rodrigues per step."""
    s = arc_length_grid(GRATINGS[0], GRATINGS[-1], STEP)
    kv = CubicSpline(GRATINGS, k, axis=0)(s)
    r = np.eye(3)
    p = np.zeros(3)
    pts = [p]
    rots = [r]
    for j in range(s.size - 1):
        h = s[j + 1] - s[j]
        km = 0.5 * (kv[j] + kv[j + 1])
        p = p + r @ np.array([0.0, 0.0, h]) * 0.5
        r = r @ _rodrigues(h * np.array([-km[1], km[0], 0.0]))
        p = p + r @ np.array([0.0, 0.0, h]) * 0.5
        pts.append(p)
        rots.append(r)
    pts, rots = np.array(pts), np.array(rots)
    idx = np.searchsorted(s, SENSORS)
    t = register_poses(pts[idx], rots[idx, :, 2], pos, tan)
    return t.apply(pts)


def solve_ivp_baseline(k, pos, tan):
    s = arc_length_grid(GRATINGS[0], GRATINGS[-1], STEP)
    spline = CubicSpline(GRATINGS, k, axis=0)

    def rhs(x, y):
        r = y[:9].reshape(3, 3)
        kx, ky = spline(x)
        w = np.array([[0.0, 0.0, kx], [0.0, 0.0, ky], [-kx, -ky, 0.0]])
        return np.concatenate([(r @ w).ravel(), r[:, 2]])

    y0 = np.concatenate([np.eye(3).ravel(), np.zeros(3)])
    sol = solve_ivp(rhs, (s[0], s[-1]), y0, t_eval=s, rtol=1e-8, atol=1e-10)
    pts = sol.y[9:].T
    rots = sol.y[:9].T.reshape(-1, 3, 3)
    idx = np.searchsorted(s, SENSORS)
    t = register_poses(pts[idx], rots[idx, :, 2], pos, tan)
    return t.apply(pts)


def _median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames per batch call")
    ap.add_argument("--repeat", type=int, default=7, help="batch calls (median)")
    ap.add_argument("--single-frames", type=int, default=300, help="frames timed one by one")
    ap.add_argument("--baseline-frames", type=int, default=20, help="frames for baselines")
    args = ap.parse_args(argv)

    k, pos, tan = _frames(args.frames)
    # warm the caches (interpolation matrix, plan) once, as a long recording would
    batch = reconstruct_classic_batch(k, GRATINGS, SENSORS, pos, tan, step_mm=STEP)
    t_batch = _median_time(
        lambda: reconstruct_classic_batch(k, GRATINGS, SENSORS, pos, tan, step_mm=STEP),
        args.repeat) / args.frames

    n_single = min(args.single_frames, args.frames)
    singles = []
    for i in range(n_single):
        t0 = time.perf_counter()
        reconstruct_classic(k[i], GRATINGS, SENSORS, pos[i], tan[i], step_mm=STEP)
        singles.append(time.perf_counter() - t0)
    t_single = float(np.median(singles))

    lay = FiberLayout(core_angles_rad=np.deg2rad([0.0, 120.0, 240.0]), core_radius_mm=0.035,
                      strain_sensitivity=0.78, grating_s_mm=GRATINGS)
    ref = np.full((4, 39), 1550.0)
    eps = bend_strain_from_curvature(k, lay.core_positions_mm)
    wl = ref * (1 + 0.78 * np.concatenate([np.zeros((args.frames, 1, 39)), eps], axis=1))
    t_fiber = _median_time(lambda: curvature_from_wavelengths(wl, ref, lay),
                           args.repeat) / args.frames

    rows = [("batch (reconstruct_classic_batch)", t_batch, 0.0),
            ("single (reconstruct_classic)", t_single,
             float(np.abs(reconstruct_classic(k[0], GRATINGS, SENSORS, pos[0], tan[0]).points_mm
                          - batch.points_mm[0]).max())),
            ("fiber (curvature_from_wavelengths)", t_fiber, float("nan"))]
    nb = min(args.baseline_frames, args.frames)
    for name, fn in (("baseline per-step loop", per_step_baseline),
                     ("baseline solve_ivp", solve_ivp_baseline)):
        times, dev = [], 0.0
        for i in range(nb):
            t0 = time.perf_counter()
            pts = fn(k[i], pos[i], tan[i])
            times.append(time.perf_counter() - t0)
            dev = max(dev, float(np.abs(pts - batch.points_mm[i]).max()))
        rows.append((name, float(np.median(times)), dev))

    print(f"classic shape: {GRATINGS.size} gratings over {GRATINGS[-1]:g} mm, {STEP:g} mm step "
          f"({batch.s_mm.size} points), {SENSORS.size} sensors; batch of {args.frames} frames")
    print(f"{'method':38s} {'ms/frame':>10s} {'frames/s':>10s} {'x batch':>9s} {'max dev mm':>11s}")
    for name, t, dev in rows:
        print(f"{name:38s} {t * 1e3:10.4f} {1.0 / t:10.0f} {t / t_batch:9.1f} {dev:11.2e}")
    print(f"targets: batch <= 0.2 ms/frame -> {'met' if t_batch <= 2e-4 else 'NOT met'}; "
          f"single <= 1 ms -> {'met' if t_single <= 1e-3 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
