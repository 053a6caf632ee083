"""Read and write the FBG and EM tracker recordings of CONVENTIONS.md (CSV).

Readers are strict: any defect raises a :class:`RecordingError` (a ``ValueError``) with a
one-line message naming the file, the row (1-based line of the file, the header is line 1),
the column, what was expected and what was found. With ``skip_bad_rows=True`` a bad row is
skipped instead, and the recording lists every skipped row's line and reason in ``skipped``;
nothing is dropped silently, and a recording with no good row left is still an error.

Speed: the body is parsed in one bulk call (:func:`numpy.loadtxt`); only when that fails, or
the bulk values contain NaN/inf, are the rows diagnosed one by one to find the culprit.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cathsense.layout import FiberLayout
from cathsense.tracker import tangent_from_quaternion

__all__ = [
    "EMRecording",
    "FBGRecording",
    "RecordingError",
    "read_em_csv",
    "read_fbg_csv",
    "read_reference",
    "write_em_csv",
    "write_fbg_csv",
]

#: A unit quaternion or tangent whose norm is within this of 1 is normalised; beyond, rejected.
UNIT_NORM_TOL = 1e-3
_FBG_COLUMN = re.compile(r"^c(\d+)_g(\d+)$")
_EM_BASE = ("time_s", "sensor", "x", "y", "z")
_EM_TANGENT = ("tx", "ty", "tz")
_EM_QUATERNION = ("qw", "qx", "qy", "qz")
#: Float format for written files: 17 significant digits round-trips float64 exactly.
_FLOAT_FMT = "%.17g"


class RecordingError(ValueError):
    """A recording file is invalid.

    Attributes
    ----------
    path : str
        The file.
    row : int or None
        1-based line of the file (the header is line 1), or ``None`` for file-level errors.
    column : str or None
        Column name at fault, or ``None``.
    """

    def __init__(self, path, row: int | None, column: str | None, message: str):
        self.path = str(path)
        self.row = row
        self.column = column
        self.reason = message
        super().__init__(_where(self.path, row, column) + message)


def _where(path: str, row: int | None, column: str | None) -> str:
    parts = [path]
    if row is not None:
        parts.append(f"line {row}")
    if column is not None:
        parts.append(f"column {column!r}")
    return ", ".join(parts) + ": "


@dataclass(frozen=True)
class FBGRecording:
    """An FBG interrogator recording (or a reference recording).

    Attributes
    ----------
    time_s : ndarray, shape (n_frames,), s
        Sample times, strictly increasing.
    wavelengths_nm : ndarray, shape (n_frames, n_cores, n_gratings), nm
        Core order as in the layout: index 0 is the central core when there is one.
    path : str
        The file read.
    skipped_rows : int
        Number of rows skipped by ``skip_bad_rows``.
    skipped : tuple of str
        One entry per skipped row: ``"line 12, column 'c1_g3': expected ..., got ..."``.
    """

    time_s: np.ndarray
    wavelengths_nm: np.ndarray
    path: str
    skipped_rows: int = 0
    skipped: tuple[str, ...] = ()

    @property
    def n_frames(self) -> int:
        return int(self.time_s.size)


@dataclass(frozen=True)
class EMRecording:
    """An EM tracker recording: one row per sensor sample.

    Attributes
    ----------
    time_s : ndarray, shape (n,), s
        Sample times, non-decreasing per sensor (sensors may interleave freely).
    sensor : ndarray, shape (n,), int
        0-based sensor index into ``tracker.sensor_s_mm``.
    positions_mm : ndarray, shape (n, 3), mm, tracker frame {em}
    tangents : ndarray, shape (n, 3), unit, tracker frame {em}
        Given, or computed from the quaternions as t = R e_z.
    quaternions : ndarray, shape (n, 4), (qw, qx, qy, qz), or None
        Unit quaternions (normalised on reading) when the file gave them.
    path : str
    skipped_rows : int
    skipped : tuple of str
        As in :class:`FBGRecording`.
    """

    time_s: np.ndarray
    sensor: np.ndarray
    positions_mm: np.ndarray
    tangents: np.ndarray
    quaternions: np.ndarray | None
    path: str
    skipped_rows: int = 0
    skipped: tuple[str, ...] = ()


# ----------------------------------------------------------------------------------------------
# Generic table parsing


@dataclass
class _Table:
    """The parsed body of a CSV file, before domain checks."""

    path: str
    columns: list[str]
    lines: np.ndarray  # (n_rows,) 1-based file line of each data row
    values: np.ndarray  # (n_rows, n_cols) float64, NaN where a row is bad
    bad: dict  # row index -> (column or None, reason)


def _read_text(path) -> tuple[str, str]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: recording file not found")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise RecordingError(p, None, None, f"expected UTF-8 text, got {exc.reason}") from exc
    return str(p), text


def _split_fields(line: str) -> list[str]:
    if '"' in line:
        return [f.strip() for f in next(csv.reader([line], skipinitialspace=True))]
    return [f.strip() for f in line.split(",")]


def _parse_float(token: str) -> float | None:
    """Strict float parsing matching numpy.loadtxt (no digit separators); None when invalid."""
    if not token or "_" in token:
        return None
    try:
        return float(token)
    except ValueError:
        return None


def _read_table(path, what: str, first_column: str) -> tuple[str, list[str], int, list]:
    """Read a CSV file: returns path, header names, header line, and data (line, text) pairs."""
    path, text = _read_text(path)
    lines = text.splitlines()
    header_idx = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if header_idx is None:
        raise RecordingError(
            path, None, None, f"expected a {what} CSV with a header line, got an empty file"
        )
    names = _split_fields(lines[header_idx])
    header_line = header_idx + 1
    if all(_parse_float(n) is not None for n in names):
        raise RecordingError(
            path,
            header_line,
            None,
            f"expected a header line starting with {first_column!r}, got numeric data "
            f"(the header is missing)",
        )
    seen: dict[str, int] = {}
    for name in names:
        if name in seen:
            raise RecordingError(
                path, header_line, name, "expected unique column names, got a duplicate"
            )
        if not name:
            raise RecordingError(
                path,
                header_line,
                None,
                f"expected a column name at position {len(seen) + 1}, got an empty field",
            )
        seen[name] = 1
    body = [
        (i + 1, ln)
        for i, ln in enumerate(lines[header_idx + 1 :], start=header_idx + 1)
        if ln.strip()
    ]
    if not body:
        raise RecordingError(
            path, None, None, "expected at least one data row after the header, got none"
        )
    return path, names, header_line, body


def _bulk_parse(texts: list[str], n_cols: int) -> np.ndarray | None:
    """All rows at once with numpy.loadtxt, or None if any row is malformed."""
    try:
        values = np.loadtxt(
            texts, delimiter=",", comments=None, quotechar='"', dtype=np.float64, ndmin=2
        )
    except ValueError:
        return None
    return values if values.shape[1] == n_cols else None


#: Rows per block when a bulk parse failed: good blocks stay bulk, bad ones go row by row.
_DIAGNOSE_BLOCK_ROWS = 256


def _parse_body(path: str, columns: list[str], body: list) -> _Table:
    """Bulk-parse the data rows; diagnose row by row only the blocks that need it."""
    n_cols = len(columns)
    lines = np.fromiter((ln for ln, _ in body), dtype=np.int64, count=len(body))
    texts = [t for _, t in body]
    values = _bulk_parse(texts, n_cols)
    bad: dict[int, tuple[str | None, str]] = {}
    if values is None:
        values = np.full((len(body), n_cols), np.nan)
        for a in range(0, len(texts), _DIAGNOSE_BLOCK_ROWS):
            b = min(a + _DIAGNOSE_BLOCK_ROWS, len(texts))
            block = _bulk_parse(texts[a:b], n_cols)
            if block is not None:
                values[a:b] = block
                continue
            for r in range(a, b):
                fields = _split_fields(texts[r])
                if len(fields) != n_cols:
                    bad[r] = (None, f"expected {n_cols} fields as in the header, got {len(fields)}")
                    continue
                for c, tok in enumerate(fields):
                    v = _parse_float(tok)
                    if v is None:
                        bad[r] = (columns[c], f"expected a number, got {tok!r}")
                        break
                    values[r, c] = v
    finite = np.isfinite(values)
    for r in np.flatnonzero(~finite.all(axis=1)):
        r = int(r)
        if r in bad:
            continue
        c = int(np.flatnonzero(~finite[r])[0])
        bad[r] = (columns[c], f"expected a finite number, got {float(values[r, c])!r}")
    return _Table(path, columns, lines, values, bad)


def _finish(table: _Table, skip_bad_rows: bool, extra_bad: dict) -> tuple[np.ndarray, list]:
    """Merge the row problems; raise on the first one, or return the kept-row mask.

    Returns the mask of kept rows and the skipped rows as (line, message) pairs.
    """
    bad = {**extra_bad, **table.bad}  # parse problems take precedence on a row
    if bad and not skip_bad_rows:
        r = min(bad)
        column, reason = bad[r]
        raise RecordingError(table.path, int(table.lines[r]), column, reason)
    keep = np.ones(table.lines.size, dtype=bool)
    if bad:
        keep[list(bad)] = False
    skipped = [(int(table.lines[r]), _skip_note(int(table.lines[r]), *bad[r])) for r in bad]
    return keep, skipped


def _skip_note(line: int, column: str | None, reason: str) -> str:
    return _where("", line, column)[2:] + reason


def _time_order(time: np.ndarray, keep: np.ndarray, *, strict: bool, label: str) -> list:
    """Rows whose time goes backwards relative to the rows kept before them.

    A row is kept iff its time exceeds (or, non-strict, equals or exceeds) the running maximum
    of the earlier kept rows; dropping such a row never changes that maximum, so the test is
    vectorised with ``np.maximum.accumulate``. Returns (row index, reason) pairs.
    """
    idx = np.flatnonzero(keep)
    t = time[idx]
    prev_max = np.concatenate([[-np.inf], np.maximum.accumulate(t)[:-1]])
    back = (t <= prev_max) if strict else (t < prev_max)
    word = "strictly increasing" if strict else "non-decreasing"
    return [
        (
            int(idx[j]),
            f"expected {word} time{label}, got {float(t[j])!r} after {float(prev_max[j])!r}",
        )
        for j in np.flatnonzero(back)
    ]


def _apply_time_problems(table: _Table, problems: list, skip: bool, keep, skipped):
    """Raise on the first time-order problem, or drop those rows and note them."""
    if not problems:
        return keep, skipped
    problems = sorted(problems)
    if not skip:
        r, reason = problems[0]
        raise RecordingError(table.path, int(table.lines[r]), "time_s", reason)
    keep = keep.copy()
    keep[[r for r, _ in problems]] = False
    skipped = skipped + [
        (int(table.lines[r]), _skip_note(int(table.lines[r]), "time_s", m)) for r, m in problems
    ]
    return keep, skipped


def _notes(skipped: list) -> tuple[str, ...]:
    return tuple(note for _, note in sorted(skipped))


def _nonempty(table: _Table, keep: np.ndarray, skipped) -> None:
    if not keep.any():
        raise RecordingError(
            table.path,
            None,
            None,
            f"expected at least one good data row, got none after skipping {len(skipped)} bad rows",
        )


# ----------------------------------------------------------------------------------------------
# FBG


def _core_numbers(layout: FiberLayout) -> list[int]:
    """Core numbers used in column names: 0..K with a central core, else 1..K."""
    first = 0 if layout.has_central_core else 1
    return list(range(first, first + layout.n_cores))


def _fbg_column_map(
    path: str, names: list[str], header_line: int, layout: FiberLayout
) -> np.ndarray:
    """Map each (core index, grating index) of the layout to its column; (n_cores, N) ints."""
    if "time_s" not in names:
        raise RecordingError(path, header_line, "time_s", "expected a 'time_s' column, got none")
    cores = _core_numbers(layout)
    n_g = layout.n_gratings
    index = np.full((len(cores), n_g), -1, dtype=np.int64)
    unexpected = []
    core_pos = {c: i for i, c in enumerate(cores)}
    for col, name in enumerate(names):
        if name == "time_s":
            continue
        m = _FBG_COLUMN.match(name)
        if not m:
            unexpected.append(name)
            continue
        core, grating = int(m.group(1)), int(m.group(2))
        if core not in core_pos or not 1 <= grating <= n_g:
            unexpected.append(name)
            continue
        index[core_pos[core], grating - 1] = col
    missing = [f"c{cores[i]}_g{g + 1}" for i, g in zip(*np.nonzero(index < 0), strict=True)]
    if missing or unexpected:
        expect = (
            f"expected columns c{cores[0]}..c{cores[-1]} x g1..g{n_g} "
            f"({len(cores)} cores, {n_g} gratings as configured)"
        )
        parts = []
        if missing:
            parts.append(f"missing {len(missing)}: {_few(missing)}")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)}: {_few(unexpected)}")
        column = missing[0] if missing else unexpected[0]
        raise RecordingError(path, header_line, column, f"{expect}, got " + "; ".join(parts))
    return index


def _few(names: list[str], n: int = 5) -> str:
    shown = ", ".join(names[:n])
    return shown + (f", ... ({len(names) - n} more)" if len(names) > n else "")


def read_fbg_csv(path, layout: FiberLayout, *, skip_bad_rows: bool = False) -> FBGRecording:
    """Read an FBG recording CSV (CONVENTIONS.md): ``time_s`` and ``c{core}_g{grating}`` in nm.

    Column order is free; the columns must be exactly those of ``layout`` (cores 0..K with a
    central core, 1..K without; gratings 1..N). Time must be strictly increasing.

    Parameters
    ----------
    path : str or os.PathLike
    layout : FiberLayout
        The configured fiber: gives the expected cores and gratings.
    skip_bad_rows : bool
        Skip (and list in ``skipped``) bad rows instead of raising.

    Returns
    -------
    FBGRecording
        ``wavelengths_nm`` of shape (n_frames, n_cores, n_gratings), nm.

    Raises
    ------
    FileNotFoundError
    RecordingError
        One line naming file, row (1-based line) and column, for: empty file, missing header,
        missing/duplicate/unexpected columns, wrong field count, non-numeric value, NaN/inf,
        time not strictly increasing, or no good row left after skipping.
    """
    path, names, header_line, body = _read_table(path, "FBG", "time_s")
    index = _fbg_column_map(path, names, header_line, layout)
    table = _parse_body(path, names, body)
    keep, skipped = _finish(table, skip_bad_rows, {})
    _nonempty(table, keep, skipped)
    t_col = names.index("time_s")
    time = table.values[:, t_col]
    problems = _time_order(time, keep, strict=True, label="")
    keep, skipped = _apply_time_problems(table, problems, skip_bad_rows, keep, skipped)
    _nonempty(table, keep, skipped)
    vals = table.values[keep]
    return FBGRecording(
        time_s=np.ascontiguousarray(vals[:, t_col]),
        wavelengths_nm=np.ascontiguousarray(vals[:, index]),
        path=path,
        skipped_rows=len(skipped),
        skipped=_notes(skipped),
    )


def read_reference(path, layout: FiberLayout, *, skip_bad_rows: bool = False) -> np.ndarray:
    """Read a reference recording (fiber straight, unloaded) and return its per-column mean.

    Same format and checks as :func:`read_fbg_csv`.

    Returns
    -------
    ndarray, shape (n_cores, n_gratings), nm
        lambda0 for every core and grating (CONVENTIONS.md).
    """
    rec = read_fbg_csv(path, layout, skip_bad_rows=skip_bad_rows)
    return rec.wavelengths_nm.mean(axis=0)


def _fbg_header(n_cores: int, n_gratings: int, first_core: int) -> list[str]:
    return ["time_s"] + [
        f"c{first_core + c}_g{g + 1}" for c in range(n_cores) for g in range(n_gratings)
    ]


def write_fbg_csv(path, time_s, wavelengths_nm, *, layout: FiberLayout | None = None) -> Path:
    """Write an FBG recording CSV: ``time_s,c0_g1,...,c0_gN,c1_g1,...`` (CONVENTIONS.md).

    Parameters
    ----------
    path : str or os.PathLike
    time_s : array_like, shape (n_frames,), s
        Strictly increasing.
    wavelengths_nm : array_like, shape (n_frames, n_cores, n_gratings), nm
    layout : FiberLayout, optional
        When given and it has no central core, the cores are numbered 1..K instead of 0..K-1;
        its core and grating counts must match ``wavelengths_nm``.

    Returns
    -------
    Path
        The file written. Values use 17 significant digits (exact float64 round trip).
    """
    from cathsense._checks import check_array, check_increasing

    t = check_array(time_s, "time_s", (None,), min_len=1)
    w = check_array(wavelengths_nm, "wavelengths_nm", (t.size, None, None))
    if t.size > 1:
        check_increasing(t, "time_s")
    first_core = 0
    if layout is not None:
        if w.shape[1:] != (layout.n_cores, layout.n_gratings):
            raise ValueError(
                f"expected wavelengths_nm of shape (n_frames, {layout.n_cores}, "
                f"{layout.n_gratings}) for the layout, got {w.shape}"
            )
        first_core = 0 if layout.has_central_core else 1
    header = _fbg_header(w.shape[1], w.shape[2], first_core)
    data = np.column_stack([t, w.reshape(t.size, -1)])
    path = Path(path)
    np.savetxt(path, data, fmt=_FLOAT_FMT, delimiter=",", header=",".join(header), comments="")
    return path


# ----------------------------------------------------------------------------------------------
# EM tracker


def _em_columns(path: str, names: list[str], header_line: int) -> tuple[str, tuple[str, ...]]:
    have = set(names)
    for c in _EM_BASE:
        if c not in have:
            raise RecordingError(
                path,
                header_line,
                c,
                f"expected columns {','.join(_EM_BASE)} then tx,ty,tz or qw,qx,qy,qz, "
                f"got a header without {c!r}",
            )
    has_t = [c in have for c in _EM_TANGENT]
    has_q = [c in have for c in _EM_QUATERNION]
    if any(has_t) and any(has_q):
        raise RecordingError(
            path,
            header_line,
            None,
            "expected either tangent columns tx,ty,tz or quaternion columns qw,qx,qy,qz, got both",
        )
    if any(has_q):
        kind, orient = "quaternion", _EM_QUATERNION
    elif any(has_t):
        kind, orient = "tangent", _EM_TANGENT
    else:
        raise RecordingError(
            path,
            header_line,
            None,
            "expected tangent columns tx,ty,tz or quaternion columns qw,qx,qy,qz, got neither",
        )
    for c in orient:
        if c not in have:
            raise RecordingError(
                path,
                header_line,
                c,
                f"expected all {kind} columns {','.join(orient)}, got a header without {c!r}",
            )
    allowed = set(_EM_BASE) | set(orient)
    extra = [n for n in names if n not in allowed]
    if extra:
        raise RecordingError(
            path,
            header_line,
            extra[0],
            f"expected only columns {','.join(_EM_BASE + orient)}, got unexpected {_few(extra)}",
        )
    return kind, orient


def read_em_csv(path, n_sensors: int, *, skip_bad_rows: bool = False) -> EMRecording:
    """Read an EM tracker recording CSV (CONVENTIONS.md).

    Header ``time_s,sensor,x,y,z`` followed by ``tx,ty,tz`` (unit tangent) or ``qw,qx,qy,qz``
    (unit quaternion rotating sensor coordinates into {em}; the tangent is t = R e_z). Column
    order is free. Norms within ``UNIT_NORM_TOL`` (1e-3) of 1 are normalised; beyond (including
    zero tangents) the row is rejected. Time must be non-decreasing per sensor.

    Parameters
    ----------
    path : str or os.PathLike
    n_sensors : int
        Number of configured sensors; ``sensor`` must be an integer in 0..n_sensors-1.
    skip_bad_rows : bool
        Skip (and list in ``skipped``) bad rows instead of raising.

    Returns
    -------
    EMRecording

    Raises
    ------
    FileNotFoundError
    RecordingError
        One line naming file, row and column, for: empty file, missing header, missing,
        duplicate or unexpected columns, wrong field count, non-numeric value, NaN/inf,
        unknown sensor index, non-unit quaternion, zero or non-unit tangent, time going
        backwards for a sensor, or no good row left after skipping.
    """
    n_sensors = int(n_sensors)
    if n_sensors < 1:
        raise ValueError(f"expected n_sensors >= 1, got {n_sensors}")
    path, names, header_line, body = _read_table(path, "EM tracker", "time_s")
    kind, orient = _em_columns(path, names, header_line)
    table = _parse_body(path, names, body)
    col = {n: i for i, n in enumerate(names)}
    v = table.values
    extra: dict[int, tuple[str | None, str]] = {}

    sensor_f = v[:, col["sensor"]]
    ok = np.isfinite(sensor_f)
    bad_sensor = ok & ((sensor_f != np.round(sensor_f)) | (sensor_f < 0) | (sensor_f >= n_sensors))
    for r in np.flatnonzero(bad_sensor):
        extra[int(r)] = (
            "sensor",
            f"expected a sensor index in 0..{n_sensors - 1} (tracker.sensor_s_mm has "
            f"{n_sensors} entries), got {sensor_f[r]:g}",
        )
    orient_vals = v[:, [col[c] for c in orient]]
    norm = np.linalg.norm(orient_vals, axis=1)
    off = np.isfinite(norm) & (np.abs(norm - 1.0) > UNIT_NORM_TOL)
    for r in np.flatnonzero(off):
        r = int(r)
        if r in extra:
            continue
        if kind == "quaternion":
            extra[r] = (
                "qw",
                f"expected a unit quaternion (|q| within {UNIT_NORM_TOL:g} of 1), "
                f"got |q| = {norm[r]:.6g}",
            )
        elif norm[r] < UNIT_NORM_TOL:
            extra[r] = ("tx", f"expected a unit tangent, got a zero tangent (|t| = {norm[r]:.3g})")
        else:
            extra[r] = (
                "tx",
                f"expected a unit tangent (|t| within {UNIT_NORM_TOL:g} of 1), "
                f"got |t| = {norm[r]:.6g}",
            )

    keep, skipped = _finish(table, skip_bad_rows, extra)
    _nonempty(table, keep, skipped)
    time = v[:, col["time_s"]]
    problems: list[tuple[int, str]] = []
    for j in range(n_sensors):
        mask = keep & (sensor_f == j)
        if mask.any():
            problems.extend(_time_order(time, mask, strict=False, label=f" for sensor {j}"))
    keep, skipped = _apply_time_problems(table, problems, skip_bad_rows, keep, skipped)
    _nonempty(table, keep, skipped)

    vk = v[keep]
    unit = orient_vals[keep] / norm[keep, None]
    quats = unit if kind == "quaternion" else None
    tangents = tangent_from_quaternion(unit) if kind == "quaternion" else unit
    return EMRecording(
        time_s=np.ascontiguousarray(vk[:, col["time_s"]]),
        sensor=vk[:, col["sensor"]].astype(np.int64),
        positions_mm=np.ascontiguousarray(vk[:, [col["x"], col["y"], col["z"]]]),
        tangents=np.ascontiguousarray(tangents),
        quaternions=None if quats is None else np.ascontiguousarray(quats),
        path=path,
        skipped_rows=len(skipped),
        skipped=_notes(skipped),
    )


def write_em_csv(path, time_s, sensor, positions_mm, *, tangents=None, quaternions=None) -> Path:
    """Write an EM tracker recording CSV: ``time_s,sensor,x,y,z`` + ``tx,ty,tz`` or ``qw..qz``.

    Parameters
    ----------
    path : str or os.PathLike
    time_s : array_like, shape (n,), s
    sensor : array_like of int, shape (n,)
        0-based sensor indices.
    positions_mm : array_like, shape (n, 3), mm, tracker frame {em}
    tangents : array_like, shape (n, 3), optional
        Unit tangents, tracker frame {em}.
    quaternions : array_like, shape (n, 4), optional
        (qw, qx, qy, qz) rotating sensor coordinates into {em}. Exactly one of ``tangents``
        and ``quaternions`` must be given.

    Returns
    -------
    Path
    """
    from cathsense._checks import check_array

    if (tangents is None) == (quaternions is None):
        raise ValueError(
            "expected exactly one of tangents or quaternions, got "
            + ("both" if tangents is not None else "neither")
        )
    t = check_array(time_s, "time_s", (None,), min_len=1)
    n = t.size
    s = np.asarray(sensor)
    if (
        s.shape != (n,)
        or not np.all(np.asarray(s, dtype=np.float64) == np.round(s))
        or np.any(s < 0)
    ):
        raise ValueError(f"expected sensor of shape ({n},) with non-negative integers, got {s!r}")
    p = check_array(positions_mm, "positions_mm", (n, 3))
    if tangents is not None:
        o = check_array(tangents, "tangents", (n, 3))
        cols = _EM_TANGENT
    else:
        o = check_array(quaternions, "quaternions", (n, 4))
        cols = _EM_QUATERNION
    header = ",".join(_EM_BASE + cols)
    path = Path(path)
    with path.open("w", newline="") as fh:
        fh.write(header + "\n")
        rows = np.column_stack([t, p, o])
        fmt = ",".join([_FLOAT_FMT, "%d"] + [_FLOAT_FMT] * (rows.shape[1] - 1)) + "\n"
        si = s.astype(np.int64)
        for i in range(n):
            fh.write(fmt % (rows[i, 0], si[i], *rows[i, 1:]))
    return path
