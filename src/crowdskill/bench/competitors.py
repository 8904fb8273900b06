"""Cell-index competitors for ``crowdskill bench index``.

Every runner makes the same sequential decisions as :class:`DualGraphIndex.propose`
(merge into the nearest cell found if within t, else create a cell), one point at a
time, each decision seeing every earlier insert, and each gets the previous point's
cell as a hint: if the hint is closer than t/2 it is provably the nearest cell (cells
are more than t apart) and no search is run; otherwise the runner searches and keeps
the better of the search result and the hint.

The competitors' per-point loop runs in Python (as a user would drive them from
Python), while ours is one numba call per trajectory, so stream throughput mixes each
library's speed with call overhead. ``query_call`` and ``insert_call`` are each
library's own single-point query (k = 1) and add, so they can be timed apart from any
loop (:func:`time_calls`).
"""
from __future__ import annotations

import time

import numpy as np

from ..index import DualGraphIndex


class Runner:
    name = "?"

    def __init__(self, dim, t, capacity):
        self.dim, self.t = dim, t
        self.t2, self.half2 = t * t, t * t / 4
        self.C = np.zeros((capacity, dim), np.float32)
        self.n = 0

    def stream(self, trajs, hint=True):
        ids, created = [], []
        for tr in trajs:
            i, c = self.run_trajectory(tr, hint)
            ids.append(i)
            created.append(c)
        return np.concatenate(ids), np.concatenate(created)

    def run_trajectory(self, tr, hint):
        ids = np.empty(len(tr), np.int64)
        created = np.zeros(len(tr), bool)
        prev = -1
        C, t2, half2 = self.C, self.t2, self.half2
        for i, q in enumerate(tr):
            if prev >= 0:
                d = q - C[prev]
                dh = float(d @ d)
                if dh < half2:
                    ids[i] = prev
                    continue
            else:
                dh = np.inf
            j, dj = self.search(q) if self.n else (-1, np.inf)
            if dh < dj:
                j, dj = prev, dh
            if dj <= t2:
                ids[i] = j
            else:
                j = self.n
                if j == len(C):
                    C = self._grow()
                C[j] = q
                self.insert(q, j)
                self.n += 1
                ids[i] = j
                created[i] = True
            prev = j if hint else -1
        return ids, created

    def _grow(self):
        C = np.zeros((2 * len(self.C), self.dim), np.float32)
        C[:self.n] = self.C[:self.n]
        self.C = C
        self.resize(len(C))
        return C

    def resize(self, capacity):
        pass

    def locate(self, q):
        return self.search(q)[0]

    def locate_hinted(self, q, hint):
        """Locate with the previous state's cell as a hint, as a controller does."""
        if hint >= 0:
            d = q - self.C[hint]
            dh = float(d @ d)
            if dh < self.half2:
                return hint
            j, dj = self.search(q)
            return hint if dh < dj else j
        return self.search(q)[0]

    def dist_evals_per_op(self):
        return None

    def query_call(self, q):
        """The library's own k = 1 query of one point, nothing around it."""
        raise NotImplementedError

    def added(self):
        """Points the library itself holds (what a timed add must grow)."""
        return self.n

    def insert_call(self, q, j):
        """The library's own single-point add (q gets label j; call ``resize`` first).
        Only for indexes that grow one point at a time."""
        raise NotImplementedError


class HnswlibRunner(Runner):
    name = "hnswlib"

    def __init__(self, dim, t, capacity, M=16, ef=50):
        super().__init__(dim, t, capacity)
        import hnswlib
        self.index = hnswlib.Index(space="l2", dim=dim)
        self.index.init_index(max_elements=capacity, M=M, ef_construction=ef)
        self.index.set_ef(ef)
        self.index.set_num_threads(1)

    def search(self, q):
        lab, dist = self.index.knn_query(q, k=1)
        return int(lab[0, 0]), float(dist[0, 0])

    def query_call(self, q):
        self.index.knn_query(q, k=1)

    def added(self):
        return self.index.get_current_count()

    def insert(self, q, j):
        self.index.add_items(q[None], [j])

    insert_call = insert

    def resize(self, capacity):
        self.index.resize_index(capacity)


class FaissRunner(Runner):
    name = "faiss"

    def __init__(self, dim, t, capacity, M=16, ef=50):
        super().__init__(dim, t, capacity)
        import faiss
        faiss.omp_set_num_threads(1)
        self.index = faiss.IndexHNSWFlat(dim, M)
        self.index.hnsw.efConstruction = ef
        self.index.hnsw.efSearch = ef

    def search(self, q):
        dist, lab = self.index.search(q[None], 1)
        return int(lab[0, 0]), float(dist[0, 0])

    def query_call(self, q):
        self.index.search(q[None], 1)

    def added(self):
        return self.index.ntotal

    def insert(self, q, j):
        self.index.add(q[None])

    insert_call = insert


