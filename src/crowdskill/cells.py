"""Data-oriented discretization (paper §3): cells allocated along the demonstrations.

Every demonstration is cut into segments of ``segment_points`` data points; the states
at the segment boundaries are the candidate cells, each proposed to the cell index,
which merges it into an existing cell within the cell size t or makes it a new one.

In which order? The paper's: as the demonstrations arrive (:meth:`CellAllocator.allocate`,
the first demonstration seeds the cells). Then the cells, and with them the arcs of the
routing graph, depend on the arrival order: the same 50 bottle demonstrations in
another order solved 1 or 13 of 20 starts. :meth:`CellAllocator.allocate_many` offers a
batch's boundaries in an order of their own (:func:`cover_order`: the densest first),
so a batch gives the same cells whatever order its demonstrations came in, and every
boundary joins its nearest cell (docs/design.md, "Cells that do not depend on the
order").
"""
from __future__ import annotations

import numpy as np

from .index import DualGraphIndex
from .space import StateSpace


def segment_bounds(n_points, segment_points):
    """Boundary indices 0, s, 2s, ..., n - 1 of a demonstration of ``n_points`` points:
    segment k runs from bounds[k] to bounds[k + 1] inclusive."""
    if n_points < 2:
        raise ValueError("a demonstration needs at least two points to segment")
    b = np.arange(0, n_points - 1, segment_points)
    return np.append(b, n_points - 1)


class CellAllocator:
    """Allocates cells from demonstrations.

    Parameters
    ----------
    space : StateSpace
        States are normalised by it before the index sees them.
    cell_size : float
        Cell size t in normalised units (1 = a dimension's whole range).
    segment_points : int
        Data points per segment.
    index : optional cell index; default a :class:`DualGraphIndex` with ``index_params``.
    """

    def __init__(self, space: StateSpace, cell_size, segment_points=10, index=None,
                 **index_params):
        if int(segment_points) < 1:
            raise ValueError(f"segment_points must be >= 1, got {segment_points}")
        self.space = space
        self.cell_size = float(cell_size)
        self.segment_points = int(segment_points)
        self.index = index if index is not None else DualGraphIndex(
            space.encoded_dim, cell_size, **index_params)

    def __len__(self):
        return len(self.index)

    def allocate(self, states):
        """Propose the boundary states of one demonstration (N, D) in order.

        Returns ``(bounds, cells, created)``: boundary indices, the cell of each boundary
        state, and whether it created that cell. Each proposal starts from the previous
        boundary's cell (states along a trajectory are coherent).
        """
        bounds = segment_bounds(len(states), self.segment_points)
        Z = self.space.encode(np.asarray(states)[bounds])
        cells, created = self.index.propose_batch(Z, chain=True)
        return bounds, cells, created

    def allocate_many(self, states_list):
        """Propose the boundary states of several demonstrations ((N_k, D) each) in the
        order :func:`cover_order` gives, then give each boundary its nearest cell.

        Returns, per demonstration, ``(bounds, cells, new_cells, new_rows)``: boundary
        indices, each boundary's cell, the ids of the cells its boundaries created and
        which boundaries (indices into ``bounds``) created them."""
        bounds = [segment_bounds(len(s), self.segment_points) for s in states_list]
        if not bounds:
            return []
        Z = np.vstack([self.space.encode(np.asarray(s)[b]) for s, b in zip(states_list, bounds)])
        order = cover_order(Z, self.cell_size)
        merged, created = np.empty(len(Z), np.int64), np.zeros(len(Z), bool)
        merged[order], created[order] = self.index.propose_batch(Z[order], chain=False)
        # a centre made after a boundary merged may lie nearer to it than its own
        near, d = self.index.locate_batch(Z, hints=merged)
        d_own = np.sqrt(((self.index.centres[merged] - Z) ** 2).sum(1))
        cells = np.where(d < d_own, near, merged)
        out, k = [], 0
        for b in bounds:
            sl = slice(k, k + len(b))
            rows = np.flatnonzero(created[sl])
            out.append((b, cells[sl], merged[sl][rows], rows))
            k += len(b)
        return out

    def locate(self, state, hint=-1):
        """The cell of one state: ``(cell, distance in units of t)``."""
        c, d = self.index.locate(self.space.encode(state), hint)
        return c, d / self.cell_size

    def fit(self, demonstrations, seed=0):
        """Allocate cells from a list of state arrays: a randomly chosen one first, then
        the others in order. Returns the new cells each one created, in that order, and
        the order."""
        order = list(range(len(demonstrations)))
        if order:
            first = int(np.random.default_rng(seed).integers(len(order)))
            order.insert(0, order.pop(first))
        new = [int(self.allocate(demonstrations[i])[2].sum()) for i in order]
        return new, order


