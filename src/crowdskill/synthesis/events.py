"""crowdskill over a task whose goal is on discrete dimensions: the events that change
them (:mod:`crowdskill.event_finder`), one at a time, each reached by the re-synthesis
controller on its own library.

At every step the goal's configuration is read from the state. When it changes (an
event happened, meant or not) the next event is chosen again: of the kinds that begin
a shortest sequence of events to the goal (:meth:`~crowdskill.event_finder.EventModel.kinds_toward`),
the one whose library's routes reach its trigger at the least cost from the state. A
kind's library holds only the motions that ended in its event
(:class:`~crowdskill.event_finder.EventPhases`), so its routes press no other button on
the way. Each kind has one :class:`~.goal_conditioned.GoalConditioned` member toward
its trigger; its goal never changes, so the episode's goal costs only the search.

A press that bounces (the effector, leaving, comes down on the same button again and
toggles it back) leaves the controller holding at a trigger whose event has already
happened: nothing more will happen there. Held ``stuck_seconds`` without its event, the
controller backs off along the cheapest other kind's routes (they start from that
press, as the data left it) until the effector is as far from the trigger as the data's
effector was ``approach_steps`` before its events, then comes down again.
"""
from __future__ import annotations

import time

import numpy as np

from .goal_conditioned import GoalConditioned


class EventController:
    """``EventController(model, phases, libraries, seed=0, **controller_params)``:
    ``model`` an :class:`~crowdskill.event_finder.EventModel`, ``phases`` its
    :class:`~crowdskill.event_finder.EventPhases` (phase k: kind k), ``libraries``
    ``{phase name: library}``. Then the policy protocol: ``set_goal(goal)`` (a Region
    on ``phases.space`` or a state (D,)), ``reset(start)``, ``__call__(state (D,), t)
    -> control``; ``kind``: the event being reached, ``decision`` its member's,
    ``goal_seconds`` what each goal change took. ``stuck_seconds``: how long a member
    holds at its trigger without the event before it backs off (module docstring)."""

    def __init__(self, model, phases, libraries, seed=0, stuck_seconds=1.0,
                 **controller_params):
        if not stuck_seconds > 0:
            raise ValueError(f"stuck_seconds must be > 0, got {stuck_seconds}")
        self.stuck_seconds = float(stuck_seconds)
        missing = [ph.name for ph in phases if ph.name not in libraries]
        if missing:
            raise ValueError(f"no library for phase(s) {missing}")
        if len(phases) != len(model):
            raise ValueError(f"{len(phases)} phases for {len(model)} kinds of event")
        self.model, self.phases = model, phases
        self.names = [ph.name for ph in phases]
        self.libs = libraries
        self.members = {}
        for k, name in enumerate(self.names):
            m = GoalConditioned(libraries[name], seed=seed, **controller_params)
            m.set_goal(model.trigger(k))
            self.members[k] = m
        self.goal_seconds = []
        self.target = None
        self.reset()

    def set_goal(self, goal):
        t0 = time.perf_counter()
        self.target = self.model.goal_configuration(goal, self.phases.space)
        self.model.distances(self.target)
        self.goal_seconds.append(time.perf_counter() - t0)

    def reset(self, start=None):
        self.configuration = None
        self.kind = None
        self.decision = None
        self._held_since = None   # when the member began holding at its trigger
        self._backing = None      # the kind whose routes it backs off along

    def _choose(self, s, kinds=None):
        """The next kind from state ``s`` (D,): of ``kinds`` (default those toward the
        goal), the cheapest to reach; the one being reached where none is (at the goal,
        or no sequence of known events gets there)."""
        if kinds is None:
            kinds = self.model.kinds_toward(self.configuration, self.target)
        if not len(kinds):
            return self.kind if self.kind is not None else 0
        cost = []
        for k in kinds:
            name = self.names[k]
            cell, _ = self.libs[name].locate(self.phases.cut(name, s))
            cost.append(self.members[int(k)].controller.cost_to_go()[cell])
        return int(kinds[int(np.argmin(cost))])

    def __call__(self, state, t=0.0):
        if self.target is None:
            raise RuntimeError("set_goal(goal) first")
        s = np.asarray(state, np.float64)
        config = self.model.configuration(s)
        if config != self.configuration:
            self.configuration = config
            kind = self._choose(s)
            if kind != self.kind:
                self._start(kind, s)
            self.kind, self._backing, self._held_since = kind, None, None
        x = self.phases.cut(self.names[self.kind], s)
        if self._backing is not None and (self.model.distance_to_trigger(self.kind, x)
                                          >= self.model.approach_distances[self.kind]):
            self._backing = None          # far enough: come down again
            self._start(self.kind, s)
        k = self.kind if self._backing is None else self._backing
        member = self.members[k]
        u = member(self.phases.cut(self.names[k], s), t)
        self.decision = member.decision
        if self._backing is None:
            holding = self.decision is not None and self.decision.mode == "hold"
            if not holding:
                self._held_since = None
            elif self._held_since is None:
                self._held_since = t
            elif t - self._held_since >= self.stuck_seconds and len(self.model) > 1:
                others = np.array([j for j in range(len(self.model)) if j != self.kind])
                self._backing, self._held_since = self._choose(s, others), None
                self._start(self._backing, s)
        return u

    def _start(self, kind, s):
        self.members[kind].reset(self.phases.cut(self.names[kind], s))
