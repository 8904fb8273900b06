"""A library's published snapshot: everything a route query or a robot needs (cells,
the index, segments, edge counters, statistics), as one ``.npz`` in bytes. The builder publishes one as the log advances (:mod:`.builder`); readers load the
newest with :meth:`~.knowledge.KnowledgeLibrary.from_snapshot` and never wait for the
builder. The raw log stays in the store: a snapshot holds no demonstration (its size stays
bounded, as the library's does, however long the log grows).
"""
from __future__ import annotations

import io
import json

import numpy as np

from .store import pack_points, snapshot_bytes

FORMAT = "crowdskill-library-snapshot"
FORMAT_VERSION = 1


class ReadOnly(RuntimeError):
    """A snapshot is read; the library's one builder writes."""


def dump(lib, entries):
    """The snapshot of ``lib`` (a :class:`KnowledgeLibrary`) reflecting the log's first
    ``entries`` entries, as bytes."""
    segs = sorted(lib.segments(), key=lambda s: s.id)
    blobs = [pack_points(s.t, s.states, s.controls) for s in segs]
    edges = sorted(lib.edges())
    stats = [lib.edge_stats(a, b) for a, b in edges]
    counters = [(a, b, e["seen"], e["successes"]) for (a, b), e in zip(edges, stats)]
    st = lib.stats()
    header = {"format": FORMAT, "version": FORMAT_VERSION, "entries": int(entries),
              "params": lib.params(), "next_segment": lib.next_segment_id,
              "demonstrations": st["demonstrations"],
              "bytes": {k: st[k] for k in ("bytes", "log_bytes", "file_bytes")},
              "segment_text": [[s.outcome, s.mentor, s.source] for s in segs]}
    arrays = dict(
        header=np.frombuffer(json.dumps(header).encode(), np.uint8),
        cells=np.ascontiguousarray(lib.cell_states, np.float64),
        seg_int=np.array([(s.id, s.demo_id, s.src, s.dst, s.start) for s in segs],
                         np.int64).reshape(-1, 5),
        seg_duration=np.array([s.duration for s in segs], np.float64),
        seg_offsets=np.cumsum([0] + [len(b) for b in blobs]).astype(np.int64),
        seg_data=np.frombuffer(b"".join(blobs), np.uint8),
        edges=np.array(counters, np.int64).reshape(-1, 4),
        # pre-allocated cells are located by exact search, rebuilt from the cells
        index=np.frombuffer(snapshot_bytes(lib.index) if lib.preallocated is None else b"",
                            np.uint8))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


class SnapshotStore:
    """The read side of a store, answered from a snapshot's bytes (what
    :class:`KnowledgeLibrary` loads from); every write raises :class:`ReadOnly`."""

    writer = False

    def __init__(self, data):
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                a = {k: z[k] for k in z.files}
            self.header = json.loads(bytes(a.pop("header")).decode())
        except Exception as e:  # bytes that are not a snapshot
            raise ValueError(f"not a crowdskill library snapshot ({e})") from None
        if self.header.get("format") != FORMAT or self.header.get("version") != FORMAT_VERSION:
            raise ValueError("not a crowdskill library snapshot of a supported version")
        self.a = a
        self.entries = int(self.header["entries"])

    def __str__(self):
        return f"library snapshot of the log's first {self.entries} entries"

    def get(self, key, default=None):
        return {"params": self.header["params"],
                "next_segment": self.header["next_segment"]}.get(key, default)

    def cells(self):
        C = self.a["cells"]
        return list(range(len(C))), list(C)

    def segments(self):
        off, data = self.a["seg_offsets"], self.a["seg_data"]
        return [(*map(int, ints), float(dur), text[0], data[off[i]:off[i + 1]].tobytes(),
                 text[1], text[2])
                for i, (ints, dur, text) in enumerate(zip(
                    self.a["seg_int"], self.a["seg_duration"], self.header["segment_text"]))]

    def edges(self):
        return [tuple(map(int, r)) for r in self.a["edges"]]

    def count_built(self):
        return int(self.header["demonstrations"])

    def snapshot(self):
        return io.BytesIO(self.a["index"].tobytes()) if len(self.a["index"]) else None

    def demonstration_summaries(self, mentor=None):
        raise ReadOnly("a snapshot lists no demonstrations; read the store's log")

    def demonstration_ids(self, include_deleted=False):
        raise ReadOnly("a snapshot lists no demonstrations; read the store's log")

    def library_bytes(self):
        return self.header["bytes"]["bytes"]

    def log_bytes(self):
        return self.header["bytes"]["log_bytes"]

    def bytes(self):
        return self.header["bytes"]["file_bytes"]

    def load_demonstration(self, demo_id, D, C):
        raise ReadOnly("a snapshot holds no demonstration's points; read the store's log")

    def find_idempotent(self, key):
        raise ReadOnly("uploads go to the store's log, not to a snapshot")

    def transaction(self):
        raise ReadOnly("a library snapshot is read-only; its builder writes the library")

    def withdraw(self, demo_id):
        raise ReadOnly("deletions go to the store's log, not to a snapshot")

    def save_snapshot(self, index):
        pass

    def close(self):
        pass
