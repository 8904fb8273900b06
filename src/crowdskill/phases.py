"""A task in phases: skills that follow one another, each with its own state space and
library, and the task's rule for which phase a state is in.

A plain task has one phase (:meth:`Phases.single`). A task of several (the cube's
reach, then carry: :mod:`crowdskill.envs.ogbench_cube`) has them written down, or found
in its data (:mod:`crowdskill.phase_finder`): each phase's state (some of the task's
dimensions, or features of them: a phase's cells are measured only in its own state, so
"grasp the cube" is the same cells wherever the cube lies), the phase's own goal where
it has one, and ``select``. The controller runs one member per phase
(:class:`~crowdskill.synthesis.phased.PhasedController`); every phase's library holds
the same episodes, each in the phase's state (:meth:`Phases.demonstrations`).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .demonstrations import DemonstrationError
from .space import StateSpace


def subspace(space, names, weights=None):
    """The dimensions ``names`` of ``space`` as a space of their own. A weight ``w`` (by
    name; default 1) divides that dimension's range (its ends, so the range shrinks
    toward 0), so its cells are ``w`` times finer (normalised coordinates map a range
    onto [0, 1]). Each dimension's tolerance is set
    so that it accepts all that ``space`` accepts along it: exactly that where the
    weight is 1, and where it is not, no less (on the side where the divided range
    ends nearer the task's, more)."""
    weights = dict(weights or {})
    unknown = [n for n in list(names) + list(weights) if n not in space.names]
    if unknown:
        raise ValueError(f"{unknown} are not dimensions of {space}")
    cols = [space.names.index(n) for n in names]
    w = np.array([float(weights.get(n, 1.0)) for n in names])
    if (w <= 0).any():
        raise ValueError("weights must be positive")
    if (w[space.periodic[cols]] != 1).any():
        raise ValueError("a periodic dimension's range is its period: it takes no weight")
    low, high = space.low[cols] / w, space.high[cols] / w
    # the task's accepted range, as a fraction of this span beyond this range
    accepted = space.tolerances[cols] * space.span[cols]
    # (0 where a weight below 1 widens the range past what the task accepts)
    tol = np.maximum(np.maximum(low - (space.low[cols] - accepted),
                                (space.high[cols] + accepted) - high), 0.0) / (high - low)
    return StateSpace(list(names), low, high, [space.units[c] for c in cols],
                      space.periodic[cols], tolerance=tol)


class Phase:
    """One skill of a task. ``space``: its state space; ``goal``: its own goal, a
    :class:`~crowdskill.goals.Region` on ``space``, or None where its goal is the
    episode's (re-expressed on ``space``: :meth:`Region.on`). ``features``: how a task
    state becomes this phase's, ``features(states (..., D)) -> (..., D_phase)`` (say,
    the effector relative to the object: :mod:`crowdskill.phase_finder`); None: the
    task's dimensions of ``space``'s names (:func:`subspace`)."""

    def __init__(self, name, space, goal=None, features=None):
        if goal is not None and goal.space is not space:
            raise ValueError(f"phase {name!r}: its goal must be a region on its own space")
        self.name, self.space, self.goal = str(name), space, goal
        self.features = features

    def __repr__(self):
        return f"Phase({self.name!r}, {self.space.names})"


class Phases:
    """The phases of a task whose states lie in ``space``. ``select(state (D,),
    previous) -> name`` says which phase a state is in, given the phase of the step
    before (None at an episode's start); it is needed where there are several.
    ``hold``: how many steps in a row ``select`` must name another phase before a
    controller leaves the one it is in (1: at once)."""

    def __init__(self, space, phases, select=None, hold=1):
        if int(hold) < 1:
            raise ValueError(f"hold must be >= 1 step, got {hold}")
        self.hold = int(hold)
        self.space = space
        self.phases = list(phases)
        names = [ph.name for ph in self.phases]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"phases need distinct names, got {names}")
        if len(names) > 1 and select is None:
            raise ValueError("several phases need a select(state, previous) rule")
        self.columns = {}
        for ph in self.phases:
            if ph.features is not None:
                continue
            missing = [n for n in ph.space.names if n not in space.names]
            if missing:
                raise ValueError(f"phase {ph.name!r}: {missing} are not dimensions of {space}")
            self.columns[ph.name] = np.array([space.names.index(n) for n in ph.space.names])
        self._select = select

    @classmethod
    def single(cls, space, name="task"):
        """A plain task: one phase over the whole space, the episode's goal."""
        return cls(space, [Phase(name, space)])

    def __len__(self):
        return len(self.phases)

    def __iter__(self):
        return iter(self.phases)

    def __getitem__(self, name):
        for ph in self.phases:
            if ph.name == name:
                return ph
        raise KeyError(name)

    def select(self, state, previous=None):
        """The phase ``state`` (D,) is in."""
        if self._select is None:
            return self.phases[0].name
        name = self._select(state, previous)
        if name not in {ph.name for ph in self.phases}:
            raise ValueError(f"select gave {name!r}, not a phase "
                             f"({[ph.name for ph in self.phases]})")
        return name

    def cut(self, name, states):
        """States (..., D) as phase ``name``'s (..., D_phase)."""
        X = np.asarray(states, np.float64)
        ph = self[name]
        return X[..., self.columns[name]] if ph.features is None else ph.features(X)

    def demonstrations(self, demos):
        """``{phase name: demonstrations}``: the same episodes, each in the phase's
        state (mentor, source, outcome and times kept)."""
        out = {}
        for ph in self.phases:
            if len(self.phases) == 1 and ph.features is None and ph.space.names == self.space.names:
                out[ph.name] = list(demos)
                continue
            out[ph.name] = [dataclasses.replace(d, states=self._cut_demo(d, ph), state_names=None)
                            for d in demos]
        return out

    def _cut_demo(self, demo, phase):
        if demo.state_names is None:
            return self.cut(phase.name, demo.states)
        # a demonstration that names its columns may hold them in another order: a
        # phase of columns takes its own, a phase of features the task's
        wanted = phase.space.names if phase.features is None else self.space.names
        missing = [n for n in wanted if n not in demo.state_names]
        if missing:
            raise DemonstrationError("state_names", f"lacks {missing}, needed by phase "
                                                    f"{phase.name!r}")
        names = list(demo.state_names)
        X = demo.states[:, [names.index(n) for n in wanted]]
        return X if phase.features is None else phase.features(X)
