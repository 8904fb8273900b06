"""State spaces: per-dimension ranges, units and angle wrapping, and the normalised
coordinates in which cells are measured."""
from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Angles (rad, any shape) wrapped into [-pi, pi): the one place angles are wrapped
    (a space's periodic dimensions: :meth:`StateSpace.wrap`)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def spread(a, periodic=False):
    """The 10-90 % range of values ``a`` (N,) (an angle's about its circular mean,
    wrapped): a few odd values (a grasp of a cube that tumbled) do not decide it."""
    a = np.asarray(a, np.float64)
    if periodic:
        a = wrap_angle(a - np.angle(np.exp(1j * a).mean()))
    return float(np.subtract(*np.percentile(a, [90, 10])))


class StateSpace:
    """A box of states with named dimensions.

    Parameters
    ----------
    names : sequence of str, length D
    low, high : array-like (D,)
        The range of each dimension, in its own units. A periodic dimension's range is
        one period (e.g. -pi..pi for an angle in rad).
    units : sequence of str, optional
    periodic : sequence of bool or of names, optional
        Dimensions that wrap around (angles).
    tolerance : float or array-like (D,)
        How far outside its range a state may lie, as a fraction of the range, before
        validation rejects it (one for all dimensions, or one each).

    Normalised coordinates (:meth:`encode`) map each linear dimension's range onto
    [0, 1] and each periodic dimension onto a circle of circumference 1 (two
    coordinates), so one distance means the same in every dimension and an angle near
    +pi is close to one near -pi. The encoded dimension is D plus the number of
    periodic dimensions.
    """

    def __init__(self, names, low, high, units=None, periodic=None, tolerance=0.05):
        self.names = [str(n) for n in names]
        D = len(self.names)
        if D == 0:
            raise ValueError("a state space needs at least one dimension")
        if len(set(self.names)) != D:
            raise ValueError("state dimension names must be unique")
        self.low = np.asarray(low, np.float64).reshape(-1)
        self.high = np.asarray(high, np.float64).reshape(-1)
        if self.low.shape != (D,) or self.high.shape != (D,):
            raise ValueError(f"low and high must have {D} entries, one per name")
        if not (np.isfinite(self.low).all() and np.isfinite(self.high).all()):
            raise ValueError("state ranges must be finite")
        bad = np.flatnonzero(self.high <= self.low)
        if bad.size:
            raise ValueError(f"dimension {self.names[bad[0]]!r}: high must exceed low")
        self.units = list(units) if units is not None else [""] * D
        if len(self.units) != D:
            raise ValueError(f"units must have {D} entries")
        per = np.zeros(D, bool)
        periodic = list(periodic) if periodic is not None else []
        if periodic and all(isinstance(p, (bool, np.bool_)) for p in periodic):
            if len(periodic) != D:
                raise ValueError(f"periodic mask must have {D} entries")
            per[:] = periodic
        else:
            for p in periodic:
                if p not in self.names:
                    raise ValueError(f"periodic dimension {p!r} is not a state name")
                per[self.names.index(p)] = True
        self.periodic = per
        tol = np.array(tolerance, np.float64)  # a copy
        if tol.shape not in ((), (D,)) or not np.isfinite(tol).all() or (tol < 0).any():
            raise ValueError(f"tolerance must be one number >= 0 or {D}, one per name")
        # one number where they are all the same, so that equal spaces compare equal
        self.tolerance = float(tol.flat[0]) if (tol == tol.flat[0]).all() else tol
        self._lin = np.flatnonzero(~per)
        self._per = np.flatnonzero(per)

    @property
    def dim(self):
        return len(self.names)

    @property
    def encoded_dim(self):
        return self.dim + len(self._per)

    @property
    def span(self):
        return self.high - self.low

    def wrap(self, X):
        """Periodic dimensions wrapped into [low, high)."""
        X = np.array(X, np.float64, copy=True)
        if self._per.size:
            lo, sp = self.low[self._per], self.span[self._per]
            X[..., self._per] = lo + np.mod(X[..., self._per] - lo, sp)
        return X

    def difference(self, a, b):
        """a - b per dimension, periodic ones taken the short way round."""
        d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
        if self._per.size:
            sp = self.span[self._per]
            d[..., self._per] = (d[..., self._per] + sp / 2) % sp - sp / 2
        return d

    def encode(self, X):
        """Normalised coordinates, shape (..., encoded_dim), float64."""
        X = np.asarray(X, np.float64)
        lin = (X[..., self._lin] - self.low[self._lin]) / self.span[self._lin]
        if not self._per.size:
            return lin
        phi = 2 * math.pi * (X[..., self._per] - self.low[self._per]) / self.span[self._per]
        r = 1.0 / (2 * math.pi)
        return np.concatenate([lin, r * np.cos(phi), r * np.sin(phi)], axis=-1)

    def decode(self, Z):
        """States (..., D) from normalised coordinates (..., encoded_dim): the inverse
        of :meth:`encode` (periodic dimensions come back wrapped into [low, high))."""
        Z = np.asarray(Z, np.float64)
        S = np.empty(Z.shape[:-1] + (self.dim,))
        nl, nper = len(self._lin), len(self._per)
        S[..., self._lin] = self.low[self._lin] + Z[..., :nl] * self.span[self._lin]
        if nper:
            c, s = Z[..., nl:nl + nper], Z[..., nl + nper:]
            S[..., self._per] = (self.low[self._per] + (np.arctan2(s, c) % (2 * np.pi))
                                 / (2 * np.pi) * self.span[self._per])
        return S

    def scale(self):
        """Units of each dimension per unit of normalised distance (for small steps)."""
        return self.span.copy()

    @property
    def tolerances(self):
        """The tolerance of each dimension (D,), a fraction of its range."""
        return np.broadcast_to(self.tolerance, (self.dim,)).astype(np.float64)

    def out_of_range(self, X):
        """Boolean mask (N, D) of entries outside the range by more than the tolerance
        (periodic dimensions are never out of range)."""
        X = np.asarray(X, np.float64)
        tol = self.tolerance * self.span
        bad = (X < self.low - tol) | (X > self.high + tol)
        bad[..., self._per] = False
        return bad

    def to_dict(self):
        return {"names": self.names, "low": self.low.tolist(), "high": self.high.tolist(),
                "units": self.units, "periodic": self.periodic.tolist(),
                "tolerance": (self.tolerance if isinstance(self.tolerance, float)
                              else self.tolerance.tolist())}

    @classmethod
    def from_dict(cls, d):
        return cls(d["names"], d["low"], d["high"], d.get("units"), d.get("periodic"),
                   d.get("tolerance", 0.05))

    def __eq__(self, other):
        return isinstance(other, StateSpace) and self.to_dict() == other.to_dict()

    def __repr__(self):
        return f"StateSpace({self.names})"