def cover_order(Z, radius):
    """The order in which to offer points (n, E) to a merge-within-``radius`` allocation
    so that the cells depend on the set of points, not on the order they came in: the
    point with the most others within ``radius`` first (dense places get the centres),
    ties by the coordinates."""
    from scipy.spatial import cKDTree
    Z = np.asarray(Z, np.float64)
    counts = cKDTree(Z).query_ball_point(Z, radius, return_length=True)
    return np.lexsort(tuple(Z.T[::-1]) + (-np.asarray(counts),))


CELL_SIZE_FACTORS = (1.0, 2 ** 0.5, 2.0, 2 ** 1.5)


def data_scale(space, demonstrations, segment_points, quantile=0.9):
    """How far apart the mentors are: over every segment boundary of every
    demonstration (state arrays), the distance (normalised) to the nearest boundary of
    another demonstration; its ``quantile``. Cells must be about this large for the
    demonstrations of different mentors to share cells, which is what lets routes
    stitch them."""
    from scipy.spatial import cKDTree
    Z = [space.encode(np.asarray(s)[segment_bounds(len(s), segment_points)])
         for s in demonstrations]
    if len(Z) < 2:
        raise ValueError("the data scale needs at least two demonstrations")
    owner = np.concatenate([np.full(len(z), i) for i, z in enumerate(Z)])
    A = np.vstack(Z)
    tree = cKDTree(A)
    k = min(len(A), 64)
    d, j = tree.query(A, k=k)
    other = owner[j] != owner[:, None]
    first = np.where(other.any(1), np.argmax(other, axis=1), -1)
    near = np.where(first >= 0, d[np.arange(len(A)), np.maximum(first, 0)], np.nan)
    if np.isnan(near).any():  # more than k points of one demonstration in the way
        miss = np.flatnonzero(np.isnan(near))
        for i in miss:
            rest = owner != owner[i]
            near[i] = np.sqrt(((A[rest] - A[i]) ** 2).sum(1).min())
    return float(np.quantile(near, quantile))


def segment_scale(space, demonstrations, segment_points, quantile=0.5):
    """How far a segment reaches: the ``quantile`` of the distance (normalised) between
    consecutive segment boundaries of each demonstration (state arrays). For a dense
    dataset (thousands of demonstrations over the same states) :func:`data_scale` falls
    toward zero as data grow, and cells that small cut every route into crumbs; cells
    about a segment's reach connect each cell to the next along the motions."""
    d = [np.sqrt((np.diff(space.encode(np.asarray(s)[segment_bounds(len(s), segment_points)]),
                          axis=0) ** 2).sum(1)) for s in demonstrations]
    d = np.concatenate(d) if d else np.zeros(0)
    if not len(d):
        raise ValueError("the segment scale needs at least one demonstration")
    return float(np.quantile(d, quantile))


def suggest_cell_sizes(space, demonstrations, segment_points, factors=CELL_SIZE_FACTORS):
    """The candidate cell sizes of the documented rule: the :func:`data_scale` times
    ``factors`` (1, sqrt 2, 2, 2 sqrt 2). Tuning rollouts choose among them."""
    s = data_scale(space, demonstrations, segment_points)
    return [round(s * f, 5) for f in factors]
