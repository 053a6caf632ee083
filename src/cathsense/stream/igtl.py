"""OpenIGTLink wire format: pack and unpack messages, no sockets, no threads.

This module only turns message objects into bytes and bytes into message objects; the
threaded server and the reconnecting client (:mod:`cathsense.stream.server`,
:mod:`cathsense.stream.client`) use it, as pyigtl keeps ``_pack_content`` apart from
``comm.py``.

Header (protocol v1/v2, header version 1; 58 bytes, big-endian)::

    uint16 version | char[12] type | char[20] device name | uint32 seconds |
    uint32 fraction of a second (1/2**32 s) | uint64 body size | uint64 CRC-64 of the body

The CRC is CRC-64/ECMA-182 (polynomial 0x42F0E1EBA9EA3693, not reflected, initial value 0,
no final xor), computed over the body. Header version 2 (protocol v3) prefixes the body with
a 12-byte extended header and appends metadata; :func:`unpack_message` accepts it and strips
both, :func:`pack_message` always writes version 1 (every receiver understands it).

Bodies (OpenIGTLink specification, v2 message types):

- TRANSFORM: 12 float32, the 3x3 rotation column by column then the translation
  (R11 R21 R31 R12 R22 R32 R13 R23 R33 TX TY TZ), 48 bytes.
- POSITION: 3 float32 position, then (optionally) 4 float32 quaternion (qx, qy, qz, qw);
  28 bytes (12 or 16 bytes accepted on receive).
- POINT: n elements of 136 bytes: char[64] name, char[32] group, uint8[4] RGBA,
  float32[3] position, float32 radius, char[20] owner.
- STRING: uint16 encoding (IANA MIBenum, 3 = US-ASCII, 106 = UTF-8), uint16 length, bytes.
- STATUS: uint16 code, int64 subcode, char[20] error name, null-terminated status string.
- POLYDATA: 10 uint32 counts (npoints, nvertices, size_vertices, nlines, size_lines,
  npolygons, size_polygons, ntriangle_strips, size_triangle_strips, nattributes), float32
  points (npoints, 3), then each cell array as uint32 ``(n, i1 ... in)`` runs, then the
  attributes (uint8 type, uint8 ncomponents, uint32 n per attribute; names null-terminated,
  padded to an even length; float32 data).

Numbers on the wire are float32: values round-trip to float32 precision, not float64.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field

import numpy as np

from cathsense.errors import InputError
from cathsense.stream.crc import (  # noqa: F401 - re-exported (igtl.crc64, ...)
    COMPILED_CRC_MIN_BYTES,
    CRC64_CHECK,
    crc64,
    crc64_python,
    use_compiled_crc,
)

HEADER_SIZE = 58
EXTENDED_HEADER_SIZE = 12
TYPE_SIZE = 12
NAME_SIZE = 20
POINT_ELEMENT_SIZE = 136
#: Largest body :class:`MessageReader` accepts; larger sizes mean a corrupt stream.
MAX_BODY_SIZE = 64 * 1024 * 1024

ENCODING_ASCII = 3
ENCODING_UTF8 = 106

#: STATUS codes (OpenIGTLink STATUS message).
STATUS_CODE_INVALID = 0
STATUS_CODE_OK = 1
STATUS_CODE_UNKNOWN_ERROR = 2
STATUS_CODE_NOT_READY = 10

_HEADER = struct.Struct(">H12s20sIIQQ")
_EXT_HEADER = struct.Struct(">HHII")
_TRANSFORM = struct.Struct(">12f")
_POLY_HEADER = struct.Struct(">10I")
_POINT = struct.Struct(">64s32s4B3ff20s")
_STRING_HEADER = struct.Struct(">HH")
_STATUS_HEADER = struct.Struct(">Hq20s")
_ATTR_HEADER = struct.Struct(">BBI")
_CELL_KINDS = ("vertices", "lines", "polygons", "strips")


class MalformedMessage(InputError):
    """A header or body that does not follow the OpenIGTLink format."""


# --------------------------------------------------------------------------- CRC-64
# (cathsense.stream.crc: crc64 is what the header carries; re-exported here)


# --------------------------------------------------------------------------- header
def _timestamp_fields(timestamp_s: float) -> tuple[int, int]:
    if not math.isfinite(timestamp_s) or timestamp_s < 0:
        raise ValueError(f"expected a finite timestamp >= 0 s, got {timestamp_s}")
    seconds = int(timestamp_s)
    frac = int(round((timestamp_s - seconds) * 2**32))
    if frac >= 2**32:
        seconds, frac = seconds + 1, 0
    return seconds & 0xFFFFFFFF, frac


def _encode_name(name: str, size: int, what: str) -> bytes:
    raw = name.encode("ascii", errors="strict") if name.isascii() else None
    if raw is None:
        raise ValueError(f"expected an ASCII {what}, got {name!r}")
    if len(raw) > size:
        raise ValueError(f"expected a {what} of at most {size} characters, got {name!r}")
    return raw


def _decode_name(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("latin-1")


@dataclass(frozen=True)
class Header:
    """A decoded 58-byte OpenIGTLink header.

    Attributes
    ----------
    version : int
        Header version (1 for protocol v1/v2, 2 for protocol v3).
    type_name : str
        Message type, e.g. ``"TRANSFORM"``.
    device_name : str
        Device name, e.g. ``"Sensor0ToTracker"``.
    timestamp_s : float
        Seconds since 1970 (0 when the sender did not set it).
    body_size : int
        Bytes in the body.
    crc : int
        CRC-64 of the body as sent.
    """

    version: int
    type_name: str
    device_name: str
    timestamp_s: float
    body_size: int
    crc: int


def pack_header(type_name: str, device_name: str, timestamp_s: float, body: bytes,
                *, version: int = 1) -> bytes:
    """Return the 58-byte header for ``body`` (CRC computed here)."""
    t = _encode_name(type_name, TYPE_SIZE, "message type")
    d = _encode_name(device_name, NAME_SIZE, "device name")
    sec, frac = _timestamp_fields(float(timestamp_s))
    return _HEADER.pack(version, t, d, sec, frac, len(body), crc64(body))


def unpack_header(data: bytes) -> Header:
    """Decode a 58-byte header; :class:`MalformedMessage` if it cannot be one."""
    if len(data) != HEADER_SIZE:
        raise MalformedMessage(f"expected a header of {HEADER_SIZE} bytes, got {len(data)}")
    version, t, d, sec, frac, size, crc = _HEADER.unpack(data)
    if version not in (1, 2):
        raise MalformedMessage(f"expected header version 1 or 2, got {version}")
    type_name = _decode_name(t)
    if not type_name or not all(33 <= ord(c) < 127 for c in type_name):
        raise MalformedMessage(f"expected a printable message type, got {t!r}")
    if size > MAX_BODY_SIZE:
        raise MalformedMessage(f"expected a body of at most {MAX_BODY_SIZE} bytes, got {size}")
    return Header(version, type_name, _decode_name(d), sec + frac / 2**32, size, crc)


# --------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class TransformMessage:
    """TRANSFORM: a rigid (or affine) 4x4 pose ``<to>_from_<from>``, PLUS name ``FromToTo``.

    Attributes
    ----------
    device_name : str
        e.g. ``"Sensor0ToTracker"`` (maps sensor coordinates into the tracker frame).
    matrix : ndarray, shape (4, 4), mm
        Homogeneous matrix; the last row is (0, 0, 0, 1) on the wire.
    timestamp_s : float
        Seconds since 1970 (header timestamp).
    """

    device_name: str
    matrix: np.ndarray
    timestamp_s: float = 0.0
    type_name: str = field(default="TRANSFORM", init=False)


@dataclass(frozen=True)
class PositionMessage:
    """POSITION: a position (mm) and a quaternion (qw, qx, qy, qz) (wire order qx qy qz qw)."""

    device_name: str
    position: np.ndarray
    quaternion: np.ndarray
    timestamp_s: float = 0.0
    type_name: str = field(default="POSITION", init=False)


@dataclass(frozen=True)
class PointElement:
    """One POINT element: a named, coloured point (e.g. one contact), mm."""

    name: str
    position: np.ndarray
    group: str = ""
    rgba: tuple[int, int, int, int] = (255, 0, 0, 255)
    radius: float = 0.0
    owner: str = ""


@dataclass(frozen=True)
class PointMessage:
    """POINT: a list of :class:`PointElement` (zero elements is a valid, empty list)."""

    device_name: str
    points: tuple[PointElement, ...]
    timestamp_s: float = 0.0
    type_name: str = field(default="POINT", init=False)


@dataclass(frozen=True)
class StringMessage:
    """STRING: text with its IANA encoding (3 = US-ASCII, 106 = UTF-8)."""

    device_name: str
    text: str
    timestamp_s: float = 0.0
    encoding: int = 0  # 0: ASCII when possible, else UTF-8 (resolved when packing)
    type_name: str = field(default="STRING", init=False)


@dataclass(frozen=True)
class StatusMessage:
    """STATUS: code (1 ok, 2 unknown error, 10 not ready, ...), subcode, names."""

    device_name: str
    code: int
    subcode: int = 0
    error_name: str = ""
    status_string: str = ""
    timestamp_s: float = 0.0
    type_name: str = field(default="STATUS", init=False)


@dataclass(frozen=True)
class PolyDataAttribute:
    """A POLYDATA attribute: type (0x00 point scalars ... 0x10 cell scalars ...), data."""

    type: int
    name: str
    data: np.ndarray  # (n, ncomponents) float32 values


@dataclass(frozen=True)
class PolyDataMessage:
    """POLYDATA: points and cells; a catheter centreline is one line through all points.

    Attributes
    ----------
    points : ndarray, shape (n, 3), mm
    lines, vertices, polygons, triangle_strips : tuple of ndarray
        One int array of point indices per cell.
    attributes : tuple of PolyDataAttribute
    """

    device_name: str
    points: np.ndarray
    lines: tuple = ()
    vertices: tuple = ()
    polygons: tuple = ()
    triangle_strips: tuple = ()
    attributes: tuple = ()
    timestamp_s: float = 0.0
    type_name: str = field(default="POLYDATA", init=False)


@dataclass(frozen=True)
class UnknownMessage:
    """A message of a type this module does not decode (kept as raw body bytes)."""

    device_name: str
    type_name: str
    body: bytes
    timestamp_s: float = 0.0


Message = (TransformMessage | PositionMessage | PointMessage | StringMessage | StatusMessage
           | PolyDataMessage | UnknownMessage)


def polyline_message(device_name: str, points_mm, *, timestamp_s: float = 0.0,
                     point_scalars: dict | None = None) -> PolyDataMessage:
    """POLYDATA with one polyline through all ``points_mm`` in order (what Slicer shows).

    Parameters
    ----------
    points_mm : ndarray, shape (n, 3), mm, tracker frame {em}
    point_scalars : dict of str -> ndarray, shape (n,), optional
        Per-point scalar attributes (e.g. ``{"s_mm": s}``), type 0x00.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected points_mm of shape (n, 3), got {pts.shape}")
    lines = (np.arange(len(pts), dtype=np.int64),) if len(pts) >= 2 else ()
    attrs = tuple(
        PolyDataAttribute(0x00, name, np.asarray(v, dtype=np.float32).reshape(-1, 1))
        for name, v in (point_scalars or {}).items()
    )
    return PolyDataMessage(device_name, pts, lines=lines, attributes=attrs,
                           timestamp_s=timestamp_s)


