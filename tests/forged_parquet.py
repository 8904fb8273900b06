"""A Parquet file whose footer under-counts its data pages (for the service's tests).

A genuine file of ``write_parquet``'s columns is written with its ``observation.state``
lists ``width`` values a row, in one data page; then each row group's footer entry for
that column (``ColumnMetaData.num_values``) is rewritten to claim ``claim`` values a row.
Arrow's page reader stops once it has seen the claimed count but decodes the whole page
it stops in, so every value is decoded. The footer (Thrift compact protocol) is parsed
field by field, each integer kept with its byte span under its path of field ids and
list indices: ``(4, g, 1, j, 3, 5)`` is row_groups[g].columns[j].meta_data.num_values,
``(4, g, 3)`` row_groups[g].num_rows.
"""
import io
import struct

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

FIXED = {1: 0, 2: 0, 3: 1, 7: 8}   # bool (in the type nibble), byte, double: bytes


def _varint(b, i):
    n = s = 0
    while True:
        n, s, i = n | (b[i] & 0x7F) << s, s + 7, i + 1
        if b[i - 1] < 0x80:
            return n, i


def _unzigzag(n):
    return (n >> 1) ^ -(n & 1)


def _zigzag_varint(n):
    n, out = (n << 1) ^ (n >> 63), bytearray()
    while True:
        out.append(n & 0x7F | (0x80 if n > 0x7F else 0))
        n >>= 7
        if not n:
            return bytes(out)


def _walk(b, i, t, path, ints):
    """Skip one value of compact type ``t`` at ``b[i]``, keeping its integers in
    ``ints[path] = (start, end, value)``; returns where it ends."""
    if t in FIXED:
        return i + FIXED[t]
    if t in (4, 5, 6):  # i16, i32, i64
        n, j = _varint(b, i)
        ints[path] = (i, j, _unzigzag(n))
        return j
    if t == 8:  # binary
        n, j = _varint(b, i)
        return j + n
    if t in (9, 10):  # list, set: size nibble (15: a varint follows), element type
        size, et, i = b[i] >> 4, b[i] & 15, i + 1
        if size == 15:
            size, i = _varint(b, i)
        for k in range(size):
            i = i + 1 if et in (1, 2) else _walk(b, i, et, path + (k,), ints)
        return i
    if t != 12:
        raise ValueError(f"Thrift type {t} is not in a Parquet footer")
    fid = 0  # struct: (id delta | type) headers up to a stop byte
    while b[i]:
        d, ft, i = b[i] >> 4, b[i] & 15, i + 1
        if not d:
            n, i = _varint(b, i)
            d = _unzigzag(n) - fid
        fid += d
        i = _walk(b, i, ft, path + (fid,), ints)
    return i + 1


def forged_parquet(rows=20_000, width=100, claim=2):
    """The file's bytes: ``rows`` rows whose state lists hold ``width`` values, its
    footer claiming ``claim`` a row."""
    state = pa.ListArray.from_arrays(np.arange(rows + 1, dtype=np.int32) * width,
                                     np.zeros(rows * width))
    cols = {"observation.state": state, "action": [[0.0]] * rows,
            "timestamp": 0.01 * np.arange(rows), "episode_index": np.zeros(rows, int),
            "frame_index": np.arange(rows)}
    buf = io.BytesIO()
    pq.write_table(pa.table(cols), buf, compression="zstd", data_page_size=2 ** 30,
                   max_rows_per_page=rows)
    raw, ints = buf.getvalue(), {}
    n = struct.unpack("<I", raw[-8:-4])[0]
    footer = raw[-8 - n:-8]
    _walk(footer, 0, 12, (), ints)
    groups = [p[1] for p in ints if len(p) == 3 and p[0] == 4 and p[2] == 3]
    for g in sorted(groups, reverse=True):  # back to front: earlier spans stay valid
        i, j, _ = ints[(4, g, 1, 0, 3, 5)]  # leaf 0: observation.state
        footer = footer[:i] + _zigzag_varint(ints[(4, g, 3)][2] * claim) + footer[j:]
    return raw[:-8 - n] + footer + struct.pack("<I", len(footer)) + b"PAR1"
