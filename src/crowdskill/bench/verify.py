"""Score a stream of cell decisions against the exact ones.

A method's decisions are replayed against its own cells: decision i saw the cells
created before it (``n_before[i]`` of them, in creation order), so the exact decision
is "merge into the exact nearest of those if within t, else new". This is exact and
needs no second index run. The nearest earlier cell of every checked decision is found
by brute force: faiss's flat search (BLAS, float32, on centred data) proposes each
query's nearest cells among those created before its block of queries, the cells
created within the block's range are compared directly, and every candidate's distance
is recomputed in float64. Where float32 could have ranked a nearer cell out of the
candidates (the best candidate lies within twice the rounding bound of the farthest),
that query is compared with every earlier cell in float64. (A KD-tree, used before, is
close to brute force in 24-D and took over half an hour at 1e6 cells; this is minutes.)
On long streams a uniform random sample of the decisions is checked.
"""
from __future__ import annotations

import numpy as np

CANDIDATES = 8   # float32 proposals per query, re-ranked in float64
BLOCK = 1024     # queries per flat search


def _flat_index(dim):
    try:
        import faiss
    except ImportError as e:  # the bench extra
        raise ImportError("the exact checks need faiss: pip install 'crowdskill[bench]'") from e
    return faiss.IndexFlatL2(dim)


def _distances(Q, C, I):
    """float64 distances of each row of Q (B, D) to its candidate rows I (B, k) of C;
    inf where I < 0."""
    d = np.sqrt(((Q[:, None, :] - C[np.maximum(I, 0)]) ** 2).sum(2))
    return np.where(I >= 0, d, np.inf)


def _unsure(q, d, full, c_norm2):
    """Rows whose float64 best candidate (``d`` (B, k), inf for none) may not be nearer
    than every cell float32 left out: the farthest candidate lies within twice a
    rounding bound of the best, the bound of a float32 squared distance
    ``|q|^2 + |c|^2 - 2 q.c`` (D + 2 roundings of at most 2^-24 relative each), doubled
    for the rounding of the coordinates themselves. ``full``: the search
    returned every cell, so nothing was left out."""
    if full:
        return np.zeros(len(q), bool)
    fin = np.where(np.isfinite(d), d, -np.inf)
    err = (q.shape[1] + 2) * 2.0 ** -24 * ((q * q).sum(1) + c_norm2) * 2.0
    return d.min(1) ** 2 > fin.max(1) ** 2 - 2.0 * err


def _direct(q, C, keep):
    """float64 distance from q (D,) to its nearest row of C where ``keep`` (inf: none)."""
    if not keep.any():
        return np.inf, -1
    d = np.sqrt(((C[keep] - q) ** 2).sum(1))
    j = int(np.argmin(d))
    return float(d[j]), int(np.flatnonzero(keep)[j])


def _centred(centres, Q):
    """Centres and queries (float64) less the centres' mean: smaller norms, smaller
    rounding in the float32 search."""
    C = np.asarray(centres, np.float64)
    m = C.mean(0) if len(C) else 0.0
    return C - m, np.asarray(Q, np.float64) - m


