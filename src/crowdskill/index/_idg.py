"""In-dataset graph (paper Alg. 1): monotonic greedy search over ordered neighbour lists.

Each node gets exactly one in-edge (it is appended to the end of one list when it is
created), so the IDG is a tree stored as three flat int32 rows:
``idg[0] = first child``, ``idg[1] = next sibling``, ``idg[2] = last child`` (-1 = none).
Lists are only ever appended to, so every earlier search path is preserved.
"""
from numba import njit

from ._distance import sqdist


@njit(cache=True)
def idg_search(X, idg, q, k, dk):
    """Alg. 1 from node ``k`` (at squared distance ``dk``): scan k's list in order and
    move to the first neighbour closer to q, restarting the scan there.

    Returns ``(k, dk, evals)``.
    """
    evals = 0
    c = idg[0, k]
    while c != -1:
        dc = sqdist(X, c, q)
        evals += 1
        if dc < dk:
            k = c
            dk = dc
            c = idg[0, k]
        else:
            c = idg[1, c]
    return k, dk, evals


@njit(cache=True)
def idg_append(idg, parent, node):
    """Append ``node`` to the end of ``parent``'s neighbour list."""
    last = idg[2, parent]
    if last == -1:
        idg[0, parent] = node
    else:
        idg[1, last] = node
    idg[2, parent] = node
    idg[0, node] = -1
    idg[1, node] = -1
    idg[2, node] = -1
