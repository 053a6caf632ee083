"""Compiled CRC-64/ECMA-182 for large OpenIGTLink bodies (slicing by 16).

The POLYDATA of a centreline (533 points with two point scalars: ~13 kB) is the largest body
the stream sends, once per frame; crcmod's byte-at-a-time C loop takes ~40 us on it, this
kernel ~9 us (16 bytes per iteration through 16 tables, the lookups independent). Same
polynomial, MSB first, init 0, no final XOR (:func:`cathsense.stream.igtl.crc64`; the tests
compare the two on random data and the check value of b"123456789").

numba is imported only with this module: :func:`cathsense.stream.igtl.use_compiled_crc`
loads it (the stream's OpenIGTLink sink does, before the stream starts).
"""

from __future__ import annotations

import numba
import numpy as np

#: CRC-64/ECMA-182 polynomial (x^64 implicit).
ECMA_182_POLY = 0x42F0E1EBA9EA3693


def _tables() -> np.ndarray:
    """16 x 256 tables: row k is the CRC of a byte followed by k zero bytes."""
    t0 = np.empty(256, dtype=np.uint64)
    for byte in range(256):
        crc = byte << 56
        for _ in range(8):
            crc = ((crc << 1) ^ ECMA_182_POLY) if crc & (1 << 63) else (crc << 1)
            crc &= (1 << 64) - 1
        t0[byte] = crc
    tab = np.empty((16, 256), dtype=np.uint64)
    tab[0] = t0
    for k in range(1, 16):
        prev = tab[k - 1]
        tab[k] = (prev << np.uint64(8)) ^ t0[(prev >> np.uint64(56)).astype(np.int64)]
    return tab


TABLES = _tables()


@numba.njit(cache=True)
def crc64_slicing16(data, tab):
    """CRC-64/ECMA-182 of ``data`` (uint8 array) with the 16 tables ``tab``."""
    crc = np.uint64(0)
    n = data.shape[0]
    i = 0
    s8 = np.uint64(8)
    mask = np.uint64(0xFF)
    while i + 16 <= n:
        a = np.uint64(0)
        b = np.uint64(0)
        for j in range(8):
            a = (a << s8) | np.uint64(data[i + j])
            b = (b << s8) | np.uint64(data[i + 8 + j])
        a ^= crc
        crc = (tab[15, (a >> np.uint64(56)) & mask] ^ tab[14, (a >> np.uint64(48)) & mask]
               ^ tab[13, (a >> np.uint64(40)) & mask] ^ tab[12, (a >> np.uint64(32)) & mask]
               ^ tab[11, (a >> np.uint64(24)) & mask] ^ tab[10, (a >> np.uint64(16)) & mask]
               ^ tab[9, (a >> s8) & mask] ^ tab[8, a & mask]
               ^ tab[7, (b >> np.uint64(56)) & mask] ^ tab[6, (b >> np.uint64(48)) & mask]
               ^ tab[5, (b >> np.uint64(40)) & mask] ^ tab[4, (b >> np.uint64(32)) & mask]
               ^ tab[3, (b >> np.uint64(24)) & mask] ^ tab[2, (b >> np.uint64(16)) & mask]
               ^ tab[1, (b >> s8) & mask] ^ tab[0, b & mask])
        i += 16
    while i < n:
        crc = tab[0, ((crc >> np.uint64(56)) ^ np.uint64(data[i])) & mask] ^ (crc << s8)
        i += 1
    return crc


def crc64(data) -> int:
    """CRC-64/ECMA-182 of a bytes-like ``data`` (compiled)."""
    return int(crc64_slicing16(np.frombuffer(data, dtype=np.uint8), TABLES))
