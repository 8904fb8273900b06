"""Skill synthesis over several partitions of the same demonstrations.

Cells are allocated in the order the data arrive (the first demonstration seeds them),
so the same demonstrations added in another order are another partition: other cells,
other edges, other routes. One partition can stitch two mentors' states into one cell
although no motion connects them, and route through that false shortcut; another can
leave a gap. Which of these a library has is luck, and a controller on one library
inherits it: on the bottle, success moved by tens of percent with a few per cent of
cell size. :class:`PartitionEnsemble` runs one :class:`~crowdskill.synthesis.SkillController`
per partition and plays, at every control period, the control of the member whose route
to the goal costs the median of the members' costs: the partitions that agree outvote
an optimistic shortcut and a pessimistic gap.
"""
from __future__ import annotations

import time

import numpy as np

from .synthesis import SkillController
from .synthesis.controller import ROUTED


class PartitionEnsemble:
    """Controllers on ``len(libraries)`` partitions of the same demonstrations.

    Parameters
    ----------
    libraries : list of KnowledgeLibrary
        The same demonstrations in different orders (:meth:`from_library` makes them
        from one library's raw log), at the same cell size.
    goal : state (D,) or Region
    hyper : GPHyperparameters, optional
        Shared by every member; fitted on the first library when not given.
    **controller_params
        Passed to every member's :class:`SkillController`.

    Members re-synthesize in turn, one per control period (each also re-plans at once
    when the state leaves its route), so a period costs about one re-synthesis and
    ``len(libraries)`` GP predictions. ``decision`` is the played member's.
    """

    def __init__(self, libraries, goal, hyper=None, seed=0, **controller_params):
        if not libraries:
            raise ValueError("an ensemble needs at least one library")
        sizes = {lib.cell_size for lib in libraries}
        if len(sizes) > 1:
            raise ValueError(f"the partitions must share one cell size, got {sorted(sizes)}")
        first = SkillController(libraries[0], goal, hyper=hyper, seed=seed, **controller_params)
        self.members_ = [first] + [
            SkillController(lib, goal, hyper=first.hyper, seed=seed, **controller_params)
            for lib in libraries[1:]]
        self.libraries = list(libraries)
        self.hyper = first.hyper
        self.decision = first.decision
        self.call_seconds = []
        self._k = 0

    @classmethod
    def from_library(cls, library, goal, partitions=3, seed=0, hyper=None, **controller_params):
        """``library`` and ``partitions - 1`` in-memory rebuilds of its raw log in
        shuffled orders (seeds ``seed + 1``, ...)."""
        libs = [library] + [library.rebuild(order_seed=seed + j) for j in range(1, partitions)]
        return cls(libs, goal, hyper=hyper, seed=seed, **controller_params)

    def reset(self, start=None):
        self._k = 0
        for m in self.members_:
            m.reset(start)
        self.decision = self.members_[0].decision

    def __call__(self, state, t):
        t0 = time.perf_counter()
        n = len(self.members_)
        us, costs = [], np.full(n, np.inf)
        for j, m in enumerate(self.members_):
            if self._k % n != j:
                m.defer()
            us.append(m(state, t))
            d = m.decision
            if d.mode == "hold":
                costs[j] = 0.0
            elif d.mode in ROUTED and np.isfinite(d.route_cost):
                costs[j] = d.route_cost
        self._k += 1
        routed = np.flatnonzero(np.isfinite(costs))
        if len(routed):
            order = routed[np.argsort(costs[routed], kind="stable")]
            pick = int(order[(len(order) - 1) // 2])
        else:
            pick = 0
        self.decision = self.members_[pick].decision
        self.call_seconds.append(time.perf_counter() - t0)
        return us[pick]

    @property
    def replans(self):
        return sum(m.replans for m in self.members_)

    def stats(self):
        """Re-synthesis times over all members, and the whole control call's."""
        r = np.concatenate([np.asarray(m.resynth_seconds) for m in self.members_]) * 1e3
        c = np.asarray(self.call_seconds) * 1e3
        pct = lambda a, q: float(np.percentile(a, q)) if len(a) else None
        return {"replans": self.replans, "resynth_p50_ms": pct(r, 50),
                "resynth_p99_ms": pct(r, 99), "control_p50_ms": pct(c, 50),
                "control_p99_ms": pct(c, 99)}