def nearest_earlier(centres, Q, n_before, exclude=None):
    """Distance (N,) from each row of Q to its nearest cell among the first
    ``n_before[i]`` centres, leaving out the cell ``exclude[i]`` (inf: none)."""
    C, Q = _centred(centres, Q)
    n_before = np.asarray(n_before, np.int64)
    exclude = np.full(len(Q), -1) if exclude is None else np.asarray(exclude, np.int64)
    C32, Q32 = np.ascontiguousarray(C, np.float32), np.ascontiguousarray(Q, np.float32)
    c_norm2 = float((C * C).sum(1).max()) if len(C) else 0.0
    index = _flat_index(C.shape[1])
    out = np.full(len(Q), np.inf)
    order = np.argsort(n_before, kind="stable")
    for b in range(0, len(order), BLOCK):
        rows = order[b:b + BLOCK]
        lo, hi = int(n_before[rows[0]]), int(n_before[rows[-1]])
        if lo > index.ntotal:
            index.add(C32[index.ntotal:lo])
        q, ex = Q[rows], exclude[rows][:, None]
        best = np.full(len(rows), np.inf)
        if index.ntotal:
            _, I = index.search(Q32[rows], min(CANDIDATES, index.ntotal))
            I = np.where(I == ex, -1, I)
            d = _distances(q, C, I)
            best = d.min(1)
            for r in np.flatnonzero(_unsure(q, d, index.ntotal <= CANDIDATES, c_norm2)):
                keep = np.arange(index.ntotal) != ex[r, 0]
                best[r] = _direct(q[r], C[:index.ntotal], keep)[0]
        if hi > lo:  # cells created within the block's range: only those before each query
            J = np.arange(lo, hi)[None, :]
            d = np.sqrt(np.maximum((q * q).sum(1)[:, None] + (C[lo:hi] ** 2).sum(1)[None, :]
                                   - 2.0 * q @ C[lo:hi].T, 0.0))
            d = np.where((J < n_before[rows][:, None]) & (J != ex), d, np.inf)
            j = np.argmin(d, axis=1)  # re-measured directly: the expansion loses digits
            ok = np.isfinite(d[np.arange(len(rows)), j])
            dj = np.where(ok, np.sqrt(((q - C[lo + j]) ** 2).sum(1)), np.inf)
            best = np.minimum(best, dj)
        out[rows] = best
    return out


def score_decisions(centres, Q, ids, created, t, sample=None, seed=0):
    """Count (false_new, false_merge) of a decision stream.

    centres : (n, D) the method's cells in creation order.
    Q : (N, D) the proposed points, ids : (N,) cell ids given, created : (N,) bool.
    A merge is false when the exact rule would create a cell, or when a strictly
    closer earlier cell exists. Merges closer than t/2 to their cell are checked too
    (they are provably right only while no two cells are within t).
    sample : check only this many decisions, drawn uniformly without replacement
    (``seed``); the counts are then of the sample. None: every decision.
    """
    centres = np.asarray(centres, np.float64)
    Q = np.asarray(Q, np.float64)
    ids = np.asarray(ids, np.int64)
    created = np.asarray(created, bool)
    n_before = np.concatenate([[0], np.cumsum(created)[:-1]])
    idx = np.arange(len(Q))
    if sample is not None and sample < len(Q):
        idx = np.sort(np.random.default_rng(seed).choice(len(Q), int(sample), replace=False))
    new = created[idx]
    d_other = nearest_earlier(centres, Q[idx], n_before[idx], np.where(new, -1, ids[idx]))
    # new cells: was an earlier cell within t?
    false_new = int((d_other[new] <= t).sum())
    # merges: beyond t, or a strictly closer earlier cell available?
    m = idx[~new]
    d_given = np.linalg.norm(Q[m] - centres[ids[m]], axis=1)
    far = d_given > t * (1 + 1e-6)
    closer = ~far & (d_other[~new] <= d_given * (1 - 1e-6))
    return false_new, int(far.sum() + closer.sum())


def exact_nearest(centres, Q):
    """Exact nearest cell of each row of Q: (ids, distances)."""
    C, Q = _centred(centres, Q)
    c_norm2 = float((C * C).sum(1).max())
    index = _flat_index(C.shape[1])
    index.add(np.ascontiguousarray(C, np.float32))
    ids = np.zeros(len(Q), np.int64)
    dist = np.zeros(len(Q))
    everything = np.ones(len(C), bool)
    for b in range(0, len(Q), BLOCK):
        q = Q[b:b + BLOCK]
        _, I = index.search(np.ascontiguousarray(q, np.float32), min(CANDIDATES, len(C)))
        d = _distances(q, C, I)
        k = np.argmin(d, axis=1)
        ids[b:b + BLOCK] = I[np.arange(len(q)), k]
        dist[b:b + BLOCK] = d[np.arange(len(q)), k]
        for r in np.flatnonzero(_unsure(q, d, len(C) <= CANDIDATES, c_norm2)):
            dist[b + r], ids[b + r] = _direct(q[r], C, everything)
    return ids, dist
