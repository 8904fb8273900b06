"""Where the controller steers next: a target state taken from the GP's own data.

Along a route the target is the future (``lookahead`` points on, in its own segment) of
the nearest archived point that moves at least ``min_step``: the nearest point is often
in a mentor's pause, and steering toward its future asks for no motion, so a tool at
rest would stay at rest. At the goal (holding) it is, of the demonstrated motions from
the nearest states, the one that ends closest to the goal's centre, made from the
state's own position: its motion, plus a fraction ``hold_pull`` of the way to the
archived state it started from (asking for the whole way in one lookahead, on an
unstable system, saturates the control and overshoots); at the goal but
not yet in the goal region, ``hold_pull`` of the way to the region's centre in the
dimensions it bounds, and elsewhere to the demonstrated state in the region nearest
that centre (the centre itself when the data show none). Holding where the cell's
data rest left the point a cell's width from a small goal; and a target on the
region's edge, where the local data only graze it, is a fixed point of the closed
loop just outside (docs/design.md, "Goals smaller than a cell"). The step toward
the target is clipped to the largest change the local data show: a target across a jump
between stitched segments would otherwise demand forces nobody applied.
"""
from __future__ import annotations

import numpy as np

from ..goals import Region

# 1: a holding target is the archived state's own future, as it always was; a task
# whose system is unstable may do better with less (a tuned knob of ``eval gym``;
# docs/design.md, "Holding an unstable system")
HOLD_PULL = 1.0


class TargetSelector:
    """Targets from the training rows of the last fit.

    Parameters
    ----------
    space : StateSpace
    goal : state (D,) or Region
    rel : bool array (E,)
        The relative columns: the target there is the state's own value plus the
        archived change.
    min_step : float
        Normalised distance over ``lookahead`` points a target's source must move.
    hold_candidates : int
        Nearest archived states whose motions compete when holding.
    hold_pull : float in [0, 1]
        When holding, the fraction of the gap to an archived state that its motion's
        target closes (1: the archived state's own future); outside the goal region,
        the fraction of the way to the region's centre (see the module docstring).
    """

    def __init__(self, space, goal, rel, min_step=0.0, hold_candidates=8, hold_pull=HOLD_PULL):
        if not 0.0 <= float(hold_pull) <= 1.0:
            raise ValueError(f"hold_pull must be in [0, 1], not {hold_pull!r}")
        self.space, self.goal, self.rel = space, goal, rel
        self.min_step = float(min_step)
        self.hold_pull = float(hold_pull)
        self.hold_candidates = int(hold_candidates)

    def fit(self, X, holding):
        """Learn from the GP's training inputs ``X`` (n, 2E): ``[z, dz]`` rows."""
        E = self.space.encoded_dim
        self.dz_max_ = np.abs(X[:, E:2 * E]).max(0) + 1e-12
        moving = np.sqrt((X[:, E:2 * E] ** 2).sum(1)) >= self.min_step
        self.route_ref_ = X[moving] if moving.any() else X
        self.holding_ = bool(holding)
        self.goal_ref_ = None
        if holding:
            self.hold_ref_, self.goal_ref_ = self._in_goal(X[:, :2 * E])
        return self

    def __call__(self, z):
        """The (clipped) target for normalised state ``z`` (E,)."""
        return z + np.clip(self._target(z) - z, -self.dz_max_, self.dz_max_)

    def _target(self, z):
        E = len(z)
        zq = np.where(self.rel, 0.0, z)      # how the GP's data hold the state
        own = np.where(self.rel, z, 0.0)     # the relative dimensions' own values
        if self.holding_:
            H = self.hold_ref_
            if isinstance(self.goal, Region) and not self.goal.contains(
                    self.space.decode(z[None]))[0]:
                if self.goal_ref_ is None:
                    return self._goal_centre(z)
                F = self.goal_ref_ + own
                f = F[int(np.argmin(((F - self._goal_centre(z)) ** 2).sum(1)))]
                return z + self.hold_pull * (self._goal_centre(f) - z)
            near = np.argsort(((H[:, :E] - zq) ** 2).sum(1))[:self.hold_candidates]
            F = self._pulled(z, own, H[near])
            c = self._goal_centre(z)
            return F[int(np.argmin(((F - c) ** 2).sum(1)))]
        H = self.route_ref_
        i = int(np.argmin(((H[:, :E] - zq) ** 2).sum(1)))
        return H[i, :E] + H[i, E:2 * E] + own

    def _pulled(self, z, own, R):
        """Each row's motion from ``z``, plus ``hold_pull`` of the way to its state."""
        E = len(z)
        return z + R[:, E:] + self.hold_pull * (R[:, :E] + own - z)

    def _in_goal(self, X):
        """Rows ``[z, dz]`` whose future state lies in the goal region (all of them when
        none does or the goal is a state), and those futures (None when there are none
        or the goal is a state)."""
        if not isinstance(self.goal, Region):
            return X, None
        E = X.shape[1] // 2
        F = X[:, :E] + X[:, E:]
        inside = self.goal.contains(self.space.decode(F))
        return (X[inside], F[inside]) if inside.any() else (X, None)

    def _goal_centre(self, z):
        """The goal state nearest in spirit to z: for a region, the box centre in the
        dimensions it bounds and z's own values elsewhere (normalised)."""
        if not isinstance(self.goal, Region):
            return self.space.encode(self.goal)
        x = self.space.decode(z[None])[0]
        for k, (lo, hi) in self.goal.bounds.items():
            x[self.space.names.index(k)] = 0.5 * (lo + hi)
        return self.space.encode(x)