# --------------------------------------------------------------------------- bodies
def _pack_transform(m: TransformMessage) -> bytes:
    a = np.asarray(m.matrix, dtype=np.float64)
    if a.shape != (4, 4) and a.shape != (3, 4):
        raise ValueError(f"expected matrix of shape (4, 4), got {a.shape}")
    out = np.empty(12, dtype=">f4")  # the rotation column by column, then the translation
    out[:9] = a[:3, :3].T.ravel()
    out[9:] = a[:3, 3]
    if not np.isfinite(out).all():  # out of float32 range (or not finite): struct raises
        return _TRANSFORM.pack(*a[:3, :3].T.ravel(), *a[:3, 3])
    return out.tobytes()


def _unpack_transform(h: Header, body: bytes) -> TransformMessage:
    if len(body) != _TRANSFORM.size:
        raise MalformedMessage(f"expected a TRANSFORM body of 48 bytes, got {len(body)}")
    v = np.array(_TRANSFORM.unpack(body), dtype=np.float64)
    m = np.eye(4)
    m[:3, :3] = v[:9].reshape(3, 3).T
    m[:3, 3] = v[9:]
    return TransformMessage(h.device_name, m, h.timestamp_s)


def _pack_position(m: PositionMessage) -> bytes:
    p = np.asarray(m.position, dtype=np.float64).reshape(3)
    qw, qx, qy, qz = np.asarray(m.quaternion, dtype=np.float64).reshape(4)
    return struct.pack(">7f", *p, qx, qy, qz, qw)


