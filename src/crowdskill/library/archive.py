"""The segment archive: the library's routing edges and their data, in memory, bounded.

A demonstration cut at its cell boundaries gives segments a -> b (a: the cell of its
first point, b: the cell of its last). An edge keeps at most ``max_per_edge`` segments
and a cell at most ``max_per_cell`` outgoing ones; a new segment on a full edge or cell
competes with the archived segment most like it, and the policy's rank decides which of
the two stays (:class:`~.policy.CrowdPolicy`). Storage is then bounded by the number of
cells times the cell cap, whatever the number of demonstrations.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Segment:
    """An archived piece of one demonstration: points ``t`` (n,) in s from 0, ``states``
    (n, D), ``controls`` (n, C), from cell ``src`` to cell ``dst``; ``start`` is the
    index of its first point in the demonstration."""
    id: int
    demo_id: int
    src: int
    dst: int
    start: int
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    outcome: str
    mentor: str
    source: str
    shape: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def duration(self):
        return float(self.t[-1] - self.t[0])


def cut_segments(space, demo, bounds, cells):
    """The segments of ``demo`` between consecutive ``bounds`` (point indices) with the
    ``cells`` of those boundaries; ids are given when they are archived."""
    segs = []
    for k in range(len(bounds) - 1):
        a, b = bounds[k], bounds[k + 1]
        segs.append(Segment(0, 0, int(cells[k]), int(cells[k + 1]), int(a),
                            demo.t[a:b + 1] - demo.t[a], demo.states[a:b + 1],
                            demo.controls[a:b + 1], demo.outcome, demo.mentor, demo.source))
    # the shape features of the archive's competition, in one vectorised pass
    idx = _shape_index(bounds[:-1], bounds[1:])
    F = space.encode(demo.states[idx.ravel()]).reshape(len(segs), -1)
    for sg, f in zip(segs, F):
        sg.shape = f
    return segs


def _shape_index(first, last):
    """The 4 points of a segment's shape: first, at a third, at two thirds, last."""
    n = last - first
    return np.stack([first, first + n // 3, first + (2 * n) // 3, last], axis=-1)


def segment_shape(space, s):
    """A segment's states at its 4 shape points, normalised and flattened: what the
    competition for a full edge compares."""
    if s.shape is None:
        s.shape = space.encode(s.states[_shape_index(0, len(s.t) - 1)]).ravel()
    return s.shape


class SegmentArchive:
    """Segments by id, the edges (src, dst) they form, and per-edge counters.

    Parameters
    ----------
    space : StateSpace
        Normalises the states the competition compares.
    max_per_edge, max_per_cell : int
        The caps (see the module docstring).
    policy : object with ``rank(segment)``
        Of two competing segments the one of lower rank is dropped.
    """

    def __init__(self, space, max_per_edge, max_per_cell, policy):
        self.space = space
        self.max_per_edge = int(max_per_edge)
        self.max_per_cell = int(max_per_cell)
        self.policy = policy
        self._segments = {}            # id -> Segment
        self._edges = {}               # (src, dst) -> [segment ids]
        self._edge_stats = {}          # (src, dst) -> [seen, successes]
        self._from_cell = {}           # src -> set of (src, dst)
        self._cell_count = {}          # src -> number of segments leaving it
        self.next_id = 1

    # -- queries -------------------------------------------------------------------------
    def __len__(self):
        return len(self._segments)

    def __contains__(self, sid):
        return sid in self._segments

    def __getitem__(self, sid) -> Segment:
        return self._segments[sid]

    def ids(self):
        return list(self._segments)

    def values(self):
        return self._segments.values()

    def edges(self):
        """The (src, dst) pairs that hold at least one segment."""
        return self._edges.keys()

    def edge(self, src, dst):
        return list(self._edges.get((src, dst), ()))

    def from_cell(self, cell):
        """The ids of the segments leaving ``cell``, by destination cell, then by id."""
        # Sorted, not the set's own order: a set's order depends on its history, so a
        # snapshot copy (a Ray worker's library) would feed the GP its rows in another
        # order and its controls would differ in the last bits, then in the outcome.
        return [sid for key in sorted(self._from_cell.get(cell, ()))
                for sid in self._edges.get(key, ())]

    def edge_stats(self, src, dst):
        seen, succ = self._edge_stats.get((src, dst), (0, 0))
        return {"seen": seen, "successes": succ, "kept": len(self._edges.get((src, dst), ()))}

    def edge_counters(self, keys):
        """``(src, dst, seen, successes)`` rows for the edges ``keys`` (for the store)."""
        return [(a, b, *self._edge_stats[(a, b)]) for a, b in keys]

    # -- changes -------------------------------------------------------------------------
    def restore(self, segment, edge_counters=()):
        """Put back a stored segment (its id kept) or stored edge counters, as loaded."""
        if segment is not None:
            self._put(segment)
            self.next_id = max(self.next_id, segment.id + 1)
        for src, dst, seen, succ in edge_counters:
            self._edge_stats[(src, dst)] = [seen, succ]

    def admit(self, segments, demo_id):
        """Archive one demonstration's ``segments`` (ids assigned here), each competing
        for room on a full edge or cell. Returns ``(kept, dropped, touched)``: the new
        segments that stayed, the ids dropped (new or old), the edges counted."""
        dropped, touched = [], set()
        for s in segments:
            s.id = self.next_id
            self.next_id += 1
            s.demo_id = demo_id
            key = (s.src, s.dst)
            st = self._edge_stats.setdefault(key, [0, 0])
            st[0] += 1
            st[1] += s.outcome == "success"
            touched.add(key)
            self._put(s)
            if len(self._edges[key]) > self.max_per_edge:
                dropped.append(self._evict(s, self._edges[key]))
            elif self._cell_count[s.src] > self.max_per_cell:
                dropped.append(self._evict(s, self.from_cell(s.src)))
        kept = [s for s in segments if s.id in self._segments]
        return kept, dropped, touched

    def remove_demonstration(self, demo_id):
        """Drop every segment of one demonstration; returns their ids."""
        ids = [s.id for s in self._segments.values() if s.demo_id == demo_id]
        for sid in ids:
            self._remove(sid)
        return ids

    def _put(self, s):
        key = (s.src, s.dst)
        self._segments[s.id] = s
        self._cell_count[s.src] = self._cell_count.get(s.src, 0) + 1
        self._edges.setdefault(key, []).append(s.id)
        self._from_cell.setdefault(s.src, set()).add(key)

    def _remove(self, sid):
        s = self._segments.pop(sid)
        key = (s.src, s.dst)
        self._edges[key].remove(sid)
        self._cell_count[s.src] -= 1
        if not self._edges[key]:
            del self._edges[key]
            self._from_cell[s.src].discard(key)

    def _evict(self, new, ids):
        """The new segment ``new`` competes with the archived segment among ``ids`` whose
        shape is nearest; the lower-ranked of the two is dropped. Returns its id."""
        others = [i for i in ids if i != new.id]
        F = np.array([segment_shape(self.space, self._segments[i]) for i in others])
        d = ((F - segment_shape(self.space, new)) ** 2).sum(axis=1)
        near = self._segments[others[int(np.argmin(d))]]
        victim = near if self.policy.rank(near) < self.policy.rank(new) else new
        self._remove(victim.id)
        return victim.id
