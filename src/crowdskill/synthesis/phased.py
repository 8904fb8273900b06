"""crowdskill over a task in phases (:mod:`crowdskill.phases`): one goal-conditioned
controller per phase, each on its phase's library.

At every step the task's rule names the phase (another phase is entered once it has
been named ``phases.hold`` steps in a row); the state is cut to that phase's
dimensions and its member acts. A member is reset when its phase begins, so a route
re-planned in the reach never carries over into the carry. A new episode goal rebuilds
only the members whose goal is the episode's (the others keep their phase's own goal),
and the GP's hyperparameters are fitted once per library, as in
:class:`~.goal_conditioned.GoalConditioned`."""
from __future__ import annotations

import time

import numpy as np

from ..goals import Region
from .goal_conditioned import GoalConditioned


class PhasedController:
    """``PhasedController(phases, libraries, seed=0, **controller_params)``:
    ``libraries`` maps each phase's name to its library (over that phase's space);
    ``controller_params`` go to every member. Then the policy protocol:
    ``set_goal(goal)`` (a Region on ``phases.space``, or a state (D,)), ``reset(start)``,
    ``__call__(state (D,), t) -> control``; ``phase`` is the phase of the last step,
    ``decision`` its member's, ``goal_seconds`` what each goal change took."""

    def __init__(self, phases, libraries, seed=0, **controller_params):
        missing = [ph.name for ph in phases if ph.name not in libraries]
        if missing:
            raise ValueError(f"no library for phase(s) {missing}")
        self.phases = phases
        self.members = {ph.name: GoalConditioned(libraries[ph.name], seed=seed,
                                                 **controller_params) for ph in phases}
        for ph in phases:
            if ph.goal is not None:
                self.members[ph.name].set_goal(ph.goal)
        self.goal_seconds = []
        self.phase = None
        self.decision = None
        self._other = 0   # steps in a row the rule has named another phase

    def set_goal(self, goal):
        t0 = time.perf_counter()
        for ph in self.phases:
            if ph.goal is None:
                g = (goal.on(ph.space) if isinstance(goal, Region)
                     else self.phases.cut(ph.name, goal))
                self.members[ph.name].set_goal(g)
        self.goal_seconds.append(time.perf_counter() - t0)

    def reset(self, start=None):
        self.phase = None
        self._other = 0

    def __call__(self, state, t=0.0):
        x = np.asarray(state, np.float64)
        name = self.phases.select(x, self.phase)
        if self.phase is not None and name != self.phase:
            # another phase is entered once the rule has named it ``phases.hold`` steps
            # in a row
            self._other += 1
            if self._other < self.phases.hold:
                name = self.phase
            else:
                self._other = 0
        else:
            self._other = 0
        member = self.members[name]
        mine = self.phases.cut(name, x)
        if name != self.phase:
            member.reset(mine)
            self.phase = name
        u = member(mine, t)
        self.decision = member.decision
        return u
