"""Per-frame time of contact detection and localization (issue 5 item 12).

38 gratings, 2,100 free-space training frames (a synthetic tendon-driven catheter sweep over a
2-D actuation workspace, plus noise). Measured in the same run:

- the full streaming pipeline, ``ContactLocalizer.update`` (38 kNN models, E_k, e_k, the joint
  segment matches, distal contact, k_act, k_ext, segmentation), on contact frames;
- the 38 single-grating kNN models alone (``FreeSpaceModel.predict`` on one frame), with the
  per-grating cKDTree backend and the vectorised brute force;
- the baseline: 38 scikit-learn ``KNeighborsRegressor`` models (same k and weighting), each
  queried with its own grating's input, one frame at a time.

Run: ``python benchmarks/bench_contact.py [--frames 200] [--repeats 3]``. Prints medians (ms)
and the ratios against the scikit-learn baseline. Timings on a loaded machine are pessimistic.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cathsense.contact import (
    ContactLocalizer,
    FreeSpaceModel,
    calibrate_model,
    train_free_space_model,
)

N_GRATINGS = 38
N_TRAIN = 2100


def _catheter(rng, n_frames, s, contacts=False):
    """Tendon-driven curvature: two actuation angles (a 3-D workspace), friction decay."""
    t = np.arange(n_frames) / n_frames
    amp = 0.008 * np.abs(np.sin(2 * np.pi * 3 * t)) + 1e-4
    ang = 2 * np.pi * t * 1.7
    decay = np.exp(-0.006 * (400.0 - s))
    k = (amp[:, None] * decay[None])[..., None] * np.stack([np.cos(ang), np.sin(ang)], -1)[:, None]
    if contacts:
        s_c = rng.uniform(100, 340, n_frames)
        k = k + (2e-5 * np.clip(s_c[:, None] - s[None], 0, None))[..., None] * np.array([1, 0])
    return k + rng.normal(0, 2e-5, k.shape)


def _median_ms(fn, items, repeats):
    best = []
    for _ in range(repeats):
        times = []
        for x in items:
            t0 = time.perf_counter()
            fn(x)
            times.append(time.perf_counter() - t0)
        best.append(np.median(times))
    return 1e3 * float(np.min(best))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    rng = np.random.default_rng(0)
    s = np.arange(N_GRATINGS) * 10.0
    train = _catheter(rng, N_TRAIN, s)
    t0 = time.perf_counter()
    model: FreeSpaceModel = train_free_space_model(train, s, np.deg2rad([0, 120, 240]))
    model = calibrate_model(model)
    print(f"training + calibration ({N_TRAIN} frames, {N_GRATINGS} gratings): "
          f"{time.perf_counter() - t0:.2f} s")
    frames = _catheter(np.random.default_rng(1), args.frames, s, contacts=True)

    loc = ContactLocalizer(model)
    pipeline = _median_ms(loc.update, frames, args.repeats)
    tree = _median_ms(lambda f: model.predict(f[None], backend="kdtree"), frames, args.repeats)
    brute = _median_ms(lambda f: model.predict(f[None], backend="brute"), frames, args.repeats)

    from sklearn.neighbors import KNeighborsRegressor

    flat = train.reshape(N_TRAIN, -1)
    regs = [KNeighborsRegressor(n_neighbors=model.k, weights=model.weighting).fit(train[:, i],
                                                                                  flat)
            for i in range(N_GRATINGS)]

    def sklearn_frame(f):
        return [regs[i].predict(f[i][None]) for i in range(N_GRATINGS)]

    sk = _median_ms(sklearn_frame, frames[: max(20, args.frames // 4)], args.repeats)
    # the answers agree
    ours, _ = model.predict(frames[:1])
    ref = np.stack([r.reshape(N_GRATINGS, 2) for r in sklearn_frame(frames[0])])
    agree = float(np.abs(ours[0] - ref).max())

    print(f"{'per frame (median of ' + str(args.frames) + ' frames)':<52} {'ms':>8} "
          f"{'x faster than sklearn':>22}")
    rows = [("full pipeline, ContactLocalizer.update", pipeline),
            ("38 kNN models, one cKDTree over all gratings", tree),
            ("38 kNN models, vectorised brute force", brute),
            ("baseline: 38 sklearn KNeighborsRegressor", sk)]
    for name, ms in rows:
        print(f"{name:<52} {ms:8.3f} {sk / ms:22.1f}")
    print(f"full pipeline: {1e3 / pipeline:.0f} frames/s (target >= 200, median <= 5 ms); "
          f"max |ours - sklearn| = {agree:.1e} 1/mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
