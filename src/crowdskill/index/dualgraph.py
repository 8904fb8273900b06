"""The dual-graph cell index (paper §3-4): IDG + DG with a sparse upper layer."""
from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np

from . import _ops
from ._ops import (BAD_INPUT, FP_ALPHA2, FP_HALF2, FP_T2, IP_GLOBAL, IP_IDG_FROM_DG,
                   IP_M, IP_MHINT, IP_MUP, IP_OFF, IP_REVERSE_ALL, IP_SIZE, IP_STRIDE, MAX_LEVELS,
                   META_EPOCH, META_INSERT_EVALS, META_INSERTS, META_LOCATE_EVALS, META_LOCATES, META_N, META_NLEV,
                   META_PROPOSE_EVALS, META_PROPOSES, META_SIZE)
from .base import CellIndex, check_batch, check_query

FORMAT = "crowdskill.dualgraph"
FORMAT_VERSION = 1


def _entry(kernel):
    """The compiled entry point of a numba kernel, skipping type dispatch (~0.5 us per
    call); compiled on first use with the one signature the index ever passes."""
    if not kernel.signatures:
        return None
    return kernel.overloads[kernel.signatures[0]].entry_point


class DualGraphIndex(CellIndex):
    """Dynamic cell index built from the data: an in-dataset graph (IDG, paper Alg. 1)
    and a diversified graph (DG, Alg. 2-4), with a sparse upper layer for navigation.

    Parameters
    ----------
    dim : int
        Dimension D of the (normalised) state space.
    cell_size : float
        Cell size t, in the units of the coordinates given. A candidate within t/2 of
        the IDG result, or within t of the DG result, merges into that cell; otherwise
        it becomes a new cell, so cells end up more than t apart.
    search_memory : int
        m, the DG candidate-pool size (Alg. 2).
    hint_memory : int
        Pool size of the local DG search around a hint (the previous point's cell).
    max_degree : int
        R, the maximum DG out-degree (Alg. 3-4).
    prune_alpha : float, optional
        Relaxation of the diversification rule: candidate c is kept when
        ``alpha * d(c, l) > d(c, p)`` for every kept l. 1.0 is the paper's rule, the
        default from 5 dimensions up; below, 1.3 (the rule leaves a low-dimensional
        graph near-planar, ~4 neighbours per cell: measured in 2-D, wrong decisions fall
        from 0.85 % to 0.22 % of cells for 35 % less throughput).
    upper_stride : int
        Every ``upper_stride``-th cell also joins upper layer 1, every stride**2-th
        layer 2, and so on; searches without a hint descend these layers first.
    upper_memory : int
        Pool size of the upper-layer searches.
    global_check : bool
        When a hinted search does not resolve within t/2, also seed the DG search from
        the upper layers (catches cells of other trajectories the hint cannot reach).
    idg_parent : {"idg", "dg"}
        Which node a new cell is appended to in the IDG: the IDG search result (paper
        text) or the DG search result (paper Alg. 3).
    reverse : {"pool", "kept"}
        Add the new cell to the lists of every node in its search pool (paper Alg. 3)
        or only of those it keeps as neighbours (HNSW).
    capacity : int
        Initial capacity in cells; arrays double as needed.

    All distances are Euclidean in the coordinates given (use
    :class:`crowdskill.space.StateSpace` to normalise states first).
    """

    def __init__(self, dim, cell_size, search_memory=32, hint_memory=8, max_degree=24, prune_alpha=None,
                 upper_stride=64, upper_memory=8, global_check=True, idg_parent="idg",
                 reverse="kept", capacity=1024):
        super().__init__(dim, cell_size)
        if int(search_memory) < 1:
            raise ValueError(f"search_memory must be >= 1, got {search_memory}")
        if int(hint_memory) < 1:
            raise ValueError(f"hint_memory must be >= 1, got {hint_memory}")
        if int(max_degree) < 2:
            raise ValueError(f"max_degree must be >= 2, got {max_degree}")
        if prune_alpha is None:
            prune_alpha = 1.3 if int(dim) <= 4 else 1.0
        if not prune_alpha >= 1.0:
            raise ValueError(f"prune_alpha must be >= 1, got {prune_alpha}")
        if int(upper_stride) < 2:
            raise ValueError(f"upper_stride must be >= 2, got {upper_stride}")
        if idg_parent not in ("idg", "dg"):
            raise ValueError(f"idg_parent must be 'idg' or 'dg', got {idg_parent!r}")
        if reverse not in ("pool", "kept"):
            raise ValueError(f"reverse must be 'pool' or 'kept', got {reverse!r}")
        self.search_memory = int(search_memory)
        self.hint_memory = int(hint_memory)
        self.max_degree = int(max_degree)
        self.prune_alpha = float(prune_alpha)
        self.upper_stride = int(upper_stride)
        self.upper_memory = int(upper_memory)
        self.global_check = bool(global_check)
        self.idg_parent = idg_parent
        self.reverse = reverse
        self._fp = np.array([self.cell_size ** 2, (self.cell_size / 2) ** 2,
                             self.prune_alpha ** 2], np.float64)
        self._ip = np.zeros(IP_SIZE, np.int64)
        self._ip[IP_M] = self.search_memory
        self._ip[IP_MHINT] = self.hint_memory
        self._ip[IP_MUP] = self.upper_memory
        self._ip[IP_STRIDE] = self.upper_stride
        self._ip[IP_GLOBAL] = int(self.global_check)
        self._ip[IP_IDG_FROM_DG] = int(idg_parent == "dg")
        self._ip[IP_REVERSE_ALL] = int(reverse == "pool")
        self._meta = np.zeros(META_SIZE, np.int64)
        self._allocate(max(int(capacity), 16))
        self._propose_ep = self._locate_ep = None

    # -- storage ---------------------------------------------------------------------
    def _upper_rows(self, cap):
        rows, div = [], self.upper_stride
        for _ in range(MAX_LEVELS):
            rows.append(cap // div + 1)
            div *= self.upper_stride
        return rows

    def _allocate(self, cap, old=None):
        R1 = self.max_degree + 1
        X = np.zeros((cap, self.dim), np.float32)
        idg = np.full((3, cap), -1, np.int32)
        dg = np.zeros((cap, R1), np.int32)
        rows = self._upper_rows(cap)
        up = np.zeros((sum(rows), R1), np.int32)
        offs = np.concatenate([[0], np.cumsum(rows)[:-1]])
        tag = np.zeros(cap, np.int32)
        if old is not None:
            n = len(self)
            X[:n] = old["X"][:n]
            idg[:, :n] = old["idg"][:, :n]
            dg[:n] = old["dg"][:n]
            old_offs = self._ip[IP_OFF + 1:IP_OFF + 1 + MAX_LEVELS]
            for lev, (o_new, o_old, r_old) in enumerate(
                    zip(offs, old_offs, self._upper_rows(old["X"].shape[0]))):
                r = min(r_old, rows[lev])
                up[o_new:o_new + r] = old["up"][o_old:o_old + r]
        self._ip[IP_OFF + 1:IP_OFF + 1 + MAX_LEVELS] = offs
        self._X, self._idg, self._dg, self._up, self._tag = X, idg, dg, up, tag
        self._meta[META_EPOCH] = 0

    def _arrays(self):
        return dict(X=self._X, idg=self._idg, dg=self._dg, up=self._up)

    def _reserve(self, extra):
        need = len(self) + extra
        cap = self._X.shape[0]
        if need > cap:
            while cap < need:
                cap *= 2
            self._allocate(cap, self._arrays())

    def _state(self):
        return (self._X, self._idg, self._dg, self._up, self._tag, self._meta, self._fp,
                self._ip)

    def __len__(self):
        return int(self._meta[META_N])

    @property
    def centres(self):
        """Cell centres, shape (n_cells, dim), float32 (a read-only view)."""
        v = self._X[:len(self)]
        v = v.view()
        v.flags.writeable = False
        return v

    @property
    def nbytes(self):
        return sum(a.nbytes for a in (self._X, self._idg, self._dg, self._up, self._tag))

    # -- operations ------------------------------------------------------------------
    def propose(self, x, hint=-1):
        q = check_query(x, self.dim)
        self._reserve(1)
        ep = self._propose_ep
        if ep is None:
            c, created, d2 = _ops.propose_one(*self._state(), q, np.int64(hint))
            self._propose_ep = _entry(_ops.propose_one)
        else:
            c, created, d2 = ep(*self._state(), q, hint)
        if c == BAD_INPUT:
            raise ValueError("state contains NaN or inf")
        return int(c), bool(created)

    def locate(self, x, hint=-1):
        q = check_query(x, self.dim)
        ep = self._locate_ep
        if ep is None:
            c, d2 = _ops.locate_one(*self._state(), q, np.int64(hint))
            self._locate_ep = _entry(_ops.locate_one)
        else:
            c, d2 = ep(*self._state(), q, hint)
        if c == BAD_INPUT:
            raise ValueError("state contains NaN or inf")
        return int(c), math.sqrt(d2)

    def propose_batch(self, X, chain=False, hints=None):
        Q = check_batch(X, self.dim)
        n = Q.shape[0]
        h = _hints(hints, n)
        out_id = np.empty(n, np.int64)
        out_created = np.zeros(n, np.bool_)
        out_d2 = np.empty(n, np.float64)
        i = 0
        while i < n:
            self._reserve(min(n - i, max(1024, len(self))))
            i = _ops.propose_batch(*self._state(), Q, h, chain, i, out_id, out_created,
                                   out_d2)
        return out_id, out_created

    def insert_batch(self, X):
        """Make every row a cell, in order, without the merge rule: rebuilds an index
        from stored cells (ids continue from ``len(self)``)."""
        Q = check_batch(X, self.dim)
        self._reserve(len(Q))
        _ops.insert_batch(*self._state(), Q)

    def locate_batch(self, X, chain=False, hints=None):
        Q = check_batch(X, self.dim)
        n = Q.shape[0]
        out_id = np.empty(n, np.int64)
        out_d2 = np.empty(n, np.float64)
        _ops.locate_batch(*self._state(), Q, _hints(hints, n), chain, out_id, out_d2)
        return out_id, np.sqrt(out_d2)

    def neighbours(self, cell, k=None):
        """The cell's dual-graph neighbours (ids, in the graph's order), at most ``k``."""
        cell = self._check_cell(cell)
        nb = self._dg[cell, 1:self._dg[cell, 0] + 1].astype(np.int64)
        return nb if k is None else nb[:int(k)]

    def stats(self):
        n = len(self)
        m = self._meta
        deg = self._dg[:n, 0]
        return {
            "cells": n,
            "upper_levels": int(m[META_NLEV]),
            "mean_degree": float(deg.mean()) if n else 0.0,
            "max_degree": int(deg.max()) if n else 0,
            "proposes": int(m[META_PROPOSES]),
            "locates": int(m[META_LOCATES]),
            "dist_evals_per_propose": float(m[META_PROPOSE_EVALS] / max(m[META_PROPOSES], 1)),
            "dist_evals_per_locate": float(m[META_LOCATE_EVALS] / max(m[META_LOCATES], 1)),
            "inserts": int(m[META_INSERTS]),
            "dist_evals_per_insert": float(m[META_INSERT_EVALS] / max(m[META_INSERTS], 1)),
            "bytes": int(self.nbytes),
        }

    def reset_counters(self):
        self._meta[[META_PROPOSE_EVALS, META_PROPOSES, META_LOCATE_EVALS, META_LOCATES,
                    META_INSERT_EVALS, META_INSERTS]] = 0

    # -- persistence -----------------------------------------------------------------
    def params(self):
        return dict(dim=self.dim, cell_size=self.cell_size,
                    search_memory=self.search_memory, hint_memory=self.hint_memory,
                    max_degree=self.max_degree,
                    prune_alpha=self.prune_alpha, upper_stride=self.upper_stride,
                    upper_memory=self.upper_memory, global_check=self.global_check,
                    idg_parent=self.idg_parent, reverse=self.reverse)

    def save(self, path):
        """Write the index to ``path`` (a file name or a binary file)."""
        n = len(self)
        header = dict(format=FORMAT, version=FORMAT_VERSION, params=self.params(),
                      cells=n, levels=int(self._meta[META_NLEV]))
        rows = [min(r, n // d + 1) for r, d in
                zip(self._upper_rows(self._X.shape[0]),
                    [self.upper_stride ** (l + 1) for l in range(MAX_LEVELS)])]
        offs = self._ip[IP_OFF + 1:IP_OFF + 1 + MAX_LEVELS]
        up = np.concatenate([self._up[o:o + r] for o, r in zip(offs, rows)])
        arrays = dict(header=np.frombuffer(json.dumps(header).encode(), np.uint8),
                      X=self._X[:n], idg=self._idg[:, :n], dg=self._dg[:n], up=up,
                      up_rows=np.array(rows, np.int64))
        if hasattr(path, "write"):
            np.savez(path, **arrays)
        else:
            with open(path, "wb") as f:
                np.savez(f, **arrays)

    @classmethod
    def load(cls, path):
        """An index written by :meth:`save` (a file name or a binary file); ValueError
        for anything else, checked before any id reaches a kernel."""
        path = path if hasattr(path, "read") else Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["header"]).decode())
                if header.get("format") != FORMAT:
                    raise ValueError(f"{path}: not a crowdskill dual-graph index")
                if header.get("version") != FORMAT_VERSION:
                    raise ValueError(f"{path}: index format version {header.get('version')}"
                                     f" is not supported (expected {FORMAT_VERSION})")
                arrs = {k: z[k] for k in ("X", "idg", "dg", "up", "up_rows")}
        except (zipfile.BadZipFile, EOFError, OSError, KeyError, UnicodeDecodeError,
                json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not a readable crowdskill index ({e})") from e
        try:
            n = int(header["cells"])
            self = cls(**header["params"], capacity=max(n, 16))
            levels = int(header["levels"])
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: index header is incomplete or invalid ({e})") from e
        if arrs["X"].shape != (n, self.dim) or arrs["dg"].shape != (n, self.max_degree + 1):
            raise ValueError(f"{path}: index arrays do not match its header")
        # the kernels index with these ids unchecked: an id out of range must stop here
        deg, ids = arrs["dg"][:, 0], arrs["dg"][:, 1:]
        used = np.arange(ids.shape[1])[None, :] < deg[:, None]
        if ((deg < 0) | (deg > self.max_degree)).any() or (
                used & ((ids < 0) | (ids >= n))).any() or (
                n and ((arrs["idg"] < -1) | (arrs["idg"] >= n)).any()) or not (
                0 <= levels <= MAX_LEVELS):
            raise ValueError(f"{path}: index arrays hold cell ids out of range")
        up, up_rows = arrs["up"], arrs["up_rows"]
        if (up.ndim != 2 or up.shape[1] != self._up.shape[1] or up_rows.ndim != 1
                or len(up_rows) > MAX_LEVELS or (up_rows < 0).any()
                or int(up_rows.sum()) != len(up)):
            raise ValueError(f"{path}: upper-level arrays do not match their row counts")
        cnt, uids = up[:, 0], up[:, 1:]
        used = np.arange(uids.shape[1])[None, :] < cnt[:, None]
        if ((cnt < 0) | (cnt > uids.shape[1])).any() or (used & ((uids < 0) | (uids >= n))).any():
            raise ValueError(f"{path}: upper-level arrays hold cell ids out of range")
        self._X[:n] = arrs["X"]
        self._idg[:, :n] = arrs["idg"]
        self._dg[:n] = arrs["dg"]
        offs = self._ip[IP_OFF + 1:IP_OFF + 1 + MAX_LEVELS]
        src = 0
        for o, r in zip(offs, arrs["up_rows"]):
            self._up[o:o + r] = arrs["up"][src:src + r]
            src += r
        self._meta[META_N] = n
        self._meta[META_NLEV] = levels
        return self


def _hints(hints, n):
    if hints is None:
        return np.full(n, -1, np.int64)
    h = np.asarray(hints, np.int64)
    if h.shape != (n,):
        raise ValueError(f"hints must have shape ({n},), got {h.shape}")
    return h