def _unpack_position(h: Header, body: bytes) -> PositionMessage:
    n = len(body)
    if n not in (12, 16, 28):
        raise MalformedMessage(f"expected a POSITION body of 12, 16 or 28 bytes, got {n}")
    v = struct.unpack(f">{n // 4}f", body)
    pos = np.array(v[:3])
    if n == 12:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    elif n == 16:  # qx, qy, qz only; qw from the unit norm
        qx, qy, qz = v[3:]
        q = np.array([math.sqrt(max(0.0, 1 - qx * qx - qy * qy - qz * qz)), qx, qy, qz])
    else:
        qx, qy, qz, qw = v[3:]
        q = np.array([qw, qx, qy, qz])
    return PositionMessage(h.device_name, pos, q, h.timestamp_s)


def _pack_point(m: PointMessage) -> bytes:
    out = []
    for e in m.points:
        p = np.asarray(e.position, dtype=np.float64).reshape(3)
        out.append(_POINT.pack(
            _encode_name(e.name, 64, "point name"), _encode_name(e.group, 32, "point group"),
            *(int(c) & 0xFF for c in e.rgba), *p, float(e.radius),
            _encode_name(e.owner, 20, "point owner")))
    return b"".join(out)


def _unpack_point(h: Header, body: bytes) -> PointMessage:
    if len(body) % POINT_ELEMENT_SIZE:
        raise MalformedMessage(
            f"expected a POINT body of a multiple of {POINT_ELEMENT_SIZE} bytes, got {len(body)}")
    pts = []
    for off in range(0, len(body), POINT_ELEMENT_SIZE):
        v = _POINT.unpack_from(body, off)
        pts.append(PointElement(
            name=_decode_name(v[0]), group=_decode_name(v[1]), rgba=tuple(v[2:6]),
            position=np.array(v[6:9], dtype=np.float64), radius=float(v[9]),
            owner=_decode_name(v[10])))
    return PointMessage(h.device_name, tuple(pts), h.timestamp_s)


