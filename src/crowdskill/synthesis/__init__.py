"""Skill synthesis: the online re-synthesis controller and its parts.

- :mod:`.controller`: :class:`SkillController` (locate, route, fit, act, every period).
- :mod:`.training`: which archived data train the local GP, as which rows.
- :mod:`.targets`: the target state the GP is asked to reach.
- :mod:`.recovery`: stalled routes, cells without a route, states off the library.
- :mod:`.goal_conditioned`: a new goal per episode without refitting.
- :mod:`.phased`: a task in phases, one goal-conditioned controller per phase.
- :mod:`.events`: a task on discrete goal dimensions, one event at a time.
"""
from .controller import Decision, SkillController
from .events import EventController
from .goal_conditioned import GoalConditioned
from .phased import PhasedController
from .training import fit_hyperparameters, pairs, relative_mask

__all__ = ["SkillController", "Decision", "GoalConditioned", "PhasedController",
           "EventController", "pairs",
           "relative_mask", "fit_hyperparameters"]
