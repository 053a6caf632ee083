"""``--record x.mcap`` (stream/mcap_sink.py): what the sink writes, read back with the MCAP
readers of io/mcap.py (which use the mcap reader and the ROS 2 decoder)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from cathsense.io.mcap import TOPIC_STATUS, read_em_mcap, read_fbg_mcap, read_shapes_mcap  # noqa: E402
from cathsense.layout import FiberLayout  # noqa: E402
from cathsense.shape.types import ShapeEstimate  # noqa: E402
from cathsense.stream.frames import StreamFrame  # noqa: E402
from cathsense.stream.mcap_sink import McapRecorderSink  # noqa: E402
from cathsense.stream.sources import EMSample, FBGSample  # noqa: E402

LAYOUT = FiberLayout(core_angles_rad=np.deg2rad([0.0, 120.0, 240.0]), core_radius_mm=0.035,
                     strain_sensitivity=0.78, grating_s_mm=np.arange(5) * 14.0)


def _frame(i, rng, shape=True):
    s = np.arange(0.0, 57.0, 1.0)
    est = ShapeEstimate(s_mm=s, points_mm=rng.normal(size=(s.size, 3)), method="classic",
                        sigma_mm=np.full(s.size, 0.5)) if shape else None
    return StreamFrame(index=i, sample=FBGSample(time_s=1.0 + 0.01 * i,
                                                 wavelengths_nm=1550.0 + rng.normal(
                                                     scale=1e-3, size=(4, 5)), index=i),
                       t_enter=time.monotonic(), curvature=np.zeros((5, 2)),
                       sensor_positions_mm=np.zeros((2, 3)), sensor_tangents=np.zeros((2, 3)),
                       sensor_valid=np.ones(2, bool), shape=est, contact=None,
                       status="ok" if shape else "no_em")


def test_frames_and_em_samples_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "live.mcap"
    sink = McapRecorderSink(path, LAYOUT)
    frames = [_frame(i, rng, shape=i != 1) for i in range(3)]
    t = np.array([1.0, 1.0, 1.02])
    for k in range(3):
        sink.em(EMSample(time_s=t[k], sensor=k % 2, position_mm=np.array([1.0, 2.0, k]),
                         tangent=np.array([0.0, 0.0, 1.0])))
    sink.em(EMSample(time_s=1.03, sensor=0, position_mm=np.full(3, np.nan),
                     tangent=np.full(3, np.nan), missing=True))
    for f in frames:  # as the engine does: every received sample, then its frame
        sink.fbg(f.sample)
        sink.publish(f)
    sink.close()
    assert (sink.written, sink.dropped, sink.errors) == (9, 0, 0)
    fbg = read_fbg_mcap(path, LAYOUT)
    np.testing.assert_array_equal(fbg.wavelengths_nm,
                                  np.stack([f.sample.wavelengths_nm for f in frames]))
    em = read_em_mcap(path, 2)
    np.testing.assert_array_equal(em.sensor, [0, 1, 0])
    assert em.quaternions is None  # tangents only: 5-DOF
    shapes = read_shapes_mcap(path)
    assert [t for t, _ in shapes] == [1.0, 1.02]
    np.testing.assert_allclose(shapes[1][1].points_mm, frames[2].shape.points_mm, atol=1e-12)
    np.testing.assert_array_equal(shapes[0][1].info["sigma_mm"], 0.5)
    with path.open("rb") as fh:
        status = [json.loads(d.data) for _, _, _, d in make_reader(
            fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[TOPIC_STATUS])]
    assert [s["status"] for s in status] == ["ok", "no_em", "ok"]
    assert all("latency_ms" in s for s in status)


def test_inputs_only_and_negative_times_counted(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "rec.mcap"
    sink = McapRecorderSink(path, LAYOUT, inputs_only=True)
    sink.fbg(FBGSample(time_s=-0.5, wavelengths_nm=np.full((4, 5), 1550.0), index=0))
    sink.fbg(_frame(0, rng).sample)
    sink.close()
    assert sink.errors == 1 and sink.written == 1
    assert read_fbg_mcap(path, LAYOUT).n_frames == 1
    assert read_shapes_mcap(path) == []


def test_stream_record_mcap_cli(tmp_path):
    """``cathsense stream --record x.mcap`` (replay), then the file read back: with a reference
    it holds the inputs, shapes and status; without (record-only) the inputs."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "cli"))
    from cathsense.cli import main

    bench_sim = __import__("real_bench_sim")
    BENCH, SENSOR_S_MM = bench_sim.LAYOUT, bench_sim.SENSOR_S_MM
    Bench, write_fiber_toml = bench_sim.Bench, bench_sim.write_fiber_toml

    bench = Bench(3)
    cfg = write_fiber_toml(tmp_path / "cat.toml")
    raw_fbg, raw_em = bench.moving(tmp_path, "moving", duration_s=1.0)
    out = tmp_path / "raw.mcap"
    assert main(["stream", "--config", str(cfg), "--fbg", str(raw_fbg), "--emt", str(raw_em),
                 "--record", str(out), "--speed", "20"]) == 0
    fbg = read_fbg_mcap(out, BENCH)
    assert fbg.n_frames == 100 and read_shapes_mcap(out) == []
    assert read_em_mcap(out, 3).time_s.size > 100
    ref, _ = bench.still(tmp_path, "still", 0.0, duration_s=0.5)
    with cfg.open("a") as fh:
        fh.write("\n[tracker]\nsensor_s_mm = [" + ", ".join(map(str, SENSOR_S_MM)) + "]\n")
    live = tmp_path / "live.mcap"
    assert main(["stream", "--config", str(cfg), "--reference", str(ref), "--fbg", str(out),
                 "--emt", str(out), "--method", "classic", "--record", str(live),
                 "--port", "0", "--speed", "5", "--status-interval", "0",
                 "--max-lag-s", "10"]) == 0  # no frame dropped, whatever the machine's load
    shapes = read_shapes_mcap(live)
    # no policy drops with --max-lag-s 10: 99 of the 100 frames are shaped on any load
    assert len(shapes) >= fbg.n_frames - 1 and {e.method for _, e in shapes} == {"classic"}
