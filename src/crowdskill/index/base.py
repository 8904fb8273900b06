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
    """The protocol every cell index honours, over points in R^dim with cell size t
    (float32 points; cell ids are 0, 1, ... in creation order).

    - ``propose(x, hint=-1) -> (cell, created)``: the allocation rule (merge into a cell
      within t, else a new cell); ``propose_batch(X, chain=False, hints=None) -> (cells,
      created)`` does rows in order (``chain``: each row starts from the last one's cell).
    - ``locate(x, hint=-1) -> (cell, distance)``: the nearest cell; ``locate_batch``.
    - ``insert_batch(X)``: new cells at these points, no merging (rebuilding from stored
      cells).
    - ``neighbours(cell, k=None) -> int64 ids``: the cells adjacent to ``cell`` in the
      index's own neighbourhood (never ``cell``), at most ``k``.
    - ``centres``: (n_cells, dim) read-only; ``stats() -> dict`` with at least "cells".
    - ``save(path)`` and ``load(path)``, which raises ValueError for any file it cannot
      trust (foreign, truncated, or arrays that disagree with each other).

    ``tests/test_index.py`` checks the protocol once against every index type.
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

    def propose(self, x, hint=-1):
        raise NotImplementedError

    def propose_batch(self, X, chain=False, hints=None):
        raise NotImplementedError

    def locate(self, x, hint=-1):
        raise NotImplementedError

    def locate_batch(self, X, chain=False, hints=None):
        raise NotImplementedError

    def insert_batch(self, X):
        raise NotImplementedError

    def neighbours(self, cell, k=None):
        raise NotImplementedError

    @property
    def centres(self):
        raise NotImplementedError

    def stats(self):
        return {"cells": len(self)}

    def save(self, path):
        raise NotImplementedError

    @classmethod
    def load(cls, path):
        raise NotImplementedError

    def _check_cell(self, cell):
        if not 0 <= int(cell) < len(self):
            raise IndexError(f"cell {cell} is not in this index ({len(self)} cells)")
        return int(cell)

    def __repr__(self):
        return f"{type(self).__name__}(dim={self.dim}, cell_size={self.cell_size:g}, cells={len(self)})"
