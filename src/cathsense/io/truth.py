"""Ground-truth files written by the simulation bench beside its recordings.

Format (documented in docs/simulation.md): a pair of files with a common stem,

- ``<stem>_truth.npz``: the named arrays of :class:`GroundTruth` (``numpy.savez_compressed``);
- ``<stem>_truth.json``: ``{"format": "cathsense-truth", "version": 1, "name": ...,
  "meta": {...}, "arrays": {name: {"shape": [...], "unit": ..., "description": ...}}}``.

Truth is stored per *state* (a distinct static equilibrium of the rod) with ``frame_state``
mapping every FBG frame to its state, so hold phases and static cases are stored once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

__all__ = ["GroundTruth", "read_truth", "truth_paths", "write_truth"]

FORMAT = "cathsense-truth"
VERSION = 1

#: name -> (unit, description); the order is the file's order.
ARRAYS = {
    "fbg_time_s": ("s", "(F,) time of each FBG frame of the recording"),
    "frame_state": ("index", "(F,) state index of each FBG frame"),
    "s_mm": ("mm", "(n_s,) arc lengths of the dense centreline"),
    "points_mm": ("mm", "(n_states, n_s, 3) centreline, tracker frame {em}"),
    "grating_s_mm": ("mm", "(N,) grating arc lengths"),
    "curvature": (
        "1/mm",
        "(n_states, N, 2) curvature (kx, ky) at the gratings in the rod's "
        "untwisted frame: what an ideal twist-free fiber sees",
    ),
    "curvature_fiber": ("1/mm", "(n_states, N, 2) curvature seen by the (twisted) fiber"),
    "twist_rad": ("rad", "(N,) fiber twist at the gratings (fiber frame vs untwisted frame)"),
    "temperature_K": ("K", "(F, N) temperature change from the reference at the gratings"),
    "sensor_s_mm": ("mm", "(m,) EM sensor arc lengths"),
    "sensor_positions_mm": ("mm", "(n_states, m, 3) true sensor positions, {em}"),
    "sensor_rotations": (
        "1",
        "(n_states, m, 3, 3) true sensor frames (columns x, y, z = tangent), {em}",
    ),
    "fiducial_s_mm": ("mm", "(q,) fiducial (marker) arc lengths"),
    "fiducials_mm": ("mm", "(n_states, q, 3) fiducial positions, {em}"),
    "contact_s_mm": ("mm", "(c,) contact arc lengths, distal first"),
    "onset_time_s": ("s", "(c,) time each contact force starts to rise"),
    "contact_forces_N": ("N", "(F, c, 3) contact forces at each FBG frame, world frame"),
    "tendon_tension_N": ("N", "(F, n_tendons) proximal tendon tensions"),
}


def _empty(*shape):
    return field(default_factory=lambda: np.zeros(shape))


@dataclass(frozen=True)
class GroundTruth:
    """Ground truth of one recording. Array meanings and units: :data:`ARRAYS`.

    Empty arrays (size 0) mark quantities a scenario does not have (no contacts, no EM).
    """

    name: str
    fbg_time_s: np.ndarray
    frame_state: np.ndarray
    s_mm: np.ndarray
    points_mm: np.ndarray
    grating_s_mm: np.ndarray
    curvature: np.ndarray
    curvature_fiber: np.ndarray
    twist_rad: np.ndarray
    temperature_K: np.ndarray = _empty(0, 0)
    sensor_s_mm: np.ndarray = _empty(0)
    sensor_positions_mm: np.ndarray = _empty(0, 0, 3)
    sensor_rotations: np.ndarray = _empty(0, 0, 3, 3)
    fiducial_s_mm: np.ndarray = _empty(0)
    fiducials_mm: np.ndarray = _empty(0, 0, 3)
    contact_s_mm: np.ndarray = _empty(0)
    onset_time_s: np.ndarray = _empty(0)
    contact_forces_N: np.ndarray = _empty(0, 0, 3)
    tendon_tension_N: np.ndarray = _empty(0, 0)
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        f = np.asarray(self.fbg_time_s, dtype=np.float64)
        st = np.asarray(self.frame_state, dtype=np.int64)
        pts = np.asarray(self.points_mm, dtype=np.float64)
        if st.shape != f.shape:
            raise ValueError(f"expected frame_state of shape {f.shape}, got {st.shape}")
        if st.size and (st.min() < 0 or st.max() >= pts.shape[0]):
            raise ValueError(
                f"expected frame_state in [0, {pts.shape[0]}), got [{st.min()}, {st.max()}]"
            )
        for name in ARRAYS:
            if name == "frame_state":
                object.__setattr__(self, name, st)
            else:
                object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64))

    @property
    def n_frames(self) -> int:
        return int(self.fbg_time_s.size)

    @property
    def n_states(self) -> int:
        return int(self.points_mm.shape[0])

    def frame_curvature(self) -> np.ndarray:
        """Untwisted-frame curvature at every FBG frame, shape (F, N, 2), 1/mm."""
        return self.curvature[self.frame_state]

    def frame_points(self, frame: int) -> np.ndarray:
        """Dense centreline of one FBG frame, shape (n_s, 3), mm, {em}."""
        return self.points_mm[self.frame_state[frame]]


def truth_paths(stem) -> tuple[Path, Path]:
    """The (npz, json) paths of a truth file from its stem, its npz or its json path."""
    p = Path(stem)
    name = p.name
    for suffix in ("_truth.npz", "_truth.json"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    base = p.with_name(name)
    return base.with_name(name + "_truth.npz"), base.with_name(name + "_truth.json")


def write_truth(stem, truth: GroundTruth) -> tuple[Path, Path]:
    """Write ``<stem>_truth.npz`` and ``<stem>_truth.json``; returns both paths."""
    npz, js = truth_paths(stem)
    arrays = {name: getattr(truth, name) for name in ARRAYS}
    np.savez_compressed(npz, **arrays)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "name": truth.name,
        "arrays_file": npz.name,
        "meta": truth.meta,
        "arrays": {
            name: {"shape": list(arrays[name].shape), "unit": unit, "description": d}
            for name, (unit, d) in ARRAYS.items()
        },
    }
    js.write_text(json.dumps(doc, indent=1, default=_json_default) + "\n")
    return npz, js


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_truth(path) -> GroundTruth:
    """Read a truth file pair from its stem, npz or json path.

    Raises
    ------
    FileNotFoundError
        A file of the pair is missing.
    ValueError
        Not a cathsense truth file, or an array is missing.
    """
    npz, js = truth_paths(path)
    for p in (npz, js):
        if not p.exists():
            raise FileNotFoundError(f"ground-truth file not found: {p}")
    doc = json.loads(js.read_text())
    if doc.get("format") != FORMAT:
        raise ValueError(f"{js}: expected format {FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("version") != VERSION:
        raise ValueError(f"{js}: expected version {VERSION}, got {doc.get('version')!r}")
    with np.load(npz) as data:
        missing = [n for n in ARRAYS if n not in data.files]
        if missing:
            raise ValueError(f"{npz}: expected arrays {missing} (missing)")
        arrays = {n: data[n] for n in ARRAYS}
    known = {f.name for f in fields(GroundTruth)}
    kwargs = {k: v for k, v in arrays.items() if k in known}
    return GroundTruth(name=doc.get("name", ""), meta=doc.get("meta", {}), **kwargs)
