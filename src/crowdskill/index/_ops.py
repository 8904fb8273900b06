"""Propose and locate: the IDG -> DG decision of paper Alg. 3, on flat arrays.

State passed to every kernel (owned by :class:`DualGraphIndex`):

- ``X``   float32 (cap, D)      cell centres
- ``idg`` int32 (3, cap)        IDG tree (see ``_idg``)
- ``dg``  int32 (cap, R + 1)    base diversified graph (see ``_dg``)
- ``up``  int32 (rows, R + 1)   upper layers; layer l holds cells with id % stride**l == 0
- ``tag`` int32 (cap,)          visited epochs
- ``meta`` int64                counters, see META_*
- ``fp``  float64               [t^2, (t/2)^2, alpha^2]
- ``ip``  int64                 see IP_*; ip[IP_OFF + l] is the first row of layer l in ``up``
"""
import numpy as np
from numba import njit

from ._dg import beam_search, register, two_hop
from ._distance import sqdist
from ._idg import idg_append, idg_search

META_N, META_EPOCH, META_NLEV = 0, 1, 2
META_PROPOSE_EVALS, META_PROPOSES, META_LOCATE_EVALS, META_LOCATES = 3, 4, 5, 6
META_INSERT_EVALS, META_INSERTS = 7, 8
META_SIZE = 10

IP_M, IP_MUP, IP_STRIDE, IP_GLOBAL, IP_IDG_FROM_DG, IP_REVERSE_ALL, IP_MHINT = 0, 1, 2, 3, 4, 5, 6
IP_OFF = 8
MAX_LEVELS = 6
IP_SIZE = IP_OFF + MAX_LEVELS + 1

FP_T2, FP_HALF2, FP_ALPHA2 = 0, 1, 2

BAD_INPUT = -2


@njit(inline="always", cache=True)
def _next_epoch(meta, tag):
    e = meta[META_EPOCH] + 1
    if e >= 2147483646:
        tag[:] = 0
        e = 1
    meta[META_EPOCH] = e
    return np.int32(e)


@njit(cache=True)
def _finite(q):
    for k in range(q.shape[0]):
        if not np.isfinite(q[k]):
            return False
    return True


@njit(cache=True)
def _descend(X, up, tag, meta, ip, q, ent):
    """Search the upper layers from the top (entry: cell 0) down to layer 1.

    ``ent[l]`` receives the best cell found in layer l. Returns ``(best, evals)``.
    """
    nlev = meta[META_NLEV]
    best = 0
    evals = 0
    if nlev == 0:
        return best, evals
    mup = ip[IP_MUP]
    stride = ip[IP_STRIDE]
    pool_id = np.empty(mup, np.int32)
    pool_d = np.empty(mup, np.float32)
    pool_chk = np.empty(mup, np.uint8)
    seeds = np.zeros(1, np.int32)
    div = stride ** nlev
    for lev in range(nlev, 0, -1):
        seeds[0] = best
        epoch = _next_epoch(meta, tag)
        size, ev = beam_search(X, up, ip[IP_OFF + lev], div, q, seeds, 1, mup, tag,
                               epoch, pool_id, pool_d, pool_chk, -1.0)
        evals += ev
        best = pool_id[0]
        ent[lev] = best
        div //= stride
    return best, evals


@njit(cache=True)
def _merge_pools(pool_id, pool_d, na, off, nb, m):
    """Merge sorted pools pool[:na] and pool[off:off + nb] into pool[:min(m, na + nb)]."""
    a_id = pool_id[:na].copy()
    a_d = pool_d[:na].copy()
    i = j = k = 0
    while k < m and (i < na or j < nb):
        if j >= nb or (i < na and a_d[i] <= pool_d[off + j]):
            pool_id[k] = a_id[i]
            pool_d[k] = a_d[i]
            i += 1
        else:
            pool_id[k] = pool_id[off + j]
            pool_d[k] = pool_d[off + j]
            j += 1
        k += 1
    return k


