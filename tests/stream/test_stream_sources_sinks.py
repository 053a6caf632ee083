"""Sources (replay, OpenIGTLink EM with PLUS names) and sinks (messages, recorder)."""

from __future__ import annotations

import json
import queue
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cathsense.io import read_em_csv, read_fbg_csv, read_shapes_csv
from cathsense.shape import ShapeEstimate
from cathsense.stream import igtl
from cathsense.stream.engine import StreamEngine, resolve_shape_method
from cathsense.stream.server import IGTLServer
from cathsense.stream.sinks import (
    IGTLNames,
    RecorderSink,
    fbg_header,
    frame_messages,
    pose_from_tangent,
)
from cathsense.stream.sources import (
    EMSample,
    FBGSample,
    IGTLEMSource,
    ReplayFBGSource,
    StreamClock,
    default_em_map,
    parse_em_map,
    parse_plus_name,
)

TIMEOUT = 10.0


@pytest.mark.parametrize(("name", "parts"), [
    ("Sensor0ToTracker", ("Sensor0", "Tracker")),
    ("ToolToTracker", ("Tool", "Tracker")),
    ("StylusTipToStylus", ("StylusTip", "Stylus")),
    ("ProbeToReference", ("Probe", "Reference")),
])
def test_parse_plus_name(name, parts):
    assert parse_plus_name(name) == parts


@pytest.mark.parametrize(
    "name", ["Tracker", "ToTracker", "Sensor0To", "AToBToC", "sensortotracker"])
def test_parse_plus_name_rejects(name):
    with pytest.raises(ValueError, match="PLUS transform name"):
        parse_plus_name(name)


def test_parse_em_map():
    assert parse_em_map("Sensor0=0, Sensor1ToTracker=2,") == {"Sensor0": 0, "Sensor1ToTracker": 2}
    assert default_em_map(2) == {"Sensor0": 0, "Sensor1": 1}
    for bad in ("Sensor0", "=1", "S=x", "", ","):
        with pytest.raises(ValueError, match="NAME=INDEX"):
            parse_em_map(bad)


def test_stream_clock_rejects_bad_speed():
    for speed in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="speed > 0"):
            StreamClock(speed)


def test_replay_source_rejects_bad_recordings():
    clock = StreamClock()
    with pytest.raises(ValueError, match="wavelengths_nm"):
        ReplayFBGSource(np.arange(3.0), np.zeros((2, 4, 5)), clock)
    with pytest.raises(ValueError, match="strictly increasing"):
        ReplayFBGSource(np.array([0.0, 0.0]), np.zeros((2, 4, 5)), clock)


def test_replay_loop_continues_time_and_index():
    clock = StreamClock(speed=1000.0)
    out = []
    stop = threading.Event()
    src = ReplayFBGSource(np.array([0.0, 0.01, 0.02]), np.zeros((3, 4, 5)), clock, loop=True)

    def emit(s):
        out.append(s)
        if len(out) == 7:
            stop.set()

    clock.start(0.0)
    src.run(emit, stop)
    assert [s.index for s in out] == list(range(7))
    np.testing.assert_allclose([s.time_s for s in out], 0.01 * np.arange(7), atol=1e-12)


def test_igtl_em_source_maps_plus_names_and_ignores_the_rest(arc_case):
    """TRANSFORMs Sensor<j>ToTracker become EM samples (position = translation, tangent =
    z column); other names, other reference frames, other types and non-finite matrices are
    ignored and counted."""
    case = arc_case
    got = queue.Queue()
    conn = queue.Queue()
    clock = StreamClock()
    with IGTLServer("127.0.0.1", 0) as server:
        src = IGTLEMSource("127.0.0.1", server.port, clock,
                           {"Sensor0": 0, "Sensor1": 1, "EM2ToTracker": 2},
                           on_connection=conn.put)
        stop = threading.Event()
        th = threading.Thread(target=src.run, args=(got.put, stop))
        th.start()
        try:
            assert conn.get(timeout=TIMEOUT) is True
            assert server.wait_for_clients(1, TIMEOUT)
            mats = [case.transform(0.2, j) for j in range(3)]
            bad = np.full((4, 4), np.nan)
            msgs = [igtl.TransformMessage("Sensor0ToTracker", mats[0], 5.0),
                    igtl.TransformMessage("Sensor1ToReference", mats[1], 5.0),
                    igtl.TransformMessage("Sensor9ToTracker", mats[1], 5.0),
                    igtl.StringMessage("Sensor1ToTracker", "not a pose", 5.0),
                    igtl.TransformMessage("Sensor1ToTracker", bad, 5.0),
                    igtl.TransformMessage("Sensor1ToTracker", mats[1], 5.0),
                    igtl.TransformMessage("EM2ToTracker", mats[2], 5.0)]
            server.broadcast(b"".join(igtl.pack_message(m) for m in msgs))
            samples = [got.get(timeout=TIMEOUT) for _ in range(3)]
        finally:
            stop.set()
            th.join(TIMEOUT)
    assert [s.sensor for s in samples] == [0, 1, 2]
    for s in samples:
        p, d = case.pose(0.2, case.config.tracker.sensor_s_mm[s.sensor])
        np.testing.assert_allclose(s.position_mm, p, atol=1e-4)  # float32 on the wire
        np.testing.assert_allclose(s.tangent, d, atol=1e-6)
        assert abs(np.linalg.norm(s.tangent) - 1) < 1e-12
    assert (src.accepted, src.ignored) == (3, 4)


@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=3, max_size=3),
       st.lists(st.floats(-100, 100, allow_nan=False), min_size=3, max_size=3))
