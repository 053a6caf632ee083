"""Stream sinks: publish frames over OpenIGTLink, record inputs and results to files.

A sink has ``publish(frame)`` (one :class:`~cathsense.stream.frames.StreamFrame`), optionally
``em(sample)`` (each EM input sample) and ``close()``.

OpenIGTLink messages per frame (:func:`frame_messages`; device names in :class:`IGTLNames`):

- ``CatheterShape`` POLYDATA: one polyline through the centreline points (tracker frame,
  mm), point scalars ``s_mm`` and, for a method that estimates it (``joint``), ``sigma_mm``
  (1-sigma position uncertainty of each point, mm). Sent only for frames with a shape (not
  EM-less ones).
- ``CatheterTipToTracker`` / ``CatheterToTracker`` TRANSFORM: the tip and base poses
  (z axis = the tangent at the tip/base; x, y the minimal rotation from the tracker's z,
  since twist is not observable). Sent with the shape.
- ``CatheterContacts`` POINT: one element per contact (name ``Contact1`` distal first),
  positions on the shape at the contact arc lengths. Sent when a contact model is used.
- ``CatheterStatus`` STRING: a JSON object ``{"frame", "time_s", "status", "em",
  "masked_gratings", "in_contact", "contacts_s_mm", "e_k"}``, plus ``"contacts_force_n"``
  (N, aligned with ``contacts_s_mm``) when the contact model estimates forces. Sent for every
  frame.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cathsense.stream import igtl
from cathsense.stream._background import QueuedWriter

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IGTLNames:
    """OpenIGTLink device names (at most 20 ASCII characters each)."""

    shape: str = "CatheterShape"
    tip: str = "CatheterTipToTracker"
    base: str = "CatheterToTracker"
    contacts: str = "CatheterContacts"
    status: str = "CatheterStatus"


def pose_from_tangent(position_mm, tangent) -> np.ndarray:
    """4x4 pose with origin ``position_mm`` and z axis ``tangent`` (minimal rotation from
    e_z; the x, y axes are then a consistent but arbitrary choice: twist is unobservable).

    Parameters
    ----------
    position_mm : ndarray, shape (3,), mm, tracker frame {em}
    tangent : ndarray, shape (3,), non-zero
    """
    z = np.asarray(tangent, dtype=np.float64)
    if z.shape != (3,):
        z = z.reshape(3)
    z0, z1, z2 = float(z[0]), float(z[1]), float(z[2])
    n = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    if not n > 0:
        raise ValueError(f"expected a non-zero tangent, got {z}")
    z0, z1, z2 = z0 / n, z1 / n, z2 / n
    # half-angle quaternion of the minimal rotation e_z -> z: (1 + e_z.z, e_z x z), normalised
    # (scalar arithmetic: this runs twice per published frame)
    qw, qx, qy = 1.0 + z2, -z1, z0
    qn = math.sqrt(qw * qw + qx * qx + qy * qy)
    if qn > 1e-12:
        w, x, y, zz = qw / qn, qx / qn, qy / qn, 0.0
    else:  # antiparallel: pi about x
        w, x, y, zz = 0.0, 1.0, 0.0, 0.0
    m = np.array([
        [1 - 2 * (y * y + zz * zz), 2 * (x * y - zz * w), 2 * (x * zz + y * w), 0.0],
        [2 * (x * y + zz * w), 1 - 2 * (x * x + zz * zz), 2 * (y * zz - x * w), 0.0],
        [2 * (x * zz - y * w), 2 * (y * zz + x * w), 1 - 2 * (x * x + y * y), 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ])
    m[:3, 3] = position_mm
    return m


def _end_tangent(points: np.ndarray, end: int) -> np.ndarray:
    if end == 0:
        d = points[1] - points[0]
    else:
        d = points[-1] - points[-2]
    return d


def status_record(frame) -> dict:
    """The JSON-ready status of one frame (the STRING message and the recorder's log)."""
    c = frame.contact
    rec = {"frame": frame.index, "time_s": frame.time_s, "status": frame.status,
           "em": frame.em_valid,
           "masked_gratings": int(np.isnan(frame.curvature).any(axis=1).sum())}
    if c is not None:
        e_k = float(c.e_k)
        rec.update(in_contact=bool(c.in_contact),
                   contacts_s_mm=[float(s) for s in c.contacts_s_mm],
                   e_k=e_k if math.isfinite(e_k) else None)
        forces = getattr(c, "contacts_force_n", ())
        if len(forces):
            rec["contacts_force_n"] = [float(f) for f in forces]
    return rec


def frame_messages(frame, names: IGTLNames = IGTLNames(), *, timestamp_s: float = 0.0,
                   with_contacts: bool = False) -> list:
    """The OpenIGTLink messages of one frame (see the module docstring)."""
    out = []
    shape = frame.shape
    if shape is not None and len(shape.points_mm) >= 2:
        pts = np.asarray(shape.points_mm)
        scalars = {"s_mm": shape.s_mm}
        sigma = getattr(shape, "sigma_mm", None)
        if sigma is not None and len(sigma) == len(pts) and np.isfinite(sigma).all():
            scalars["sigma_mm"] = sigma
        out.append(igtl.polyline_message(names.shape, pts, timestamp_s=timestamp_s,
                                         point_scalars=scalars))
        out.append(igtl.TransformMessage(
            names.tip, pose_from_tangent(pts[-1], _end_tangent(pts, -1)), timestamp_s))
        out.append(igtl.TransformMessage(
            names.base, pose_from_tangent(pts[0], _end_tangent(pts, 0)), timestamp_s))
    if with_contacts and frame.contact is not None:
        elems = []
        if shape is not None and frame.contact.contacts_s_mm:
            s = np.asarray(shape.s_mm)
            pts = np.asarray(shape.points_mm)
            for i, sc in enumerate(frame.contact.contacts_s_mm):
                p = np.array([np.interp(sc, s, pts[:, k]) for k in range(3)])
                elems.append(igtl.PointElement(f"Contact{i + 1}", p, group="Contact",
                                               rgba=(255, 40, 0, 255), radius=2.0,
                                               owner=names.shape))
        out.append(igtl.PointMessage(names.contacts, tuple(elems), timestamp_s))
    out.append(igtl.StringMessage(names.status, json.dumps(status_record(frame)), timestamp_s))
    return out


class IGTLSink:
    """Publishes frames to an :class:`~cathsense.stream.server.IGTLServer`.

    Header timestamps are ``epoch_offset_s + frame.time_s`` (``epoch_offset_s`` maps the
    stream clock to seconds since 1970; default: ``time.time()`` at construction minus
    ``stream_time_now_s``).
    """

    def __init__(self, server, names: IGTLNames = IGTLNames(), *, with_contacts: bool = False,
                 epoch_offset_s: float | None = None, stream_time_now_s: float = 0.0):
        self.server = server
        self.names = names
        self.with_contacts = with_contacts
        self.epoch_offset_s = (time.time() - stream_time_now_s if epoch_offset_s is None
                               else float(epoch_offset_s))
        self.frames = 0
        igtl.use_compiled_crc()  # the POLYDATA's CRC compiled, loaded before the stream starts

    def publish(self, frame) -> None:
        ts = max(self.epoch_offset_s + frame.time_s, 0.0) or time.time()
        msgs = frame_messages(frame, self.names, timestamp_s=ts,
                              with_contacts=self.with_contacts)
        self.server.broadcast(b"".join(igtl.pack_message(m, timestamp_s=ts) for m in msgs))
        self.frames += 1

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------- recorder
class RecorderSink(QueuedWriter):
    """Writes the stream's inputs and results to ``out_dir``, through the io writers.

    Files: ``fbg.csv`` (every FBG sample received, also those the drop policy skips,
    :class:`cathsense.io.FBGCsvWriter`; a lost peak is written as an empty cell, which the
    readers return as NaN: docs/formats.md), ``em.csv``
    (EM poses received, :class:`cathsense.io.EMCsvWriter`, tangent columns; missing-pose
    reports are not poses and are not written), ``shapes.csv``
    (:class:`cathsense.io.ShapesCsvWriter`; with ``sigma_mm`` its uncertainty column, for a
    method whose estimates have one), ``contacts.jsonl`` (when a contact model is
    used, :class:`cathsense.io.ContactsJsonlWriter`) and ``frames.jsonl`` (one status record
    per frame, see :func:`status_record`, plus ``latency_ms``). With ``inputs_only`` (record-only
    streaming) just ``fbg.csv`` and ``em.csv``. Writing happens on a background thread fed by a
    bounded queue (:class:`~cathsense.stream._background.QueuedWriter`: drops and rejected
    rows counted, never stalling the engine). The io writers flush each row;
    ``frames.jsonl`` is flushed whenever the queue runs empty.
    """

    def __init__(self, out_dir, layout, *, with_contacts: bool = False,
                 inputs_only: bool = False, sigma_mm: bool = False,
                 queue_size: int = 100_000):
        from cathsense.io import ContactsJsonlWriter, EMCsvWriter, FBGCsvWriter, ShapesCsvWriter

        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._fbg = FBGCsvWriter(self.out_dir / "fbg.csv", layout)
        self._em = EMCsvWriter(self.out_dir / "em.csv")
        self._frames = self._shapes = self._contacts = None
        if not inputs_only:
            self._frames = (self.out_dir / "frames.jsonl").open("w", encoding="utf-8")
            self._shapes = ShapesCsvWriter(self.out_dir / "shapes.csv", sigma_mm=sigma_mm)
            if with_contacts:
                self._contacts = ContactsJsonlWriter(self.out_dir / "contacts.jsonl")
        super().__init__(queue_size=queue_size, name="recorder")

    def _writers(self):
        out = [self._fbg, self._em, self._frames, self._shapes, self._contacts]
        return [w for w in out if w is not None]

    def write_item(self, kind: str, obj, t_pub: float) -> None:
        if kind == "em":
            self._em.write(obj.time_s, obj.sensor, obj.position_mm, obj.tangent)
        elif kind == "fbg":
            self._fbg.write(obj.time_s, obj.wavelengths_nm)
        else:
            self._write_frame(obj, t_pub)

    def on_idle(self) -> None:
        if self._frames is not None:
            self._frames.flush()

    def _write_frame(self, frame, t_pub: float) -> None:
        """One frame into each file; a row one writer rejects (e.g. an infinite wavelength)
        costs that row only, not the frame's other records."""
        rec = status_record(frame)
        rec["latency_ms"] = round(1e3 * (t_pub - frame.t_enter), 3)
        self._frames.write(json.dumps(rec) + "\n")
        if frame.shape is not None:
            self._shapes.write(frame.time_s, frame.shape)
        if self._contacts is not None and frame.contact is not None:
            c = frame.contact
            self._contacts.write(frame.time_s, bool(c.in_contact), float(c.e_k),
                                 list(c.contacts_s_mm), status=c.status, frame=frame.index)

    def close_files(self) -> None:
        for w in self._writers():
            w.close()
