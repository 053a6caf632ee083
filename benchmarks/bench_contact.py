"""Per-frame time of contact detection, localization and force (issue 11 item 6).

38 gratings, 2,100 free-space training frames (a synthetic tendon-driven catheter sweep over a
2-D actuation workspace, plus noise), two stiffness sections. Measured in the same run:

- the full streaming pipeline, ``open_localizer("proposed", model).update`` (38 kNN models,
  E_k, e_k, the joint segment matches, the contact GLRT, per-grating consistency, k_act, the
  joint segmentation of the external moment with its BIC, the shape-based forces), on
  contact frames, wall clock
  and CPU time of this process (``time.process_time``, less sensitive to other jobs) in a
  further pass; and the CPU time in the wall row's own passes (best of the repeats, as the
  wall row: the two CPU rows differ when another job's burst hits the single pass);
- the same pipeline on the NumPy references of its compiled kernels (the slow path,
  ``with numpy_reference():``), whose contacts the fast path must reproduce (exit code 1
  otherwise: the same detections and contact counts, locations to 1e-9 mm, forces to 1e-9
  relative);
- the same pipeline in batch (``localize_frames``, 32 frames per block), per frame;
- the 38 single-grating kNN models alone (``FreeSpaceModel.predict`` on one frame): the
  compiled search pruned by a grid of cells per grating (the pipeline's), the cKDTree over
  all gratings (its reference) and the vectorised brute force;
- the baseline: 38 scikit-learn ``KNeighborsRegressor`` models (same k and weighting), each
  queried with its own grating's input, one frame at a time.

Run: ``python benchmarks/bench_contact.py [--frames 200] [--repeats 3]``. Prints medians (ms)
and the ratios against the scikit-learn baseline, each with the load average when it was
measured. Timings on a loaded machine are pessimistic.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from cathsense.contact import (
    FreeSpaceModel,
    calibrate_model,
    localize_frames,
    open_localizer,
    train_free_space_model,
)
from cathsense.contact._kernels import numpy_reference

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


def _median_ms(fn, items, repeats, cpu=None):
    """Median wall time per call (ms), the best of ``repeats`` passes; with a list ``cpu``,
    the median CPU time of this process per call in the same passes, best of them, is
    appended to it (the timer calls lie outside the wall clock's window)."""
    best = []
    best_cpu = []
    for _ in range(repeats):
        times = []
        cpu_times = []
        for x in items:
            c0 = time.process_time()
            t0 = time.perf_counter()
            fn(x)
            t1 = time.perf_counter()
            cpu_times.append(time.process_time() - c0)
            times.append(t1 - t0)
        best.append(np.median(times))
        best_cpu.append(np.median(cpu_times))
    if cpu is not None:
        cpu.append(1e3 * float(np.min(best_cpu)))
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
    model: FreeSpaceModel = train_free_space_model(train, s, np.deg2rad([0, 120, 240]),
                                                   bending_stiffness_n_mm2=[1.2e4, 6e3],
                                                   section_start_s_mm=[0.0, 40.0])
    model = calibrate_model(model)
    print(f"training + calibration ({N_TRAIN} frames, {N_GRATINGS} gratings): "
          f"{time.perf_counter() - t0:.2f} s")
    frames = _catheter(np.random.default_rng(1), args.frames, s, contacts=True)

    loc = open_localizer("proposed", model)
    loc.update(frames[0])  # compile (or load the compiled kernels from numba's cache)
    loads = {}
    same_passes = []
    pipeline = _median_ms(loc.update, frames, args.repeats, cpu=same_passes)
    loads["pipeline"] = _load()
    cpu_ms = _median_cpu_ms(loc.update, frames)
    loads["cpu"] = _load()
    # the stream equals the batch (the same kernel), frame by frame
    loc.reset()
    stream = [loc.update(f) for f in frames]
    t0 = time.perf_counter()
    batch = localize_frames("proposed", model, frames)
    batch_ms = 1e3 * (time.perf_counter() - t0) / len(frames)
    loads["batch"] = _load()
    same = stream == batch.estimates()
    # the slow path: the NumPy references of the compiled kernels
    with numpy_reference():
        slow = open_localizer("proposed", model)
        slow_ms = _median_ms(slow.update, frames, 1)
        loads["slow"] = _load()
        slow_cpu_ms = _median_cpu_ms(slow.update, frames)
        slow.reset()
        reference = [slow.update(f) for f in frames]
    agrees_with_slow = _same_contacts(stream, reference)
    grid = _median_ms(lambda f: model.predict(f[None]), frames, args.repeats)
    loads["grid"] = _load()
    with numpy_reference():
        tree = _median_ms(lambda f: model.predict(f[None], backend="kdtree"), frames,
                          args.repeats)
    loads["tree"] = _load()
    brute = _median_ms(lambda f: model.predict(f[None], backend="brute"), frames, args.repeats)
    loads["brute"] = _load()

    from sklearn.neighbors import KNeighborsRegressor

    flat = train.reshape(N_TRAIN, -1)
    regs = [KNeighborsRegressor(n_neighbors=model.k, weights=model.weighting).fit(train[:, i],
                                                                                  flat)
            for i in range(N_GRATINGS)]

    def sklearn_frame(f):
        return [regs[i].predict(f[i][None]) for i in range(N_GRATINGS)]

    sk = _median_ms(sklearn_frame, frames[: max(20, args.frames // 4)], args.repeats)
    loads["sk"] = _load()
    # the answers agree
    ours, _ = model.predict(frames[:1])
    ref = np.stack([r.reshape(N_GRATINGS, 2) for r in sklearn_frame(frames[0])])
    agree = float(np.abs(ours[0] - ref).max())

    print(f"{'per frame (median of ' + str(args.frames) + ' frames)':<58} {'ms':>8} "
          f"{'x faster than sklearn':>22} {'load':>5}")
    rows = [("full pipeline, stream (open_localizer(...).update)", pipeline, "pipeline"),
            ("full pipeline, stream, CPU time of this process", cpu_ms, "cpu"),
            ("  the same, in the wall row's passes (best of repeats)", same_passes[0],
             "pipeline"),
            ("full pipeline, batch (localize_frames), per frame", batch_ms, "batch"),
            ("slow path: stream on the NumPy references", slow_ms, "slow"),
            ("slow path, CPU time of this process", slow_cpu_ms, "slow"),
            ("38 kNN models, compiled, a grid of cells per grating", grid, "grid"),
            ("38 kNN models, one cKDTree over all gratings", tree, "tree"),
            ("38 kNN models, vectorised brute force", brute, "brute"),
            ("baseline: 38 sklearn KNeighborsRegressor", sk, "sk")]
    for name, ms, key in rows:
        print(f"{name:<58} {ms:8.3f} {sk / ms:22.1f} {loads[key]:5.1f}")
    print(f"full pipeline: {1e3 / pipeline:.0f} frames/s streaming (CPU: {1e3 / cpu_ms:.0f}), "
          f"{1e3 / batch_ms:.0f} frames/s batch (target >= 1000, median <= 1 ms); "
          f"stream == batch: {same}; same contacts as the slow path: {agrees_with_slow}; "
          f"max |ours - sklearn| = {agree:.1e} 1/mm; load average (1 min) {_load():.1f}")
    return 0 if same and agrees_with_slow and agree < 1e-12 else 1


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def _median_cpu_ms(fn, items):
    """Median CPU time of this process per call (ms)."""
    cpu = []
    for x in items:
        c0 = time.process_time()
        fn(x)
        cpu.append(time.process_time() - c0)
    return 1e3 * float(np.median(cpu))


def _same_contacts(fast, slow) -> bool:
    """The same detections, statuses and contact counts; locations to 1e-9 mm, forces to 1e-9
    relative (the kernels add in another order than their references)."""
    for a, b in zip(fast, slow, strict=True):
        if (a.in_contact, a.status, len(a.contacts_s_mm)) != (b.in_contact, b.status,
                                                              len(b.contacts_s_mm)):
            return False
        if not np.allclose(a.contacts_s_mm, b.contacts_s_mm, rtol=0, atol=1e-9):
            return False
        if not np.allclose(a.contacts_force_n, b.contacts_force_n, rtol=1e-9, atol=0):
            return False
    return True


if __name__ == "__main__":
    raise SystemExit(main())