@settings(max_examples=60, deadline=None)
def test_pose_from_tangent_is_a_rotation_taking_ez_to_the_tangent(t, p):
    t = np.array(t)
    if np.linalg.norm(t) < 1e-3:
        t = np.array([0.0, 0.0, -1.0])  # also covers the antiparallel branch
    m = pose_from_tangent(p, t)
    r = m[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    # near-antiparallel tangents lose a little precision in 1 + t_z
    np.testing.assert_allclose(r[:, 2], t / np.linalg.norm(t), atol=1e-8)
    np.testing.assert_array_equal(m[:3, 3], p)
    np.testing.assert_array_equal(m[3], [0, 0, 0, 1])


def test_pose_from_tangent_rejects_zero():
    with pytest.raises(ValueError, match="non-zero tangent"):
        pose_from_tangent(np.zeros(3), np.zeros(3))


class _Contact:
    def __init__(self, s):
        self.in_contact = bool(s)
        self.contacts_s_mm = tuple(s)
        self.e_k = 0.004
        self.status = "ok"


def _frame_with(case, contact=None):
    eng = StreamEngine(case.config, case.reference_nm, shape_fn=resolve_shape_method("emt"),
                       status_interval_s=None)
    s_sensor = case.config.tracker.sensor_s_mm
    for j in range(3):
        p, d = case.pose(0.0, s_sensor[j])
        eng.submit_em(EMSample(0.0, j, p, d))
    eng.submit_fbg(FBGSample(0.01, case.wavelengths([0.01])[0], 0))
    f = eng.step(timeout=0)
    if contact is not None:
        from dataclasses import replace
        f = replace(f, contact=contact)
    return f


def test_frame_messages_content(arc_case):
    case = arc_case
    frame = _frame_with(case, _Contact([200.0, 100.0]))
    msgs = frame_messages(frame, with_contacts=True)
    names = IGTLNames()
    by_name = {m.device_name: m for m in msgs}
    assert [m.type_name for m in msgs] == ["POLYDATA", "TRANSFORM", "TRANSFORM", "POINT",
                                           "STRING"]
    pts = frame.shape.points_mm
    np.testing.assert_array_equal(by_name[names.shape].points, pts)
    assert [c.tolist() for c in by_name[names.shape].lines] == [list(range(len(pts)))]
    np.testing.assert_array_equal(by_name[names.shape].attributes[0].data[:, 0],
                                  frame.shape.s_mm.astype(np.float32))
    tip = by_name[names.tip].matrix
    np.testing.assert_array_equal(tip[:3, 3], pts[-1])
    d = pts[-1] - pts[-2]
    np.testing.assert_allclose(tip[:3, 2], d / np.linalg.norm(d), atol=1e-12)
    np.testing.assert_array_equal(by_name[names.base].matrix[:3, 3], pts[0])
    c = by_name[names.contacts].points
    assert [e.name for e in c] == ["Contact1", "Contact2"]
    for e, sc in zip(c, [200.0, 100.0], strict=True):
        i = np.argmin(np.abs(frame.shape.s_mm - sc))
        assert np.linalg.norm(e.position - pts[i]) < 1.0  # on the shape (1 mm grid)
    rec = json.loads(by_name[names.status].text)
    assert rec == {"frame": 0, "time_s": 0.01, "status": "ok", "em": True, "in_contact": True,
                   "contacts_s_mm": [200.0, 100.0], "e_k": 0.004}


def test_em_less_frame_sends_status_only(arc_case):
    case = arc_case
    eng = StreamEngine(case.config, case.reference_nm, shape_fn=resolve_shape_method("emt"),
                       status_interval_s=None)
    eng.submit_fbg(FBGSample(0.01, case.wavelengths([0.01])[0], 0))
    msgs = frame_messages(eng.step(timeout=0), with_contacts=True)
    assert [m.type_name for m in msgs] == ["STRING"]
    assert json.loads(msgs[0].text)["status"] == "no_em"


def test_recorder_writes_readable_files(arc_case, tmp_path):
    case = arc_case
    rec = RecorderSink(tmp_path / "rec", case.config.fiber, with_contacts=True)
    eng = StreamEngine(case.config, case.reference_nm, shape_fn=resolve_shape_method("emt"),
                       sinks=[rec], status_interval_s=None)
    s_sensor = case.config.tracker.sensor_s_mm
    t_em = [0.0, 0.025]
    for t in t_em:
        for j in range(3):
            p, d = case.pose(t, s_sensor[j])
            eng.submit_em(EMSample(t, j, p, d))
    t_fbg = np.array([0.005, 0.015, 0.025])
    w = case.wavelengths(t_fbg)
    for i, t in enumerate(t_fbg):
        eng.submit_fbg(FBGSample(float(t), w[i], i))
        f = eng.step(timeout=0)
        assert f.status == "ok"
    eng.contact = None
    rec.close()
    fbg = read_fbg_csv(tmp_path / "rec" / "fbg.csv", case.config.fiber)
    np.testing.assert_array_equal(fbg.time_s, t_fbg)
    np.testing.assert_array_equal(fbg.wavelengths_nm, w)
    em = read_em_csv(tmp_path / "rec" / "em.csv", 3)
    assert em.time_s.size == 6
    shapes = read_shapes_csv(tmp_path / "rec" / "shapes.csv")
    assert shapes.n_frames == 3
    frames = [json.loads(x) for x in (tmp_path / "rec" / "frames.jsonl").read_text().split("\n")
              if x]
    assert [r["frame"] for r in frames] == [0, 1, 2]
    assert all(r["latency_ms"] >= 0 for r in frames)
    assert fbg_header(2, 2, first_core=1) == ["time_s", "c1_g1", "c1_g2", "c2_g1", "c2_g2"]
    assert isinstance(f.shape, ShapeEstimate)
