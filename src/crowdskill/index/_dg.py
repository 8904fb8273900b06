"""Diversified graph (paper Alg. 2-4): beam search, diversification, registration.

A graph is one int32 array ``G`` of shape (rows, R + 1): column 0 holds the degree,
columns 1..R the neighbours as global cell ids. The base layer is indexed by cell id;
an upper layer holding every ``div``-th cell stores cell ``g`` in row ``off + g // div``,
so one set of kernels serves every layer and no id-mapping arrays are needed.

Visited marks use an epoch tag per cell (as hnswlib does): ``tag[g] == epoch`` means
"already in the search path log L", so nothing is cleared between searches.
"""
import numpy as np
from numba import njit

from ._distance import sqdist, sqdist_rows
from ._prefetch import prefetch_row


@njit(inline="always", cache=True)
def _pool_insert(pool_id, pool_d, pool_chk, size, m, g, d):
    """Insert (g, d) into the sorted pool of capacity m; returns (new size, position),
    position m when it did not fit."""
    if size == m and d >= pool_d[m - 1]:
        return size, m
    p = size if size < m else m - 1
    while p > 0 and pool_d[p - 1] > d:
        pool_id[p] = pool_id[p - 1]
        pool_d[p] = pool_d[p - 1]
        pool_chk[p] = pool_chk[p - 1]
        p -= 1
    pool_id[p] = g
    pool_d[p] = d
    pool_chk[p] = 0
    return (size + 1 if size < m else m), p


@njit(cache=True)
def beam_search(X, G, off, div, q, seeds, nseeds, m, tag, epoch,
                pool_id, pool_d, pool_chk, stop2):
    """Alg. 2 as a beam search: repeatedly expand the first unchecked node of the pool S
    (sorted by distance to q, at most m entries) until the first m are all checked.
    Stops at once when a node closer than ``stop2`` (squared) is found.

    Seeds must be members of this layer. Returns ``(size, evals)``; the pool arrays hold
    the m best nodes found, ascending.
    """
    size = 0
    evals = 0
    for s in range(nseeds):
        g = seeds[s]
        if g < 0 or tag[g] == epoch:
            continue
        tag[g] = epoch
        size, p = _pool_insert(pool_id, pool_d, pool_chk, size, m, g, sqdist(X, g, q))
        evals += 1
    if size == 0 or pool_d[0] < stop2:
        return size, evals
    f = 0
    while True:
        while f < size and pool_chk[f]:
            f += 1
        if f >= size:
            break
        pool_chk[f] = 1
        g = pool_id[f]
        r = g if div == 1 else off + g // div
        deg = G[r, 0]
        # request every unvisited neighbour's row before the first distance, so the
        # memory latencies overlap; the tag is set only in the second pass
        for j in range(1, deg + 1):
            n = G[r, j]
            if tag[n] != epoch:
                prefetch_row(X, n)
        worst = pool_d[size - 1] if size == m else np.inf
        low = f
        for j in range(1, deg + 1):
            n = G[r, j]
            if tag[n] == epoch:
                continue
            tag[n] = epoch
            evals += 1
            d = sqdist(X, n, q)
            if d < worst:
                size, p = _pool_insert(pool_id, pool_d, pool_chk, size, m, n, d)
                if d < stop2:
                    return size, evals
                if p < low:
                    low = p
                if size == m:
                    worst = pool_d[m - 1]
        f = low
    return size, evals


@njit(cache=True)
def two_hop(X, G, q, j, tag, epoch, best, best_d, stop2):
    """Scan the neighbours of j's neighbours (all of them, not only those close to q):
    a cell pruned from j's list by the relative-neighbourhood rule hangs off the
    neighbour that pruned it. Returns ``(best, best_d, evals)``."""
    evals = 0
    for a in range(1, G[j, 0] + 1):
        l = G[j, a]
        for b in range(1, G[l, 0] + 1):
            n = G[l, b]
            if tag[n] == epoch:
                continue
            tag[n] = epoch
            d = sqdist(X, n, q)
            evals += 1
            if d < best_d:
                best = n
                best_d = d
                if d < stop2:
                    return best, best_d, evals
    return best, best_d, evals


@njit(cache=True)
def diversify(X, base, cand, cand_d, nc, R, alpha2, out):
    """Alg. 4 (relative-neighbourhood rule): walk candidates by distance to ``base`` and
    keep c only if ``alpha^2 * d2(c, l) > d2(c, base)`` for every kept l; stop at R.

    ``cand_d`` holds squared distances to base. Returns ``(kept, evals)``.
    """
    order = np.argsort(cand_d[:nc])
    kept = 0
    evals = 0
    for oi in range(nc):
        i = order[oi]
        c = cand[i]
        if c == base:
            continue
        dup = False
        ok = True
        for l in range(kept):
            if out[l] == c:
                dup = True
                break
            evals += 1
            if alpha2 * sqdist_rows(X, c, out[l]) <= cand_d[i]:
                ok = False
                break
        if dup or not ok:
            continue
        out[kept] = c
        kept += 1
        if kept == R:
            break
    return kept, evals


@njit(cache=True)
def _add_edge(X, G, off, div, a, b, alpha2, scratch_id, scratch_d, out):
    """Add b to a's list; when it overflows R, diversify a's list. Returns evals."""
    r = off + a // div
    deg = G[r, 0]
    R = G.shape[1] - 1
    for j in range(1, deg + 1):
        if G[r, j] == b:
            return 0
    if deg < R:
        G[r, deg + 1] = b
        G[r, 0] = deg + 1
        return 0
    for j in range(deg):
        scratch_id[j] = G[r, j + 1]
        scratch_d[j] = sqdist_rows(X, a, scratch_id[j])
    scratch_id[deg] = b
    scratch_d[deg] = sqdist_rows(X, a, b)
    kept, evals = diversify(X, a, scratch_id, scratch_d, deg + 1, R, alpha2, out)
    for j in range(kept):
        G[r, j + 1] = out[j]
    G[r, 0] = kept
    return evals + deg + 1


@njit(cache=True)
def register(X, G, off, div, g, pool_id, pool_d, size, alpha2, reverse_all):
    """Alg. 3 for one layer: give the new node g the diversified search pool as its list,
    and add g to the lists of the pool's nodes (all of them, as the paper does, when
    ``reverse_all``; else only those g kept). Returns distance evaluations."""
    R = G.shape[1] - 1
    out = np.empty(R, np.int32)
    kept, evals = diversify(X, g, pool_id, pool_d, size, R, alpha2, out)
    r = off + g // div
    for j in range(kept):
        G[r, j + 1] = out[j]
    G[r, 0] = kept
    scratch_id = np.empty(R + 1, np.int32)
    scratch_d = np.empty(R + 1, np.float32)
    out2 = np.empty(R, np.int32)
    if reverse_all:
        for j in range(size):
            if pool_id[j] != g:
                evals += _add_edge(X, G, off, div, pool_id[j], g, alpha2,
                                   scratch_id, scratch_d, out2)
    else:
        for j in range(kept):
            evals += _add_edge(X, G, off, div, out[j], g, alpha2,
                               scratch_id, scratch_d, out2)
    return evals
