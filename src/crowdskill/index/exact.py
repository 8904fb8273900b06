"""Exact reference index: the same interface, by brute force."""
from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
from numba import njit

from ._distance import sqdist
from .base import CellIndex, check_batch, check_query

FORMAT = "crowdskill.exact"


@njit(cache=True)
def nearest(X, n, q):
    """Exact nearest of q among X[:n]: ``(id, d2)``, (-1, inf) when n == 0."""
    best = -1
    bd = np.inf
    for i in range(n):
        d = sqdist(X, i, q)
        if d < bd:
            bd = d
            best = i
    return best, bd


@njit(cache=True)
def _propose_batch(X, n0, t2, Q, out_id, out_created, grow):
    n = n0
    for i in range(Q.shape[0]):
        j, d = nearest(X, n, Q[i])
        if j >= 0 and (d <= t2 or not grow):
            out_id[i] = j
        else:
            X[n] = Q[i]
            out_id[i] = n
            out_created[i] = True
            n += 1
    return n


class ExactIndex(CellIndex):
    """Brute-force cell index with the :class:`DualGraphIndex` interface.

    A candidate merges into its exact nearest cell when that is within t
    (``cell_size``), else it becomes a new cell. Used as the reference in tests and
    benchmarks; O(n) per operation.

    :meth:`preallocated` makes the earlier method's index (paper ref. [23]): a fixed
    set of cells (a grid or a Sobol sequence) into whose nearest every candidate merges.
    """

    def __init__(self, dim, cell_size, capacity=1024):
        super().__init__(dim, cell_size)
        self._X = np.zeros((max(int(capacity), 16), self.dim), np.float32)
        self._n = 0
        self.grow = True

    @classmethod
    def preallocated(cls, centres, cell_size):
        """A fixed index over ``centres`` (n, dim): proposals never create cells."""
        C = np.asarray(centres, np.float32)
        self = cls(C.shape[1], cell_size, capacity=len(C))
        self._X[:len(C)] = C
        self._n = len(C)
        self.grow = False
        return self

    def __len__(self):
        return self._n

    @property
    def centres(self):
        v = self._X[:self._n].view()
        v.flags.writeable = False
        return v

    def _reserve(self, extra):
        if self._n + extra > self._X.shape[0]:
            cap = self._X.shape[0]
            while cap < self._n + extra:
                cap *= 2
            X = np.zeros((cap, self.dim), np.float32)
            X[:self._n] = self._X[:self._n]
            self._X = X

    def propose(self, x, hint=-1):
        ids, created = self.propose_batch(check_query(x, self.dim)[None])
        return int(ids[0]), bool(created[0])

    def locate(self, x, hint=-1):
        q = check_query(x, self.dim)
        if not np.isfinite(q).all():
            raise ValueError("state contains NaN or inf")
        j, d = nearest(self._X, self._n, q)
        return int(j), math.sqrt(d)

    def propose_batch(self, X, chain=False, hints=None):
        Q = check_batch(X, self.dim)
        self._reserve(Q.shape[0])
        out_id = np.empty(Q.shape[0], np.int64)
        out_created = np.zeros(Q.shape[0], np.bool_)
        self._n = int(_propose_batch(self._X, self._n, self.cell_size ** 2, Q, out_id,
                                     out_created, self.grow))
        return out_id, out_created

    def neighbours(self, cell, k=None):
        """The ``k`` (default 8) cells nearest to ``cell``, nearest first: an exact index
        has no structure of its own, so its neighbourhood is the nearest cells."""
        cell = self._check_cell(cell)
        k = 8 if k is None else int(k)
        d = ((self._X[:self._n] - self._X[cell]) ** 2).sum(1)
        d[cell] = np.inf
        k = min(k, self._n - 1)
        if k <= 0:
            return np.zeros(0, np.int64)
        part = np.argpartition(d, k - 1)[:k]  # O(n): the Sobol baseline asks at every step
        return part[np.argsort(d[part])]

    def insert_batch(self, X):
        Q = check_batch(X, self.dim)
        self._reserve(len(Q))
        self._X[self._n:self._n + len(Q)] = Q
        self._n += len(Q)

    def locate_batch(self, X, chain=False, hints=None):
        Q = check_batch(X, self.dim)
        res = [nearest(self._X, self._n, q) for q in Q]
        return (np.array([r[0] for r in res], np.int64),
                np.sqrt(np.array([r[1] for r in res], np.float64)))

    def save(self, path):
        header = dict(format=FORMAT, dim=self.dim, cell_size=self.cell_size, grow=self.grow)
        with open(path, "wb") as f:
            np.savez(f, header=np.frombuffer(json.dumps(header).encode(), np.uint8),
                     X=self._X[:self._n])

    @classmethod
    def load(cls, path):
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["header"]).decode())
                X = z["X"]
        except (zipfile.BadZipFile, EOFError, OSError, KeyError, UnicodeDecodeError,
                json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a readable crowdskill index ({e})") from e
        if header.get("format") != FORMAT:
            raise ValueError(f"{path}: not a crowdskill exact index")
        if X.ndim != 2 or X.shape[1] != header.get("dim"):
            raise ValueError(f"{path}: index arrays do not match its header")
        self = cls(header["dim"], header["cell_size"], capacity=max(len(X), 16))
        self._X[:len(X)] = X
        self._n = len(X)
        self.grow = bool(header.get("grow", True))
        return self
