"""The one distance function of the index: squared Euclidean on float32 centres.

Every kernel measures distance through these two functions, so the metric and its
counting live in one place. Squared distances are compared throughout; thresholds
are squared once at the boundary.
"""
from numba import njit


@njit(inline="always", fastmath=True, cache=True)
def sqdist(X, i, q):
    """Squared distance between centre ``X[i]`` and query ``q``."""
    s = 0.0
    for k in range(q.shape[0]):
        d = X[i, k] - q[k]
        s += d * d
    return s


@njit(inline="always", fastmath=True, cache=True)
def sqdist_rows(X, i, j):
    """Squared distance between centres ``X[i]`` and ``X[j]``."""
    s = 0.0
    for k in range(X.shape[1]):
        d = X[i, k] - X[j, k]
        s += d * d
    return s