@njit(cache=True)
def _search(X, idg, dg, up, tag, meta, fp, ip, q, hint, pool_id, pool_d, pool_chk, ent):
    """Find q's cell. Returns ``(j, d2_j, k_idg, pool_size, have_ent, evals)``.

    1. Start: the hint (the previous point's cell) if given, else the best cell of a
       descent through the upper layers; then IDG search (Alg. 1) from there.
    2. A small DG beam (``hint_memory``) from the start.
    3. If it found a cell j within t: a closer cell would lie within 2t of j, and the
       relative-neighbourhood rule leaves such a cell hanging off the neighbour that
       pruned it, so j's two-hop neighbourhood is scanned.
    4. Otherwise, before a new cell is created (or "off-library" is answered), a full
       beam (``search_memory``) from the upper layers in a pool of its own, so cells of
       other trajectories that the hint cannot reach are found. Without a hint, step 2
       is already the full beam.
    Any cell found closer than t/2 ends the search: it is provably q's cell while
    cells are more than t apart. ``pool[:pool_size]`` holds the candidates for
    linking a new cell (0 when the search ended early).
    """
    half2 = fp[FP_HALF2]
    t2 = fp[FP_T2]
    evals = 0
    have_ent = False
    seeds = np.empty(2, np.int32)
    if hint >= 0:
        dk = sqdist(X, hint, q)
        evals += 1
        if dk < half2:
            return hint, dk, hint, 0, False, evals
        start = hint
    else:
        start, ev = _descend(X, up, tag, meta, ip, q, ent)
        have_ent = True
        dk = sqdist(X, start, q)
        evals += ev + 1
    k, dk, ev = idg_search(X, idg, q, start, dk)
    evals += ev
    if dk < half2:
        return k, dk, k, 0, have_ent, evals
    seeds[0] = k
    seeds[1] = start
    epoch = _next_epoch(meta, tag)
    # hinted: a small local beam first; cold: the full beam at once
    mh = ip[IP_MHINT] if hint >= 0 else ip[IP_M]
    size, ev = beam_search(X, dg, 0, 1, q, seeds, 2, mh, tag, epoch,
                           pool_id, pool_d, pool_chk, half2)
    evals += ev
    if pool_d[0] > t2 and ip[IP_GLOBAL] and hint >= 0:
        m = ip[IP_M]
        start, ev = _descend(X, up, tag, meta, ip, q, ent)
        have_ent = True
        evals += ev
        seeds[0] = start
        gsize, ev = beam_search(X, dg, 0, 1, q, seeds, 1, m, tag, epoch,
                                pool_id[mh:], pool_d[mh:], pool_chk[mh:], half2)
        evals += ev
        size = _merge_pools(pool_id, pool_d, size, mh, gsize, m)
    j = pool_id[0]
    dj = pool_d[0]
    if half2 <= dj <= t2:
        j, dj, ev = two_hop(X, dg, q, j, tag, epoch, j, dj, half2)
        evals += ev
    return j, dj, k, size, have_ent, evals