def _pack_string(m: StringMessage) -> bytes:
    enc = m.encoding or (ENCODING_ASCII if m.text.isascii() else ENCODING_UTF8)
    if enc == ENCODING_ASCII:
        raw = m.text.encode("ascii")
    elif enc == ENCODING_UTF8:
        raw = m.text.encode("utf-8")
    else:
        raise ValueError(f"expected STRING encoding 3 (US-ASCII) or 106 (UTF-8), got {enc}")
    if len(raw) > 0xFFFF:
        raise ValueError(f"expected a STRING of at most 65535 bytes, got {len(raw)}")
    return _STRING_HEADER.pack(enc, len(raw)) + raw


def _unpack_string(h: Header, body: bytes) -> StringMessage:
    if len(body) < 4:
        raise MalformedMessage(f"expected a STRING body of at least 4 bytes, got {len(body)}")
    enc, n = _STRING_HEADER.unpack_from(body)
    if len(body) < 4 + n:
        raise MalformedMessage(f"STRING length {n} exceeds the body ({len(body) - 4} bytes)")
    raw = body[4:4 + n]
    codec = "ascii" if enc == ENCODING_ASCII else "utf-8" if enc == ENCODING_UTF8 else None
    if codec is None:
        raise MalformedMessage(f"expected STRING encoding 3 or 106, got {enc}")
    try:
        text = raw.decode(codec)
    except UnicodeDecodeError as exc:
        raise MalformedMessage(f"STRING is not valid {codec}: {exc}") from exc
    return StringMessage(h.device_name, text, h.timestamp_s, encoding=enc)


