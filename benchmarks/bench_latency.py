"""Latency of the real-time pipeline: FBG sample entering the engine -> its POLYDATA leaving
the socket, as seen by a loopback OpenIGTLink receiver.

FBG replayed at 100 Hz (39 gratings, 3 EM sensors replayed at 40 Hz) on a synthetic arc whose
curvature varies in time; the engine publishes through its OpenIGTLink server; a receiver
thread on loopback stamps each POLYDATA's arrival (time.monotonic, same clock as the engine's
entry stamp). Reported per method: median/p50, p99, max, and the ratio against the baseline
measured in the same run (the classic "traditional" method). ``fusion:2`` runs fusion in two
worker processes (``StreamEngine(workers=2)``, ``cathsense stream --workers 2``).

    python benchmarks/bench_latency.py [--seconds 20] [--methods fusion:2,fusion,traditional]
"""

from __future__ import annotations

import argparse
import socket
import threading
import time

import numpy as np

from cathsense.fiber import bend_strain_from_curvature
from cathsense.layout import CatheterConfig, FiberLayout, TrackerLayout
from cathsense.stream import igtl
from cathsense.stream.engine import StreamEngine, resolve_shape_method
from cathsense.stream.server import IGTLServer
from cathsense.stream.sinks import IGTLSink
from cathsense.stream.sources import ReplayEMSource, ReplayFBGSource, StreamClock

FBG_HZ = 100.0
EM_HZ = 40.0


def make_arc(n_gratings=39, spacing_mm=14.0):
    """Synthetic arc (as tests/stream/conftest.py): kappa(t) in the x-z plane."""
    lay = FiberLayout(np.deg2rad([0.0, 120.0, 240.0]), 0.035, 0.78,
                      np.arange(n_gratings) * spacing_mm)
    length = lay.grating_s_mm[-1]
    cfg = CatheterConfig(lay, TrackerLayout(np.array([0.0, length / 2, length])))
    ref = 1530.0 + np.random.default_rng(3).uniform(0, 30, size=(lay.n_cores, n_gratings))

    def kappa(t):
        return 2e-3 * (1.0 + 0.3 * np.sin(2 * np.pi * 0.5 * np.asarray(t, dtype=float)))

    def wavelengths(t):
        k = np.zeros((t.size, n_gratings, 2))
        k[:, :, 0] = kappa(t)[:, None]
        eps = bend_strain_from_curvature(k, lay.core_positions_mm)
        w = np.repeat(ref[None], t.size, axis=0)
        w[:, 1:] = ref[1:] * (1 + lay.strain_sensitivity * eps)
        return w

    def em(t_end):
        s = cfg.tracker.sensor_s_mm
        t = np.repeat(np.arange(0.0, t_end, 1.0 / EM_HZ), s.size)
        j = np.tile(np.arange(s.size), t.size // s.size)
        ks = kappa(t) * s[j]
        k = kappa(t)
        p = np.stack([(1 - np.cos(ks)) / k, 0 * ks, np.sin(ks) / k], axis=-1)
        d = np.stack([np.sin(ks), 0 * ks, np.cos(ks)], axis=-1)
        return t, j, p, d

    return cfg, ref, wavelengths, em


class EntryLog:
    """Sink recording when each frame's sample entered the engine."""

    def __init__(self):
        self.t_enter = {}

    def publish(self, frame):
        self.t_enter[frame.sample.index] = frame.t_enter


def run_method(method: str, seconds: float, workers: int = 0):
    cfg, ref, wavelengths, em = make_arc()
    n = int(seconds * FBG_HZ)
    t = np.arange(n) / FBG_HZ
    w = wavelengths(t)
    te, se, pe, de = em(seconds + 0.1)
    arrivals = {}
    with IGTLServer("127.0.0.1", 0) as server:
        sock = socket.create_connection(("127.0.0.1", server.port))
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        assert server.wait_for_clients(1, 10)
        offset = 1.7e9  # header timestamp = offset + time_s

        def receive():
            reader = igtl.MessageReader()
            while True:
                data = sock.recv(1 << 20)
                now = time.monotonic()
                if not data:
                    return
                for m in reader.feed(data):
                    if isinstance(m, igtl.PolyDataMessage):
                        arrivals[int(round((m.timestamp_s - offset) * FBG_HZ))] = now

        rx = threading.Thread(target=receive, daemon=True)
        rx.start()
        log = EntryLog()
        clock = StreamClock(1.0, 0.0)
        eng = StreamEngine(cfg, ref, shape_fn=resolve_shape_method(method),
                           sinks=[log, IGTLSink(server, epoch_offset_s=offset)],
                           status_interval_s=None, workers=workers)
        eng.start_workers()
        clock.start(0.0)
        c = eng.run(ReplayFBGSource(t, w, clock), [ReplayEMSource(te, se, pe, de, clock)])
    rx.join(10)
    sock.close()
    lat = np.array([arrivals[i] - log.t_enter[i] for i in arrivals if i in log.t_enter]) * 1e3
    return c, lat


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="replay length per method")
    ap.add_argument("--methods", default="fusion:2,fusion,traditional",
                    help="comma-separated METHOD[:WORKERS]; the last one is the baseline")
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    results = {}
    for m in methods:
        name, _, workers = m.partition(":")
        c, lat = run_method(name, args.seconds, int(workers or 0))
        results[m] = lat
        print(f"{m:12s} frames {c.processed:5d} dropped {c.dropped:3d} em-less {c.em_less:3d} | "
              f"socket latency p50 {np.median(lat):6.2f} ms  p99 {np.percentile(lat, 99):6.2f} ms"
              f"  max {lat.max():6.2f} ms (n={lat.size}) | engine p50 {c.latency_p50_ms:6.2f} "
              f"p99 {c.latency_p99_ms:6.2f} ms", flush=True)
    base = methods[-1]
    for m in methods[:-1]:
        print(f"ratio {m}/{base}: p50 {np.median(results[m]) / np.median(results[base]):.2f}  "
              f"p99 {np.percentile(results[m], 99) / np.percentile(results[base], 99):.2f}")
    for m, lat in results.items():
        if m.startswith("fusion"):
            p99 = np.percentile(lat, 99)
            print(f"{m} p99 {p99:.2f} ms: {'meets' if p99 <= 20 else 'MISSES'} the 20 ms target")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
