"""What every cell index shares: parameters, input checks, the decision rule."""
from __future__ import annotations

import numpy as np


def check_query(x, dim):
    """One state as a float32 vector of length ``dim``; ValueError otherwise.
    Finiteness is checked inside the kernels, where it costs nothing."""
    q = np.asarray(x, dtype=np.float32)
    if q.shape != (dim,):
        raise ValueError(f"state must have shape ({dim},), got {q.shape}")
    return q


def check_batch(X, dim):
    Q = np.ascontiguousarray(X, dtype=np.float32)
    if Q.ndim != 2 or Q.shape[1] != dim:
        raise ValueError(f"states must have shape (n, {dim}), got {Q.shape}")
    bad = ~np.isfinite(Q).all(axis=1)
    if bad.any():
        raise ValueError(f"states contain NaN or inf (first at row {int(np.argmax(bad))})")
    return Q


class CellIndex:
    """Interface of a cell index over points in R^dim with cell size t.

    ``propose(x) -> (cell_id, created)`` applies the allocation rule; ``locate(x) ->
    (cell_id, distance)`` finds the nearest cell. Batch forms process rows in order.
    """

    def __init__(self, dim, cell_size):
        if int(dim) != dim or int(dim) < 1:
            raise ValueError(f"dim must be a positive integer, got {dim}")
        if not (np.isfinite(cell_size) and cell_size > 0):
            raise ValueError(f"cell_size must be a positive number, got {cell_size}")
        self.dim = int(dim)
        self.cell_size = float(cell_size)

    def __len__(self):
        raise NotImplementedError

    def __repr__(self):
        return f"{type(self).__name__}(dim={self.dim}, cell_size={self.cell_size:g}, cells={len(self)})"
