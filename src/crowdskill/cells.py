"""Data-oriented discretization (paper §3): cells allocated along the demonstrations.

Every demonstration is cut into segments of ``segment_points`` data points; the states
at the segment boundaries are the candidate cells. The first demonstration allocates
the initial cells; each later one proposes its candidates to the cell index, which
merges each into an existing cell or makes it a new one.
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