def _pack_status(m: StatusMessage) -> bytes:
    if not 0 <= int(m.code) <= 0xFFFF:
        raise ValueError(f"expected a STATUS code in 0..65535, got {m.code}")
    return (_STATUS_HEADER.pack(int(m.code), int(m.subcode),
                                _encode_name(m.error_name, 20, "status error name"))
            + m.status_string.encode("utf-8") + b"\0")


def _unpack_status(h: Header, body: bytes) -> StatusMessage:
    if len(body) < _STATUS_HEADER.size:
        raise MalformedMessage(f"expected a STATUS body of at least 30 bytes, got {len(body)}")
    code, sub, err = _STATUS_HEADER.unpack_from(body)
    text = body[_STATUS_HEADER.size:].split(b"\0", 1)[0].decode("utf-8", errors="replace")
    return StatusMessage(h.device_name, code, sub, _decode_name(err), text, h.timestamp_s)


_NO_CELLS = np.zeros(0, dtype=">u4")


def _pack_cells(cells) -> np.ndarray:
    if not cells:
        return _NO_CELLS
    if len(cells) == 1:  # one cell (a centreline's polyline): no concatenation
        c = np.asarray(cells[0], dtype=np.int64).ravel()
        out = np.empty(c.size + 1, dtype=">u4")
        out[0] = c.size
        out[1:] = c
        return out
    parts = []
    for c in cells:
        c = np.asarray(c, dtype=np.int64).ravel()
        parts.append(np.concatenate([[c.size], c]))
    return np.concatenate(parts).astype(">u4")


def _unpack_cells(arr: np.ndarray, n_cells: int, npoints: int, what: str) -> tuple:
    cells, i = [], 0
    for _ in range(n_cells):
        if i >= arr.size:
            raise MalformedMessage(f"POLYDATA {what}: fewer cells than the {n_cells} announced")
        n = int(arr[i])
        cell = arr[i + 1:i + 1 + n].astype(np.int64)
        if cell.size != n:
            raise MalformedMessage(f"POLYDATA {what}: cell of {n} indices runs past the data")
        if n and (cell.max() >= npoints):
            raise MalformedMessage(f"POLYDATA {what}: point index {cell.max()} >= {npoints}")
        cells.append(cell)
        i += 1 + n
    if i != arr.size:
        raise MalformedMessage(f"POLYDATA {what}: {arr.size - i} values after the last cell")
    return tuple(cells)


def _pack_polydata(m: PolyDataMessage) -> bytes:
    pts = np.asarray(m.points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"expected points of shape (n, 3), got {pts.shape}")
    arrays = [_pack_cells(c) for c in (m.vertices, m.lines, m.polygons, m.triangle_strips)]
    counts = [len(c) for c in (m.vertices, m.lines, m.polygons, m.triangle_strips)]
    head = [len(pts)]
    for n, a in zip(counts, arrays, strict=True):
        head += [n, 4 * a.size]
    head.append(len(m.attributes))
    parts = [_POLY_HEADER.pack(*head), pts.astype(">f4").tobytes()]
    parts += [a.tobytes() for a in arrays]
    names = b""
    datas = []
    for a in m.attributes:
        d = a.data if isinstance(a.data, np.ndarray) and a.data.dtype == np.float32 else \
            np.asarray(a.data, dtype=np.float64)
        d = d.reshape(-1, 1) if d.ndim == 1 else d.reshape(d.shape[0], int(np.prod(d.shape[1:])))
        parts.append(_ATTR_HEADER.pack(int(a.type), d.shape[1], d.shape[0]))
        names += _encode_name(a.name, 255, "attribute name") + b"\0"
        datas.append(d.astype(">f4").tobytes())
    if len(names) % 2:
        names += b"\0"
    return b"".join(parts) + names + b"".join(datas)


