"""Score a stream of cell decisions against the exact ones.

A method's decisions are replayed against its own cells: decision i saw the cells
created before it (``n_before[i]`` of them, in creation order), so the exact decision
is "merge into the exact nearest of those if within t, else new". This is exact and
needs no second index run; the nearest-neighbour searches use a KD-tree over the
method's final centres, restricted to earlier ids. Each check is exact; on long streams
a uniform random sample of the decisions is checked (in 12-D a KD-tree ball query at
1e6 cells costs about a millisecond, so all 5e6 decisions would take hours).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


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
    ids = np.asarray(ids)
    created = np.asarray(created, bool)
    n_before = np.concatenate([[0], np.cumsum(created)[:-1]])
    tree = cKDTree(centres)
    checked = np.ones(len(Q), bool)
    if sample is not None and sample < len(Q):
        checked[:] = False
        checked[np.random.default_rng(seed).choice(len(Q), int(sample), replace=False)] = True
    # new cells: was an earlier cell within t?
    new_idx = np.flatnonzero(created & checked)
    false_new = 0
    for i, nb in zip(new_idx, tree.query_ball_point(Q[new_idx], t, workers=-1)):
        if any(j < n_before[i] for j in nb):
            false_new += 1
    # merges: was a strictly closer earlier cell available?
    mer = np.flatnonzero(~created & checked)
    d_given = np.linalg.norm(Q[mer] - centres[ids[mer]], axis=1)
    false_merge = int((d_given > t * (1 + 1e-6)).sum())
    ok = d_given <= t * (1 + 1e-6)
    mer, d_given = mer[ok], d_given[ok]
    for i, dg, nb in zip(mer, d_given, tree.query_ball_point(Q[mer], d_given * (1 - 1e-6),
                                                             workers=-1)):
        for j in nb:
            if j < n_before[i] and j != ids[i]:
                false_merge += 1
                break
    return false_new, false_merge


def exact_nearest(centres, Q):
    """Exact nearest cell of each row of Q: (ids, distances)."""
    d, j = cKDTree(np.asarray(centres, np.float64)).query(np.asarray(Q, np.float64))
    return j, d