@njit(cache=True)
def _insert_upper(X, up, tag, meta, fp, ip, g, ent, have_ent):
    """Register the new cell g in every upper layer it belongs to. Returns evals."""
    stride = ip[IP_STRIDE]
    evals = 0
    if not have_ent:
        for lev in range(MAX_LEVELS + 1):
            ent[lev] = 0
        b, ev = _descend(X, up, tag, meta, ip, X[g], ent)
        evals += ev
    mup = ip[IP_MUP]
    pool_id = np.empty(mup, np.int32)
    pool_d = np.empty(mup, np.float32)
    pool_chk = np.empty(mup, np.uint8)
    seeds = np.zeros(1, np.int32)
    div = stride
    lev = 1
    while lev <= MAX_LEVELS and g % div == 0:
        off = ip[IP_OFF + lev]
        up[off + g // div, 0] = 0
        if g == div:
            # the layer's second node: link it with the entry cell 0
            up[off, 0] = 1
            up[off, 1] = g
            up[off + 1, 0] = 1
            up[off + 1, 1] = 0
            meta[META_NLEV] = lev
        else:
            seeds[0] = ent[lev] if lev <= meta[META_NLEV] else 0
            epoch = _next_epoch(meta, tag)
            size, ev = beam_search(X, up, off, div, X[g], seeds, 1, mup, tag, epoch,
                                   pool_id, pool_d, pool_chk, -1.0)
            evals += ev
            evals += register(X, up, off, div, g, pool_id, pool_d, size, fp[FP_ALPHA2],
                              ip[IP_REVERSE_ALL])
        div *= stride
        lev += 1
    return evals


@njit(cache=True)
def _create(X, idg, dg, up, tag, meta, fp, ip, q, parent, pool_id, pool_d, size, ent,
            have_ent):
    g = meta[META_N]
    for k in range(q.shape[0]):
        X[g, k] = q[k]
    idg[0, g] = -1
    idg[1, g] = -1
    idg[2, g] = -1
    dg[g, 0] = 0
    meta[META_N] = g + 1
    evals = 0
    if g == 0:
        return g, evals
    idg_append(idg, parent, g)
    evals += register(X, dg, 0, 1, g, pool_id, pool_d, size, fp[FP_ALPHA2],
                      ip[IP_REVERSE_ALL])
    if g % ip[IP_STRIDE] == 0:
        evals += _insert_upper(X, up, tag, meta, fp, ip, g, ent, have_ent)
    return g, evals


@njit(cache=True)
def _scratch(ip):
    """Candidate pool and layer-entry buffers for one search, allocated once per call
    from Python (a batch reuses them for every row)."""
    m = ip[IP_M] + ip[IP_MHINT]
    return (np.empty(m, np.int32), np.empty(m, np.float32), np.empty(m, np.uint8),
            np.zeros(MAX_LEVELS + 1, np.int32))


@njit(cache=True)
def _propose(X, idg, dg, up, tag, meta, fp, ip, q, hint, pool_id, pool_d, pool_chk, ent):
    if not _finite(q):
        return BAD_INPUT, False, np.inf
    meta[META_PROPOSES] += 1
    if meta[META_N] == 0:
        g, ev = _create(X, idg, dg, up, tag, meta, fp, ip, q, -1, pool_id, pool_d, 0,
                        ent, False)
        return g, True, 0.0
    if hint >= meta[META_N]:
        hint = -1
    j, dj, k, size, have_ent, evals = _search(X, idg, dg, up, tag, meta, fp, ip, q, hint,
                                              pool_id, pool_d, pool_chk, ent)
    if dj <= fp[FP_T2]:
        meta[META_PROPOSE_EVALS] += evals
        return j, False, dj
    parent = j if ip[IP_IDG_FROM_DG] else k
    g, ev = _create(X, idg, dg, up, tag, meta, fp, ip, q, parent, pool_id, pool_d, size,
                    ent, have_ent)
    meta[META_PROPOSE_EVALS] += evals + ev
    meta[META_INSERT_EVALS] += evals + ev
    meta[META_INSERTS] += 1
    return g, True, 0.0


@njit(cache=True)
def propose_one(X, idg, dg, up, tag, meta, fp, ip, q, hint):
    """Alg. 3 decision for candidate q. Returns ``(cell, created, d2)``; cell is
    BAD_INPUT if q is not finite. The caller guarantees capacity for one more cell."""
    pool_id, pool_d, pool_chk, ent = _scratch(ip)
    return _propose(X, idg, dg, up, tag, meta, fp, ip, q, hint, pool_id, pool_d, pool_chk,
                    ent)


@njit(cache=True)
def insert_batch(X, idg, dg, up, tag, meta, fp, ip, Q):
    """Make every row of Q a cell, in order, whatever its distance to the others (used
    to rebuild an index from stored cells). The caller guarantees the capacity."""
    pool_id, pool_d, pool_chk, ent = _scratch(ip)
    for i in range(Q.shape[0]):
        q = Q[i]
        if meta[META_N] == 0:
            _create(X, idg, dg, up, tag, meta, fp, ip, q, -1, pool_id, pool_d, 0, ent, False)
            continue
        hint = meta[META_N] - 1
        j, dj, k, size, have_ent, evals = _search(X, idg, dg, up, tag, meta, fp, ip, q, hint,
                                                  pool_id, pool_d, pool_chk, ent)
        if size == 0:
            # the search stopped at a cell closer than t/2: link with its neighbourhood
            size = 1
            pool_id[0] = j
            pool_d[0] = dj
        _create(X, idg, dg, up, tag, meta, fp, ip, q, k, pool_id, pool_d, size, ent,
                have_ent)


@njit(cache=True)
def _locate(X, idg, dg, up, tag, meta, fp, ip, q, hint, pool_id, pool_d, pool_chk, ent):
    if not _finite(q):
        return BAD_INPUT, np.inf
    if meta[META_N] == 0:
        return -1, np.inf
    if hint >= meta[META_N]:
        hint = -1
    j, dj, k, size, have_ent, evals = _search(X, idg, dg, up, tag, meta, fp, ip, q, hint,
                                              pool_id, pool_d, pool_chk, ent)
    meta[META_LOCATES] += 1
    meta[META_LOCATE_EVALS] += evals
    return j, dj


@njit(cache=True)
def locate_one(X, idg, dg, up, tag, meta, fp, ip, q, hint):
    """The cell nearest to q as the index finds it: ``(cell, d2)``; (-1, inf) when empty,
    (BAD_INPUT, inf) when q is not finite."""
    pool_id, pool_d, pool_chk, ent = _scratch(ip)
    return _locate(X, idg, dg, up, tag, meta, fp, ip, q, hint, pool_id, pool_d, pool_chk,
                   ent)


@njit(cache=True)
def propose_batch(X, idg, dg, up, tag, meta, fp, ip, Q, hints, chain, start,
                  out_id, out_created, out_d2):
    """Propose the rows of Q in order from ``start``; each decision sees every earlier
    insert. Hint of row i: ``hints[i]`` if >= 0, else the previous row's cell when
    ``chain``. Stops early when the arrays are full; returns the next row to process."""
    cap = X.shape[0]
    pool_id, pool_d, pool_chk, ent = _scratch(ip)
    for i in range(start, Q.shape[0]):
        if meta[META_N] >= cap:
            return i
        h = hints[i]
        if h < 0 and chain and i > 0:
            h = out_id[i - 1]
        c, created, d2 = _propose(X, idg, dg, up, tag, meta, fp, ip, Q[i], h, pool_id,
                                  pool_d, pool_chk, ent)
        out_id[i] = c
        out_created[i] = created
        out_d2[i] = d2
    return Q.shape[0]


@njit(cache=True)
def locate_batch(X, idg, dg, up, tag, meta, fp, ip, Q, hints, chain, out_id, out_d2):
    """Locate the rows of Q; with ``chain``, each row starts from the previous row's cell."""
    pool_id, pool_d, pool_chk, ent = _scratch(ip)
    for i in range(Q.shape[0]):
        h = hints[i]
        if h < 0 and chain and i > 0:
            h = out_id[i - 1]
        c, d2 = _locate(X, idg, dg, up, tag, meta, fp, ip, Q[i], h, pool_id, pool_d,
                        pool_chk, ent)
        out_id[i] = c
        out_d2[i] = d2
