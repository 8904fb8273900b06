"""A knowledge library's memory and its store: the cells, index and archive loaded from
the store (SQLite, PostgreSQL or a published snapshot), the index snapshot written
back, and a library's travel as its snapshot. :class:`~.knowledge.KnowledgeLibrary`
writes; this layer only loads and persists."""
from __future__ import annotations

import numpy as np

from ..cells import CellAllocator
from ..index import ExactIndex
from .archive import SegmentArchive, Segment
from .store import load_index, redact, unpack_points
from .view import LibraryView


class StoredLibrary(LibraryView):
    """A library's memory, loaded from its ``_store``. A subclass sets, before
    :meth:`_load`: ``space``, ``controls``, ``cell_size``, ``segment_points``, the
    archive's bounds ``max_segments_per_edge`` and ``max_segments_per_cell``,
    ``index_params``, ``preallocated``, ``policy``, ``path``, ``_router`` and ``_store``;
    and defines ``from_snapshot(data)``."""

    def _load(self):
        """Memory (cells, index, archive) from the store."""
        ids, states = self._store.cells()
        S = np.array(states).reshape(len(states), self.space.dim)
        if ids and ids != list(range(len(ids))):
            raise ValueError(f"{self._store_name()}: cell ids are not contiguous")
        self._cell_states = S
        Z = (self.space.encode(S).astype(np.float32) if len(S)
             else np.zeros((0, self.space.encoded_dim), np.float32))
        self._alloc = CellAllocator(self.space, self.cell_size, self.segment_points,
                                    index=self._index_of(Z), **self.index_params)
        self._archive = SegmentArchive(self.space, self.max_segments_per_edge,
                                       self.max_segments_per_cell, self.policy)
        for row in self._store.segments():
            sid, demo_id, src, dst, start, dur, outcome, blob, mentor, source = row
            t, x, u = unpack_points(blob, self.space.dim, self.controls.dim)
            self._archive.restore(Segment(sid, demo_id, src, dst, start, t, x, u, outcome,
                                          mentor, source))
        self._archive.restore(None, self._store.edges())
        # ids of segments a full edge dropped are not handed out again
        self._archive.next_id = max(self._archive.next_id, self._store.get("next_segment", 1))
        self._n_demos = self._store.count_built()
        self._router.invalidate()

    def _store_name(self):
        return redact(self.path) if self.path is not None else "library in memory"

    def _index_of(self, Z):
        if self.preallocated is not None:
            return ExactIndex.preallocated(Z, self.cell_size)
        return load_index(Z, self.cell_size, self._store.snapshot(), **self.index_params)

    def checkpoint(self):
        """Write the index snapshot (makes the next open fast)."""
        if self.path is not None and self.preallocated is None:
            self._store.save_snapshot(self._alloc.index)

    def publish_snapshot(self, keep=3):
        """Publish this library's snapshot (:mod:`.snapshot`) in its store, the newest
        ``keep`` kept: what readers that never wait for the builder load. Returns
        ``(version, log entries it reflects)``."""
        from .snapshot import dump
        n = self._store.applied_count()
        return self._store.publish(dump(self, n), n, keep), n

    def close(self):
        try:
            self.checkpoint()
        finally:
            self._store.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __reduce__(self):
        """A library travels (pickle, a Ray worker) as its snapshot (:mod:`.snapshot`):
        the receiver gets the same cells, index and segments, read-only, in
        milliseconds. A library file or server connection cannot travel, and a worker on
        another machine could not reach it; rebuilding from the raw log there (as it
        used to) cost each Ray worker seconds per library."""
        from .snapshot import dump
        return (type(self).from_snapshot, (dump(self, self._store.applied_count()),))

