"""CRC-64/ECMA-182, as the OpenIGTLink header carries it (:mod:`cathsense.stream.igtl`).

Three implementations, one result: crcmod's C extension (when installed), a table-driven pure
Python fallback, and for large bodies, after :func:`use_compiled_crc`, the compiled
slicing-by-16 kernel of :mod:`cathsense.stream._crc` (numba is imported only then).
"""

from __future__ import annotations

_CRC_POLY = 0x42F0E1EBA9EA3693
#: CRC-64/ECMA-182 of b"123456789" (the catalogue's check value).
CRC64_CHECK = 0x6C40DF5F0B497347
_MASK64 = 0xFFFFFFFFFFFFFFFF


def _make_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 56
        for _ in range(8):
            crc = ((crc << 1) ^ _CRC_POLY) if crc & (1 << 63) else (crc << 1)
            crc &= _MASK64
        table.append(crc)
    return table


_CRC_TABLE = _make_table()


def crc64_python(data: bytes) -> int:
    """CRC-64/ECMA-182 of ``data`` in pure Python (table driven, MSB first, init 0)."""
    crc = 0
    table = _CRC_TABLE
    for b in data:
        crc = table[((crc >> 56) ^ b) & 0xFF] ^ ((crc << 8) & _MASK64)
    return crc


try:  # crcmod (a pyigtl dependency) has a C extension: ~100x faster on large bodies.
    import crcmod as _crcmod

    _crc64_fast = _crcmod.mkCrcFun(1 << 64 | _CRC_POLY, rev=False, initCrc=0, xorOut=0)
except ImportError:  # pragma: no cover - exercised only without crcmod installed
    _crc64_fast = None


#: Bodies from this size (bytes) go to the compiled CRC once :func:`use_compiled_crc` ran
#: (below it crcmod's C loop is as fast as the call into the kernel).
COMPILED_CRC_MIN_BYTES = 512
_crc64_compiled = None


def use_compiled_crc() -> bool:
    """Route large bodies (a centreline's POLYDATA, ~13 kB) to the compiled CRC of
    :mod:`cathsense.stream._crc` (slicing by 16: ~4x crcmod there). Imports numba and loads
    (or compiles, once) the kernel, so call it before a stream starts
    (:class:`cathsense.stream.sinks.IGTLSink` does). Returns True when it is in use."""
    global _crc64_compiled
    if _crc64_compiled is None:
        from cathsense.stream._crc import crc64 as compiled

        if compiled(b"123456789") != CRC64_CHECK:  # pragma: no cover - a broken build
            return False
        _crc64_compiled = compiled
    return True


def crc64(data: bytes) -> int:
    """CRC-64/ECMA-182 of ``data``, as the OpenIGTLink header carries it.

    Uses the compiled kernel for large bodies after :func:`use_compiled_crc`, else crcmod's
    C extension when installed, else :func:`crc64_python` (same result; the tests check each
    against the check value 0x6C40DF5F0B497347 of b"123456789").
    """
    if _crc64_compiled is not None and len(data) >= COMPILED_CRC_MIN_BYTES:
        return _crc64_compiled(data)
    if _crc64_fast is not None:
        return _crc64_fast(bytes(data))
    return crc64_python(data)
