"""crowdskill on goals that change per episode (goal-conditioned benchmarks).

The GP's hyperparameters are fitted once per library; each new goal only makes a new
:class:`~.controller.SkillController` over the same library (its goal cells and cost to
go), so a goal change costs milliseconds, not a refit."""
from __future__ import annotations

import time

from .controller import SkillController
from .training import fit_hyperparameters, relative_mask


class GoalConditioned:
    """A policy with ``set_goal(goal)`` (a state or a Region), then the usual
    ``reset(start)`` and ``__call__(state, t)``; ``controller_params`` go to every
    :class:`SkillController`. ``goal_seconds``: how long each goal change took."""

    def __init__(self, library, hyper=None, seed=0, **controller_params):
        self.lib = library
        self.params = controller_params
        self.seed = seed
        rel = relative_mask(library.space, controller_params.get("relative", ()))
        self.hyper = hyper or fit_hyperparameters(library, controller_params.get("lookahead", 3),
                                                  rel, seed=seed)
        self.controller = None
        self.goal_seconds = []

    def set_goal(self, goal):
        t0 = time.perf_counter()
        self.controller = SkillController(self.lib, goal, hyper=self.hyper, seed=self.seed,
                                          **self.params)
        self.goal_seconds.append(time.perf_counter() - t0)

    def reset(self, start=None):
        if self.controller is None:
            raise RuntimeError("set_goal(goal) first")
        self.controller.reset(start)
        self.decision = self.controller.decision

    def __call__(self, state, t=0.0):
        u = self.controller(state, t)
        self.decision = self.controller.decision
        return u
