"""Goals of a skill: a state, or a region over some state dimensions."""
from __future__ import annotations

import numpy as np


class Region:
    """A goal region: a box over some named dimensions, optionally with a predicate.

    ``Region(space, {"x": (0.75, 0.85), "v": (-0.05, 0.05)})`` is "the block at
    x = 0.8 with |v| < 0.05". ``predicate(states (N, D)) -> bool (N,)`` may add any
    condition; a state is in the region when it satisfies the box and the predicate.
    ``dims``: the dimensions (names) the predicate reads (default all), so that
    :meth:`on` can re-express the region on a space holding only those.
    """

    def __init__(self, space, bounds=None, predicate=None, name=None, dims=None):
        self.space = space
        self.dims = tuple(space.names if dims is None else dims)
        unknown = [k for k in self.dims if k not in space.names]
        if unknown:
            raise ValueError(f"goal region: dims {unknown} are not state dimensions "
                             f"({', '.join(space.names)})")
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
        if self.predicate is not None and ok.any():
            # only the rows inside the box: a goal scans every archived point
            ok[ok] = np.asarray(self.predicate(S[ok]), bool)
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

    def on(self, space):
        """The same region on another ``space`` (say, a phase's: :mod:`crowdskill.phases`),
        matched by dimension names; every dimension the box bounds or the predicate reads
        (``dims``) must be one of ``space``'s. The predicate sees rows in this region's
        layout, NaN in the dimensions it does not read."""
        if space == self.space:
            return self
        used = list(self.bounds) + ([k for k in self.dims if k not in self.bounds]
                                    if self.predicate is not None else [])
        missing = [k for k in used if k not in space.names]
        if missing:
            raise ValueError(f"goal region {self.name!r}: {missing} are not dimensions of "
                             f"{space} (the predicate reads {list(self.dims)})")
        predicate = None
        if self.predicate is not None:
            mine = [self.space.names.index(k) for k in self.dims]
            theirs = [space.names.index(k) for k in self.dims]
            inner, D = self.predicate, self.space.dim

            def predicate(S):
                full = np.full((len(S), D), np.nan)
                full[:, mine] = S[:, theirs]
                return inner(full)
        return Region(space, self.bounds, predicate, self.name,
                      dims=self.dims if self.predicate is not None else list(self.bounds))

    def to_dict(self):
        if self.predicate is not None:
            raise ValueError("a region with a predicate cannot be serialised")
        return {"bounds": {k: list(v) for k, v in self.bounds.items()}}

    def __repr__(self):
        return f"Region({self.name})"
