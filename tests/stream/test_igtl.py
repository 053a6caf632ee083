"""OpenIGTLink wire format: golden bytes, round trips, malformed input, pyigtl agreement."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cathsense.stream import igtl

TS = 1700000000.5  # 0x6553f100 s + 0x80000000 / 2**32
MATRIX = np.array([[0.0, -1, 0, 10.5], [1, 0, 0, -20.25], [0, 0, 1, 300], [0, 0, 0, 1]])

#: Golden messages. Header fields by hand from the OpenIGTLink v2 specification (version 1,
#: type and name null padded, 32.32 fixed-point timestamp, body size, CRC-64/ECMA-182); the
#: same bytes decode in the C++ reference library (tests/interop) and equal pyigtl's output
#: for the types pyigtl packs correctly (test_pyigtl_packs_the_same_bytes).
GOLDEN = {
    "POINT": (
        # version | type | device name
        "0001" "504f494e5400000000000000" "4361746865746572436f6e746163747300000000"
        # timestamp s | fraction | body size | CRC-64
        "6553f100" "80000000" "0000000000000088" "91c6a082e4d3b443"
        # body
        "436f6e746163743100000000000000000000000000000000000000000000000000000000"
        "00000000000000000000000000000000000000000000000000000000436f6e7461637400"
        "000000000000000000000000000000000000000000000000ff0000ff3fc00000c0000000"
        "40500000400000000000000000000000000000000000000000000000"),
    "POLYDATA": (
        # version | type | device name
        "0001" "504f4c594441544100000000" "4361746865746572536861706500000000000000"
        # timestamp s | fraction | body size | CRC-64
        "6553f100" "80000000" "000000000000005c" "b03c4f5a4639da55"
        # body
        "000000030000000000000000000000010000001000000000000000000000000000000000"
        "0000000000000000000000000000000000000000000000003f800000000000003f000000"
        "4000000000000003000000000000000100000002"),
    "POSITION": (
        # version | type | device name
        "0001" "504f534954494f4e00000000" "5469700000000000000000000000000000000000"
        # timestamp s | fraction | body size | CRC-64
        "6553f100" "80000000" "000000000000001c" "fda842b7e9d866e8"
        # body
        "3f80000040000000404000000000000000000000000000003f800000"),
    "STATUS": (
        # version | type | device name
        "0001" "535441545553000000000000" "4361746865746572537461747573000000000000"
        # timestamp s | fraction | body size | CRC-64
        "6553f100" "80000000" "0000000000000021" "0abb6cd71046ad32"
        # body
        "0001000000000000000000000000000000000000000000000000000000006f6b00"),
    "STRING": (
        # version | type | device name
        "0001" "535452494e47000000000000" "4361746865746572537461747573000000000000"
        # timestamp s | fraction | body size | CRC-64
        "6553f100" "80000000" "0000000000000006" "b1375d855c48397c"
        # body
        "000300026f6b"),
    "TRANSFORM": (
        # version | type | device name
        "0001" "5452414e53464f524d000000" "53656e736f7230546f547261636b657200000000"
        # timestamp s | fraction | body size | CRC-64
        "6553f100" "80000000" "0000000000000030" "cc8c3eb7776e0328"
        # body
        "000000003f80000000000000bf800000000000000000000000000000000000003f800000"
        "41280000c1a2000043960000"),
}


def golden_messages():
    return {
        "TRANSFORM": igtl.TransformMessage("Sensor0ToTracker", MATRIX, TS),
        "STRING": igtl.StringMessage("CatheterStatus", "ok", TS),
        "POINT": igtl.PointMessage("CatheterContacts", (igtl.PointElement(
            "Contact1", np.array([1.5, -2.0, 3.25]), group="Contact", rgba=(255, 0, 0, 255),
            radius=2.0),), TS),
        "POLYDATA": igtl.polyline_message(
            "CatheterShape", np.array([[0, 0, 0], [0, 0, 1.0], [0, 0.5, 2]]), timestamp_s=TS),
        "STATUS": igtl.StatusMessage("CatheterStatus", 1, 0, "", "ok", TS),
        "POSITION": igtl.PositionMessage("Tip", np.array([1.0, 2, 3]),
                                         np.array([1.0, 0, 0, 0]), TS),
    }


def test_crc64_check_value():
    """CRC-64/ECMA-182 check value of b"123456789" is 0x6C40DF5F0B497347 (CRC catalogue)."""
    assert igtl.crc64(b"123456789") == 0x6C40DF5F0B497347
    assert igtl.crc64_python(b"123456789") == 0x6C40DF5F0B497347
    assert igtl.crc64(b"") == 0


@given(st.binary(max_size=2000))
@settings(max_examples=50, deadline=None)
def test_crc64_python_equals_fast(data):
    assert igtl.crc64_python(data) == igtl.crc64(data)


@given(st.binary(max_size=3000))
@settings(max_examples=80, deadline=None)
def test_compiled_crc64_equals_python(data):
    """The compiled slicing-by-16 CRC (large bodies after use_compiled_crc) equals the
    byte-at-a-time one at every length, the 16-byte blocks and the tail."""
    from cathsense.stream._crc import crc64 as compiled

    assert compiled(data) == igtl.crc64_python(data)


def test_compiled_crc64_check_value_and_routing():
    from cathsense.stream._crc import crc64 as compiled

    assert compiled(b"123456789") == igtl.CRC64_CHECK == 0x6C40DF5F0B497347
    assert compiled(b"") == 0
    assert igtl.use_compiled_crc()
    big = bytes(range(256)) * 60  # above COMPILED_CRC_MIN_BYTES: the compiled path
    assert len(big) >= igtl.COMPILED_CRC_MIN_BYTES
    assert igtl.crc64(big) == igtl.crc64_python(big)


@pytest.mark.parametrize("kind", sorted(GOLDEN))
def test_golden_bytes(kind):
    msg = golden_messages()[kind]
    data = igtl.pack_message(msg)
    expected = bytes.fromhex(GOLDEN[kind].replace(" ", ""))
    assert data.hex() == expected.hex()
    header = igtl.unpack_header(data[:igtl.HEADER_SIZE])
    assert header.body_size == len(data) - igtl.HEADER_SIZE
    assert header.timestamp_s == TS
    assert header.crc == igtl.crc64(data[igtl.HEADER_SIZE:])


def test_golden_decode_values():
    m = igtl.decode(bytes.fromhex(GOLDEN["TRANSFORM"]))
    assert m.device_name == "Sensor0ToTracker" and m.timestamp_s == TS
    np.testing.assert_array_equal(m.matrix, MATRIX)
    p = igtl.decode(bytes.fromhex(GOLDEN["POINT"]))
    (e,) = p.points
    assert (e.name, e.group, e.rgba, e.radius, e.owner) == ("Contact1", "Contact",
                                                             (255, 0, 0, 255), 2.0, "")
    np.testing.assert_array_equal(e.position, [1.5, -2.0, 3.25])
    pd = igtl.decode(bytes.fromhex(GOLDEN["POLYDATA"]))
    np.testing.assert_array_equal(pd.points, [[0, 0, 0], [0, 0, 1], [0, 0.5, 2]])
    assert [c.tolist() for c in pd.lines] == [[0, 1, 2]]
    pos = igtl.decode(bytes.fromhex(GOLDEN["POSITION"]))
    np.testing.assert_array_equal(pos.quaternion, [1, 0, 0, 0])
    st_ = igtl.decode(bytes.fromhex(GOLDEN["STATUS"]))
    assert (st_.code, st_.status_string) == (1, "ok")


def test_pyigtl_packs_the_same_bytes():
    """Where pyigtl follows the specification (TRANSFORM, STRING, POINT, POLYDATA lines),
    its bytes equal ours; its POSITION is not the standard 28-byte body (see docs)."""
    import pyigtl  # a test dependency (pyproject [test])

    ours = golden_messages()
    theirs = {
        "TRANSFORM": pyigtl.TransformMessage(MATRIX, timestamp=TS, device_name="Sensor0ToTracker"),
        "STRING": pyigtl.StringMessage("ok", timestamp=TS, device_name="CatheterStatus"),
        "POINT": pyigtl.PointMessage(positions=[1.5, -2.0, 3.25], names="Contact1",
                                     groups="Contact", rgba_colors=[255, 0, 0, 255],
                                     diameters=2.0, timestamp=TS,
                                     device_name="CatheterContacts"),
        "POLYDATA": pyigtl.PolyDataMessage(points=ours["POLYDATA"].points,
                                           lines=np.array([3, 0, 1, 2]), timestamp=TS,
                                           device_name="CatheterShape"),
    }
    for kind, msg in theirs.items():
        assert msg.pack().hex() == igtl.pack_message(ours[kind]).hex(), kind
    pos = pyigtl.PositionMessage([1.0, 2, 3], [0.0, 0, 0, 1], timestamp=TS, device_name="Tip")
    assert len(pos.pack()) - igtl.HEADER_SIZE != 28


# ------------------------------------------------------------------ round trips
finite32 = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False, width=32)
names = st.text(alphabet=st.characters(min_codepoint=33, max_codepoint=126), min_size=1,
                max_size=20)


@given(names, st.lists(finite32, min_size=12, max_size=12),
       st.floats(min_value=1, max_value=4e9, allow_nan=False))
@settings(max_examples=60, deadline=None)
def test_transform_round_trip(name, values, ts):
    m = np.eye(4)
    m[:3] = np.reshape(values, (3, 4))
    out = igtl.decode(igtl.pack_message(igtl.TransformMessage(name, m, ts)))
    assert out.device_name == name
    np.testing.assert_array_equal(out.matrix, m)  # float32 values survive exactly
    assert abs(out.timestamp_s - ts) <= 2.0**-32 * 2 + 1e-9 * abs(ts)


@given(st.integers(min_value=0, max_value=60), st.integers(min_value=0, max_value=3),
       st.integers(min_value=0, max_value=2**31))
@settings(max_examples=40, deadline=None)
def test_polydata_round_trip(n, n_attr, seed):
    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=100, size=(n, 3)).astype(np.float32).astype(np.float64)
    lines = tuple(rng.integers(0, n, size=rng.integers(1, 6)) for _ in range(3)) if n else ()
    verts = (np.arange(n),) if n else ()
    attrs = tuple(igtl.PolyDataAttribute(
        int(rng.choice([0x00, 0x01, 0x10])), "a" * (k + 1),
        rng.normal(size=(n, 3 if k == 1 else 1)).astype(np.float32)) for k in range(n_attr))
    msg = igtl.PolyDataMessage("Shape", pts, lines=lines, vertices=verts, attributes=attrs,
                               timestamp_s=5.0)
    out = igtl.decode(igtl.pack_message(msg))
    np.testing.assert_array_equal(out.points, pts)
    assert [c.tolist() for c in out.lines] == [c.tolist() for c in lines]
    assert [c.tolist() for c in out.vertices] == [c.tolist() for c in verts]
    assert [(a.type, a.name) for a in out.attributes] == [(a.type, a.name) for a in attrs]
    for a, b in zip(out.attributes, attrs, strict=True):
        np.testing.assert_array_equal(a.data, b.data)


@given(st.lists(st.tuples(st.text(alphabet="abcXYZ019_", max_size=64),
                          st.lists(finite32, min_size=3, max_size=3),
                          st.tuples(*[st.integers(0, 255)] * 4), finite32), max_size=5))
@settings(max_examples=40, deadline=None)
def test_point_round_trip(elements):
    pts = tuple(igtl.PointElement(nm, np.array(p), group="G", rgba=c, radius=r, owner="O")
                for nm, p, c, r in elements)
    out = igtl.decode(igtl.pack_message(igtl.PointMessage("Contacts", pts, 1.0)))
    assert len(out.points) == len(pts)
    for a, b in zip(out.points, pts, strict=True):
        assert (a.name, a.group, a.rgba, a.owner) == (b.name, b.group, b.rgba, b.owner)
        np.testing.assert_array_equal(a.position, b.position)
        assert a.radius == np.float32(b.radius)


@given(st.text(max_size=300))
@settings(max_examples=60, deadline=None)
def test_string_round_trip(text):
    out = igtl.decode(igtl.pack_message(igtl.StringMessage("S", text, 1.0)))
    assert out.text == text
    assert out.encoding == (igtl.ENCODING_ASCII if text.isascii() else igtl.ENCODING_UTF8)


@given(st.integers(0, 65535), st.integers(-2**63, 2**63 - 1),
       st.text(alphabet="abcXYZ", max_size=20), st.text(max_size=100).filter(
           lambda s: "\0" not in s))
@settings(max_examples=40, deadline=None)
def test_status_round_trip(code, sub, err, text):
    out = igtl.decode(igtl.pack_message(igtl.StatusMessage("S", code, sub, err, text, 1.0)))
    assert (out.code, out.subcode, out.error_name, out.status_string) == (code, sub, err, text)


@given(st.lists(finite32, min_size=3, max_size=3))
@settings(max_examples=20, deadline=None)
def test_position_round_trip(p):
    q = np.array([0.5, 0.5, -0.5, 0.5])
    out = igtl.decode(igtl.pack_message(igtl.PositionMessage("P", np.array(p), q, 1.0)))
    np.testing.assert_array_equal(out.position, np.array(p, dtype=np.float32))
    np.testing.assert_array_equal(out.quaternion, q)


def test_header_version_2_body_is_unwrapped():
    """Protocol v3 (header version 2): 12-byte extended header, content, metadata."""
    content = igtl.pack_body(igtl.TransformMessage("T", MATRIX))
    meta_key, meta_val = b"Unit", b"mm"
    meta_header = struct.pack(">HHHI", 1, len(meta_key), 3, len(meta_val))
    meta = meta_key + meta_val
    body = struct.pack(">HHII", 12, len(meta_header), len(meta), 42) + content + meta_header + meta
    data = igtl.pack_header("TRANSFORM", "T", 1.0, body, version=2) + body
    out = igtl.decode(data)
    np.testing.assert_array_equal(out.matrix, MATRIX)


# ------------------------------------------------------------------ malformed input
def _message_with_body(type_name: str, body: bytes) -> bytes:
    return igtl.pack_header(type_name, "Bad", 1.0, body) + body


@pytest.mark.parametrize(("type_name", "body", "match"), [
    ("TRANSFORM", b"\0" * 47, "48 bytes"),
    ("POINT", b"\0" * 135, "multiple of 136"),
    ("STRING", b"\0\x03\0\x09abc", "exceeds the body"),
    ("STRING", b"\0\x07\0\x01a", "encoding 3 or 106"),
    ("STRING", b"\0\x03\0\x01\xff", "not valid ascii"),
    ("STATUS", b"\0" * 10, "at least 30 bytes"),
    ("POSITION", b"\0" * 20, "12, 16 or 28 bytes"),
    ("POLYDATA", b"\0" * 12, "at least 40 bytes"),
    ("POLYDATA", struct.pack(">10I", 5, 0, 0, 0, 0, 0, 0, 0, 0, 0), "need 100 bytes"),
    ("POLYDATA", struct.pack(">10I", 1, 0, 0, 1, 12, 0, 0, 0, 0, 0) + b"\0" * 12
     + struct.pack(">3I", 2, 0, 7), "point index 7 >= 1"),
    ("POLYDATA", struct.pack(">10I", 2, 0, 0, 2, 12, 0, 0, 0, 0, 0) + b"\0" * 24
     + struct.pack(">3I", 2, 0, 1), "fewer cells"),
    ("POLYDATA", struct.pack(">10I", 2, 0, 0, 1, 12, 0, 0, 0, 0, 0) + b"\0" * 24
     + struct.pack(">3I", 5, 0, 1), "runs past the data"),
    ("POLYDATA", struct.pack(">10I", 2, 0, 0, 1, 16, 0, 0, 0, 0, 0) + b"\0" * 24
     + struct.pack(">4I", 2, 0, 1, 9), "values after the last cell"),
])
def test_malformed_bodies_raise(type_name, body, match):
    with pytest.raises(igtl.MalformedMessage, match=match):
        igtl.decode(_message_with_body(type_name, body))


def test_crc_mismatch_raises_and_can_be_skipped():
    data = bytearray(igtl.pack_message(igtl.TransformMessage("T", MATRIX, 1.0)))
    data[-1] ^= 0x01
    with pytest.raises(igtl.MalformedMessage, match="CRC mismatch"):
        igtl.decode(bytes(data))
    assert isinstance(igtl.decode(bytes(data), check_crc=False), igtl.TransformMessage)


@pytest.mark.parametrize(("mutate", "match"), [
    (lambda h: b"\x00\x07" + h[2:], "header version 1 or 2"),
    (lambda h: h[:2] + b"\x01" + h[3:], "printable message type"),
    (lambda h: h[:42] + struct.pack(">Q", 2**40) + h[50:], "at most"),
    (lambda h: h[:57], "58 bytes"),
])
def test_malformed_headers_raise(mutate, match):
    h = igtl.pack_message(igtl.StringMessage("S", "x", 1.0))[:igtl.HEADER_SIZE]
    with pytest.raises(igtl.MalformedMessage, match=match):
        igtl.unpack_header(mutate(h))


@pytest.mark.parametrize(("msg", "match"), [
    (igtl.TransformMessage("x" * 21, MATRIX), "at most 20 characters"),
    (igtl.TransformMessage("Sönsor", MATRIX), "ASCII device name"),
    (igtl.TransformMessage("T", np.eye(3)), r"shape \(4, 4\)"),
    (igtl.StringMessage("S", "x", encoding=5), "encoding 3"),
    (igtl.StatusMessage("S", 70000), "STATUS code"),
    (igtl.PolyDataMessage("P", np.zeros((3, 2))), r"shape \(n, 3\)"),
])
def test_bad_messages_raise_on_pack(msg, match):
    with pytest.raises(ValueError, match=match):
        igtl.pack_message(msg)


def test_bad_timestamp_and_polyline_input():
    with pytest.raises(ValueError, match="finite timestamp"):
        igtl.pack_message(igtl.StringMessage("S", "x"), timestamp_s=-1.0)
    with pytest.raises(ValueError, match=r"points_mm of shape \(n, 3\)"):
        igtl.polyline_message("P", np.zeros(3))


def test_reader_splits_stream_and_counts_bad_and_unknown():
    """Byte-at-a-time feeding yields the same messages; a bad CRC and an unknown type are
    counted and do not stop the messages after them."""
    good = igtl.pack_message(igtl.TransformMessage("T", MATRIX, 1.0))
    bad = bytearray(igtl.pack_message(igtl.StringMessage("S", "hello", 1.0)))
    bad[-1] ^= 0xFF
    unknown = _message_with_body("WHATEVER", b"12345")
    stream = good + bytes(bad) + unknown + good
    errors = []
    reader = igtl.MessageReader(on_error=errors.append)
    out = []
    for i in range(len(stream)):
        out += reader.feed(stream[i:i + 1])
    assert [type(m).__name__ for m in out] == ["TransformMessage", "UnknownMessage",
                                               "TransformMessage"]
    assert out[1].type_name == "WHATEVER" and out[1].body == b"12345"
    assert (reader.received, reader.malformed, reader.unknown) == (3, 1, 1)
    assert len(errors) == 1 and "CRC" in str(errors[0])


def test_reader_raises_on_corrupt_header():
    reader = igtl.MessageReader()
    with pytest.raises(igtl.MalformedMessage, match="header version"):
        reader.feed(b"\xff" * igtl.HEADER_SIZE)