class UsearchRunner(Runner):
    """usearch (a C++ HNSW) with the same graph parameters as hnswlib, one thread."""
    name = "usearch"

    def __init__(self, dim, t, capacity, M=16, ef=50):
        super().__init__(dim, t, capacity)
        from usearch.index import Index
        self.index = Index(ndim=dim, metric="l2sq", dtype="f32", connectivity=M,
                           expansion_add=ef, expansion_search=ef)

    def search(self, q):
        m = self.index.search(q, 1, threads=1)
        return int(m.keys[0]), float(m.distances[0])

    def query_call(self, q):
        self.index.search(q, 1, threads=1)

    def added(self):
        return len(self.index)

    def insert(self, q, j):
        self.index.add(j, q, threads=1)

    insert_call = insert


class CKDTreeRunner(Runner):
    """scipy cKDTree over the cells up to the last rebuild plus a brute-force buffer of
    the newer ones; rebuilt when the buffer exceeds max(256, n / 8). Exact."""
    name = "ckdtree"

    def __init__(self, dim, t, capacity):
        super().__init__(dim, t, capacity)
        from scipy.spatial import cKDTree
        self._tree_cls = cKDTree
        self.tree, self.built = None, 0

    def query_call(self, q):
        if self.built != self.n:  # the tree over every cell, as a query of all of them
            self.tree = self._tree_cls(self.C[:self.n])
            self.built = self.n
        self.tree.query(q)

    def search(self, q):
        j, dj = -1, np.inf
        if self.tree is not None:
            d, j = self.tree.query(q)
            dj = d * d
        if self.n > self.built:
            b = self.C[self.built:self.n] - q
            d2 = np.einsum("ij,ij->i", b, b)
            k = int(np.argmin(d2))
            if d2[k] < dj:
                j, dj = self.built + k, float(d2[k])
        return int(j), float(dj)

    def insert(self, q, j):
        if j + 1 - self.built > max(256, (j + 1) // 8):
            self.tree = self._tree_cls(self.C[:j + 1])
            self.built = j + 1


class BruteRunner(Runner):
    """numpy brute force over all cells. Exact."""
    name = "brute"

    def __init__(self, dim, t, capacity):
        super().__init__(dim, t, capacity)
        self.evals = self.ops = 0

    def search(self, q):
        b = self.C[:self.n] - q
        d2 = np.einsum("ij,ij->i", b, b)
        k = int(np.argmin(d2))
        self.evals += self.n
        self.ops += 1
        return k, float(d2[k])

    def insert(self, q, j):
        pass

    def query_call(self, q):
        b = self.C[:self.n] - q
        np.argmin(np.einsum("ij,ij->i", b, b))

    def dist_evals_per_op(self):
        return self.evals / max(self.ops, 1)


class DualGraphRunner:
    """Our index, each trajectory in one batch call (decisions still one at a time)."""

    def __init__(self, dim, t, capacity, name="dualgraph", **params):
        self.name = name
        self.index = DualGraphIndex(dim, t, capacity=capacity, **params)

    def stream(self, trajs, hint=True):
        ids, created = [], []
        for tr in trajs:
            i, c = self.index.propose_batch(tr, chain=hint)
            ids.append(i)
            created.append(c)
        return np.concatenate(ids), np.concatenate(created)

    @property
    def C(self):
        return self.index.centres

    @property
    def n(self):
        return len(self.index)

    def locate(self, q):
        return self.index.locate(q)[0]

    def locate_hinted(self, q, hint):
        return self.index.locate(q, hint)[0]

    def resize(self, capacity):
        pass  # the index grows its own arrays

    def query_call(self, q):
        self.index.locate(q)

    def insert_call(self, q, j):
        # q lies farther than t from every cell: an unhinted propose searches from the
        # top (full beam) and links a new cell, as the other libraries' add does
        self.index.propose(q)

    def added(self):
        return len(self.index)

    def dist_evals_per_op(self):
        return self.index.stats()["dist_evals_per_propose"]


def time_locates(runner, Q):
    """Per-query wall time (s) of single locate calls from Python, and the answers."""
    out = np.empty(len(Q), np.int64)
    lat = np.empty(len(Q))
    loc = runner.locate
    clock = time.perf_counter
    for i, q in enumerate(Q):
        t0 = clock()
        out[i] = loc(q)
        lat[i] = clock() - t0
    return out, lat


def time_calls(call, Q, start=0):
    """Wall time (s) of ``call(q, start + i)`` for each row q of Q, one call at a time."""
    lat = np.empty(len(Q))
    clock = time.perf_counter
    for i, q in enumerate(Q):
        t0 = clock()
        call(q, start + i)
        lat[i] = clock() - t0
    return lat


def time_hinted_locates(runner, trajs):
    """The same along whole trajectories, each query hinted with the previous answer."""
    outs, lats = [], []
    loc = runner.locate_hinted
    clock = time.perf_counter
    for tr in trajs:
        out = np.empty(len(tr), np.int64)
        lat = np.empty(len(tr))
        h = -1
        for i, q in enumerate(tr):
            t0 = clock()
            h = out[i] = loc(q, h)
            lat[i] = clock() - t0
        outs.append(out)
        lats.append(lat)
    return np.concatenate(outs), np.concatenate(lats)