def _unpack_polydata(h: Header, body: bytes) -> PolyDataMessage:
    if len(body) < _POLY_HEADER.size:
        raise MalformedMessage(f"expected a POLYDATA body of at least 40 bytes, got {len(body)}")
    hd = _POLY_HEADER.unpack_from(body)
    npts, sizes, n_attr = hd[0], hd[2:9:2], hd[9]
    off = _POLY_HEADER.size
    need = off + 12 * npts + sum(sizes) + 6 * n_attr
    if len(body) < need or any(s % 4 for s in sizes):
        raise MalformedMessage(f"POLYDATA counts need {need} bytes, the body has {len(body)}")
    pts = np.frombuffer(body, dtype=">f4", count=3 * npts, offset=off).reshape(npts, 3)
    off += 12 * npts
    cells = []
    for n_cells, size, what in zip(hd[1:9:2], sizes, _CELL_KINDS, strict=True):
        arr = np.frombuffer(body, dtype=">u4", count=size // 4, offset=off)
        cells.append(_unpack_cells(arr, n_cells, npts, what))
        off += size
    heads = [_ATTR_HEADER.unpack_from(body, off + 6 * i) for i in range(n_attr)]
    off += 6 * n_attr
    names = []
    for _ in range(n_attr):
        end = body.find(b"\0", off)
        if end < 0:
            raise MalformedMessage("POLYDATA attribute name is not null-terminated")
        names.append(body[off:end].decode("latin-1"))
        off = end + 1
    if n_attr and (off - (_POLY_HEADER.size + 12 * npts + sum(sizes) + 6 * n_attr)) % 2:
        off += 1
    attrs = []
    for (typ, ncomp, n), name in zip(heads, names, strict=True):
        count = n * ncomp
        if len(body) < off + 4 * count:
            raise MalformedMessage(f"POLYDATA attribute {name!r} runs past the body")
        data = np.frombuffer(body, dtype=">f4", count=count, offset=off).reshape(n, ncomp)
        attrs.append(PolyDataAttribute(typ, name, data.astype(np.float32)))
        off += 4 * count
    return PolyDataMessage(h.device_name, pts.astype(np.float64), lines=cells[1],
                           vertices=cells[0], polygons=cells[2], triangle_strips=cells[3],
                           attributes=tuple(attrs), timestamp_s=h.timestamp_s)


_PACKERS = {
    "TRANSFORM": _pack_transform, "POSITION": _pack_position, "POINT": _pack_point,
    "STRING": _pack_string, "STATUS": _pack_status, "POLYDATA": _pack_polydata,
}
_UNPACKERS = {
    "TRANSFORM": _unpack_transform, "POSITION": _unpack_position, "POINT": _unpack_point,
    "STRING": _unpack_string, "STATUS": _unpack_status, "POLYDATA": _unpack_polydata,
}
#: Message types :func:`unpack_message` decodes; others come back as :class:`UnknownMessage`.
KNOWN_TYPES = frozenset(_UNPACKERS)


def pack_body(message) -> bytes:
    """The body bytes of ``message`` (no header)."""
    if isinstance(message, UnknownMessage):
        return bytes(message.body)
    return _PACKERS[message.type_name](message)


def pack_message(message, *, timestamp_s: float | None = None) -> bytes:
    """Header (version 1) + body of ``message``, ready to send.

    ``timestamp_s`` overrides the message's own; if both are 0/None the current time is used.
    """
    body = pack_body(message)
    ts = timestamp_s if timestamp_s is not None else message.timestamp_s
    if not ts:
        ts = time.time()
    return pack_header(message.type_name, message.device_name, ts, body) + body


def unpack_message(header: Header, body: bytes, *, check_crc: bool = True):
    """Decode ``body`` of a message whose ``header`` was read with :func:`unpack_header`.

    Returns a message object, or :class:`UnknownMessage` for a type not in
    :data:`KNOWN_TYPES`. Raises :class:`MalformedMessage` on a CRC mismatch (when checked)
    or a body that does not follow its type's format.
    """
    body = bytes(body)
    if len(body) != header.body_size:
        raise MalformedMessage(f"expected a body of {header.body_size} bytes, got {len(body)}")
    if check_crc and crc64(body) != header.crc:
        raise MalformedMessage(f"CRC mismatch in {header.type_name} {header.device_name!r}")
    content = body
    if header.version == 2:
        if len(body) < EXTENDED_HEADER_SIZE:
            raise MalformedMessage("header version 2 body shorter than its extended header")
        ext_size, meta_head, meta_size, _msg_id = _EXT_HEADER.unpack_from(body)
        end = len(body) - meta_head - meta_size
        if ext_size < EXTENDED_HEADER_SIZE or end < ext_size:
            raise MalformedMessage("header version 2 extended header sizes exceed the body")
        content = body[ext_size:end]
    fn = _UNPACKERS.get(header.type_name)
    if fn is None:
        return UnknownMessage(header.device_name, header.type_name, content, header.timestamp_s)
    try:
        return fn(header, content)
    except (struct.error, ValueError) as exc:
        if isinstance(exc, MalformedMessage):
            raise
        raise MalformedMessage(f"bad {header.type_name} body: {exc}") from exc


def decode(data: bytes, *, check_crc: bool = True):
    """Decode one complete message (header + body) from ``data``."""
    h = unpack_header(bytes(data[:HEADER_SIZE]))
    return unpack_message(h, data[HEADER_SIZE:], check_crc=check_crc)


class OversizedMessage(MalformedMessage):
    """A header announcing a body larger than the reader accepts (``max_body_size``)."""


class MessageReader:
    """Incremental parser of a byte stream into messages (for one TCP connection).

    :meth:`feed` takes whatever ``recv`` returned and yields complete messages. A message
    with a bad CRC, a bad body or an unknown type does not stop the stream: it is counted
    (``malformed``, ``unknown``) and reported through ``on_error(exc)`` /
    returned as :class:`UnknownMessage`. A corrupt header cannot be skipped (the body size
    is unknown), so :meth:`feed` raises :class:`MalformedMessage` and the caller closes the
    connection.
    """

    def __init__(self, *, check_crc: bool = True, on_error=None,
                 max_body_size: int = MAX_BODY_SIZE):
        if not 0 <= max_body_size <= MAX_BODY_SIZE:
            raise ValueError(
                f"expected max_body_size in 0..{MAX_BODY_SIZE}, got {max_body_size}")
        self._buf = bytearray()
        self._header: Header | None = None
        self.check_crc = check_crc
        self.on_error = on_error
        #: Largest body accepted; a header announcing more raises :class:`MalformedMessage`
        #: before any of its body is buffered (a server caps what a client can make it hold).
        self.max_body_size = int(max_body_size)
        self.malformed = 0
        self.unknown = 0
        self.received = 0

    @property
    def buffered(self) -> int:
        """Bytes held for an incomplete message (0 between messages)."""
        return len(self._buf) + (HEADER_SIZE if self._header is not None else 0)

    def feed(self, data: bytes) -> list:
        self._buf += data
        out = []
        while True:
            if self._header is None:
                if len(self._buf) < HEADER_SIZE:
                    break
                header = unpack_header(bytes(self._buf[:HEADER_SIZE]))
                if header.body_size > self.max_body_size:
                    raise OversizedMessage(
                        f"expected a body of at most {self.max_body_size} bytes, got "
                        f"{header.body_size} ({header.type_name} {header.device_name!r})")
                self._header = header
                del self._buf[:HEADER_SIZE]
            h = self._header
            if len(self._buf) < h.body_size:
                break
            body = bytes(self._buf[:h.body_size])
            del self._buf[:h.body_size]
            self._header = None
            try:
                msg = unpack_message(h, body, check_crc=self.check_crc)
            except MalformedMessage as exc:
                self.malformed += 1
                if self.on_error is not None:
                    self.on_error(exc)
                continue
            self.received += 1
            if isinstance(msg, UnknownMessage):
                self.unknown += 1
            out.append(msg)
        return out
