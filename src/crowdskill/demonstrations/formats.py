"""The service's upload file: demonstrations in one Parquet file.

One row per frame with LeRobot's frame columns, ``observation.state`` (list of float),
``action`` (list of float), ``timestamp`` (s), ``episode_index``, ``frame_index``, plus
per-episode ``mentor``, ``task``, ``source``, ``outcome`` and ``meta`` (JSON) columns on
every row: one self-contained file a mentor's client can send in one request
(``POST /v1/demonstrations``; the service checks its footer before decoding it). It is
not a LeRobot dataset (a folder with ``meta/``): datasets in the formats users have,
LeRobot v3.0, Minari and robomimic, are :mod:`.lerobot`, :mod:`.minari_io` and
:mod:`.robomimic`, and ``crowdskill import`` / ``export``.
"""
from __future__ import annotations

import json

import numpy as np

from .demonstration import Demonstration, DemonstrationError, parsed_json

_META = ("mentor", "task", "source", "outcome")


def write_parquet(demos, path):
    import pyarrow as pa
    import pyarrow.parquet as pq
    cols = {"observation.state": [], "action": [], "timestamp": [], "episode_index": [],
            "frame_index": [], **{k: [] for k in _META}, "meta": []}
    for e, d in enumerate(demos):
        n = len(d)
        cols["observation.state"].extend(d.states.tolist())
        cols["action"].extend(d.controls.tolist())
        cols["timestamp"].extend(d.t.tolist())
        cols["episode_index"].extend([e] * n)
        cols["frame_index"].extend(range(n))
        for k in _META:
            cols[k].extend([getattr(d, k)] * n)
        cols["meta"].extend([json.dumps(d.meta)] * n)
    pq.write_table(pa.table(cols), path)


_NEEDED = ("observation.state", "action", "timestamp", "episode_index")
PARQUET_NUMBERS = (*_NEEDED, "frame_index")   # the columns read_parquet reads
PARQUET_TEXT = (*_META, "meta")


def _leaves(t):
    """How many Parquet leaf columns an Arrow type is stored as (depth first)."""
    import pyarrow as pa
    if pa.types.is_struct(t):
        return sum(_leaves(t.field(i).type) for i in range(t.num_fields))
    if pa.types.is_map(t):
        return _leaves(t.key_type) + _leaves(t.item_type)
    if _is_list(t):
        return _leaves(t.value_type)
    return 1


def parquet_footer(source):
    """Per top-level column of a Parquet file, from its footer alone (nothing decoded):
    ``{name: (values, uncompressed_bytes)}`` summed over the row groups (a list column
    holds rows x its length values; the bytes include a dictionary), and the row count.
    Leaf columns map to top-level fields by position, so names with dots are safe."""
    import pyarrow.parquet as pq
    pf = pq.ParquetFile(source)
    md, schema = pf.metadata, pf.schema_arrow
    owner = [f.name for f in schema for _ in range(_leaves(f.type))]
    out = {f.name: [0, 0] for f in schema}
    for g in range(md.num_row_groups):
        rg = md.row_group(g)
        for j in range(rg.num_columns):
            c = out[owner[j]]
            c[0] += rg.column(j).num_values
            c[1] += rg.column(j).total_uncompressed_size
    return {k: tuple(v) for k, v in out.items()}, md.num_rows


def read_parquet(path):
    """The episodes of an upload Parquet file (:func:`write_parquet`'s columns) as
    demonstrations. Only those columns are read; the per-episode text stays
    dictionary-encoded and only each episode's first row of it is decoded (a small file
    may repeat one long string on every row)."""
    import pyarrow.parquet as pq
    schema = pq.ParquetFile(path).schema_arrow
    names = set(schema.names)
    for need in _NEEDED:
        if need not in names:
            raise DemonstrationError(need, f"column missing from {path}")
    for k in ("observation.state", "action"):
        t = schema.field(k).type
        if not _is_list(t) or not _numeric(t.value_type):
            raise DemonstrationError(k, f"a list of numbers per row, not {t}")
    for k in ("timestamp", "episode_index", "frame_index"):
        if k in names and not _numeric(schema.field(k).type):
            raise DemonstrationError(k, f"a number per row, not {schema.field(k).type}")
    text = [k for k in PARQUET_TEXT if k in names]
    tab = pq.read_table(path, columns=[k for k in (*PARQUET_NUMBERS, *text)
                                       if k in names], read_dictionary=text)
    ep = np.asarray(tab.column("episode_index").to_numpy())
    order = np.lexsort((np.asarray(tab.column("frame_index")) if "frame_index" in names
                        else np.arange(len(ep)), ep))
    state = tab.column("observation.state").to_pylist()
    action = tab.column("action").to_pylist()
    ts = np.asarray(tab.column("timestamp").to_numpy(), np.float64)
    out = []
    for e in np.unique(ep):
        idx = order[ep[order] == e]
        i0 = int(idx[0])
        kw = {k: tab.column(k)[i0].as_py() for k in _META if k in names}
        meta = (parsed_json(tab.column("meta")[i0].as_py(), "meta", f"episode {e}", dict)
                if "meta" in names else {})
        meta.setdefault("episode_index", int(e))
        out.append(Demonstration(ts[idx], [state[i] for i in idx], [action[i] for i in idx],
                                 meta=meta, **kw))
    return out


def _numeric(t):
    import pyarrow as pa
    return pa.types.is_integer(t) or pa.types.is_floating(t)


def _is_list(t):
    import pyarrow as pa
    return pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t)
