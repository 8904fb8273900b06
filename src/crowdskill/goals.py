"""Goals of a skill: a state, or a region over some state dimensions."""
from __future__ import annotations

import numpy as np


class Region:
    """A goal region: a box over some named dimensions, optionally with a predicate.

    ``Region(space, {"x": (0.75, 0.85), "v": (-0.05, 0.05)})`` is "the block at
    x = 0.8 with |v| < 0.05". ``predicate(states (N, D)) -> bool (N,)`` may add any
    condition; a state is in the region when it satisfies the box and the predicate.
    """

    def __init__(self, space, bounds=None, predicate=None, name=None):
        self.space = space
        self.bounds = {}
        for k, (lo, hi) in (bounds or {}).items():
            if k not in space.names:
                raise ValueError(f"goal region: {k!r} is not a state dimension "
                                 f"({', '.join(space.names)})")
            if not lo <= hi:
                raise ValueError(f"goal region: {k}: low {lo} exceeds high {hi}")
            self.bounds[k] = (float(lo), float(hi))
        if not self.bounds and predicate is None:
            raise ValueError("a goal region needs bounds or a predicate")
        self.predicate = predicate
        self.name = name or ", ".join(f"{k} in [{lo:g}, {hi:g}]" for k, (lo, hi) in self.bounds.items())

    def contains(self, states):
        S = np.atleast_2d(np.asarray(states, np.float64))
        ok = np.ones(len(S), bool)
        for k, (lo, hi) in self.bounds.items():
            c = S[:, self.space.names.index(k)]
            ok &= (c >= lo) & (c <= hi)
        if self.predicate is not None:
            ok &= np.asarray(self.predicate(S), bool)
        return ok

    def distance(self, states):
        """Distance (N,) of each state to the region's box, in normalised units of the
        space (the predicate is not measured: 0 inside the box)."""
        S = np.atleast_2d(np.asarray(states, np.float64))
        d2 = np.zeros(len(S))
        for k, (lo, hi) in self.bounds.items():
            i = self.space.names.index(k)
            c = S[:, i]
            gap = np.maximum(lo - c, 0.0) + np.maximum(c - hi, 0.0)
            d2 += (gap / self.space.span[i]) ** 2
        return np.sqrt(d2)

    def to_dict(self):
        if self.predicate is not None:
            raise ValueError("a region with a predicate cannot be serialised")
        return {"bounds": {k: list(v) for k, v in self.bounds.items()}}

    def __repr__(self):
        return f"Region({self.name})"
