"""The read side of a knowledge library: cells, segments, routes, stats and the raw log's
records, over the state a :class:`~.knowledge.KnowledgeLibrary` keeps in memory and in
its store. Nothing here writes."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration
from ..routing import NoRoute
from .archive import Segment
from .router import Route


class LibraryView:
    """What every library answers, read-only.

    A subclass keeps this state (the one place that writes it is
    :class:`~.knowledge.KnowledgeLibrary`): ``space`` and ``controls``
    (:class:`~crowdskill.space.StateSpace`), ``cell_size``, ``segment_points``,
    ``max_segments_per_edge``; ``_alloc`` (the :class:`~crowdskill.cells.CellAllocator`
    and its index), ``_archive`` (the :class:`~.archive.SegmentArchive`), ``_router``
    (a :class:`~.router.Router` over this view), ``_store``, ``_cell_states``
    (n_cells, D) and ``_n_demos``.
    """

    # -- cells and segments ------------------------------------------------------------
    def __len__(self):
        return len(self._alloc)

    @property
    def n_cells(self):
        return len(self._alloc)

    @property
    def next_segment_id(self):
        """The id the next archived segment gets (ids are never handed out twice)."""
        return self._archive.next_id

    @property
    def index(self):
        """The cell index (encoded centres, neighbours, locate)."""
        return self._alloc.index

    @property
    def cell_states(self):
        """Cell centres as states (n_cells, D), in the space's units."""
        return self._cell_states

    def locate(self, state, hint=-1):
        """``(cell, distance)`` of a state, the distance in units of the cell size t
        (above 1: farther than t from every cell, i.e. off-library)."""
        s = np.asarray(state, np.float64)
        if s.shape != (self.space.dim,):
            raise ValueError(f"state must have shape ({self.space.dim},), got {s.shape}")
        if not np.isfinite(s).all():
            raise ValueError("state contains NaN or inf")
        if len(self) == 0:
            raise NoRoute(0, "the library is empty")
        return self._alloc.locate(self.space.wrap(s), hint)

    def segment(self, sid) -> Segment:
        return self._archive[sid]

    def segment_ids(self):
        """Ids of every archived segment, oldest first."""
        return self._archive.ids()

    def segments(self):
        """Every archived segment, oldest first."""
        return list(self._archive.values())

    def edges(self):
        """The ``(src, dst)`` cell pairs that hold archived segments (self-loops too)."""
        return list(self._archive.edges())

    def edge_segments(self, src, dst):
        """Ids of the segments archived on the edge ``src -> dst`` (empty if none)."""
        return self._archive.edge(src, dst)

    def segments_from(self, cell):
        """Ids of the archived segments that start in ``cell``."""
        return self._archive.from_cell(cell)

    def edge_stats(self, src, dst):
        """How many segments the edge has seen, how many were successes, how many kept."""
        return self._archive.edge_stats(src, dst)

    # -- routing -------------------------------------------------------------------------
    def graph(self):
        """The routing graph (rebuilt after changes)."""
        return self._router.graph()

    def target_cells(self, goal):
        """Cells a goal (a state or a :class:`~crowdskill.goals.Region`) accepts."""
        return self._router.target_cells(goal)

    def route(self, start, goal, via=()) -> Route:
        """Synthesize a route from state ``start`` to ``goal`` (a state or a
        :class:`~crowdskill.goals.Region`) through the ordered key states ``via``, with
        Dijkstra on the routing graph. Raises :class:`NoRoute` naming the leg that cannot
        be done."""
        s_cell, s_dist = self.locate(start)
        return self._router.route_from_cell(s_cell, goal, via, start_distance=s_dist)

    def route_from_cell(self, cell, goal, via=(), start_distance=0.0, targets=None,
                        weights=None) -> Route:
        """:meth:`route` from a cell; ``targets`` may give the goal's cells, precomputed;
        ``weights`` replaces the routing graph's arc costs (see :meth:`graph`)."""
        return self._router.route_from_cell(cell, goal, via, start_distance, targets, weights)

    def stitch(self, seg_ids):
        """The state/control sequence of consecutive segments, re-timed from 0."""
        return self._router.stitch(seg_ids)

    def stats(self):
        pts = sum(len(s.t) for s in self._archive.values())
        keys = list(self._archive.edges())
        pairs = [k for k in keys if k[0] != k[1]]
        return {"cells": len(self), "edges": len(pairs), "self_loops": len(keys) - len(pairs),
                "segments": len(self._archive), "points": pts, "demonstrations": self._n_demos,
                "bytes": self._store.library_bytes(), "log_bytes": self._store.log_bytes(),
                "file_bytes": self._store.bytes(), "cell_size": self.cell_size,
                "segment_points": self.segment_points,
                "max_segments_per_edge": self.max_segments_per_edge,
                "index": self.index.stats()}

    # -- the raw log -------------------------------------------------------------------
    def demonstration(self, demo_id) -> Demonstration:
        """One logged demonstration, whole (its id in ``meta["_id"]``)."""
        d = self._store.load_demonstration(demo_id, self.space.dim, self.controls.dim)
        if d is None:
            raise KeyError(f"no demonstration {demo_id}")
        return d

    def demonstrations(self, mentor=None):
        """Summaries of the logged demonstrations (not deleted), optionally one mentor's."""
        return self._store.demonstration_summaries(mentor)

    def demonstration_status(self, demo_id):
        """``{"mentor", "built", "deleted", "new_cells"}`` of a logged demonstration, or
        None (built: the library holds its cells and segments)."""
        return self._store.log_status(demo_id)

