"""A task whose goal is on discrete dimensions (switches, lights, a puzzle's buttons),
its events found in its demonstrations, with no knowledge of the task but the
dimensions its goal is on.

1. **Discrete.** Every goal dimension takes only the integers 0..n-1 in the data (to
   within ``atol``); its number of values is n.
2. **Events.** An event is a step after which the goal's dimensions differ; its
   *effect* is the change, each dimension's modulo its number of values (a toggle of
   a light and its neighbours is the same effect whichever lights were on). The events
   of one effect are one *kind* (at least ``min_events`` of them; fewer are accidents).
3. **What triggers a kind**: the states at which its events happened, on the
   dimensions that tell it: a dimension whose spread at the kind's events is at most
   ``exit_spread`` of its spread over the data (10-90 % ranges, as in
   :mod:`crowdskill.phase_finder`; the effector above the button, at the height that
   presses it). The task's skill is one library over the dimensions that tell at least
   half of the kinds, and those the data *hold* (their spread over the data at most
   ``exit_spread`` of their range: the puzzle's gripper, kept closed, without which
   the fingers straddle a button instead of pressing it). Each kind's trigger is a box
   around the median of its events (an angle's circular mean), each side's half-width
   the ``coverage`` quantile of their distances from it along that dimension; its
   *approach distance* is how far from the trigger the effector was ``approach_steps``
   before the event (the median, in normalised coordinates): where a controller that
   pressed and bounced back goes to come down again.
4. **Which event next** (:class:`EventModel`): the goal's configuration is reached by
   a sequence of events, each kind assumed possible from every configuration with the
   effect it had in the data; breadth-first search from the goal gives every
   configuration's fewest events, and of the kinds that begin a shortest sequence the
   controller takes the cheapest to reach (:class:`~crowdskill.synthesis.events.EventController`).

5. **One library per kind** (:class:`EventPhases`): the pieces of the episodes that
   end in an event of that kind, each from the episode's start or the event before.
   Its routes lead to that event and through no other: a library of the whole
   episodes routes the effector across other buttons' presses (a segment that presses
   one button on its way to the next), and the unmeant press undoes the plan.

``EventFinder(goal_dims).fit(space, demos)`` sets ``model_`` (the
:class:`EventModel`), ``phases_`` (an :class:`EventPhases`) and ``report_`` (what was
found, JSON-ready).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .demonstrations import DemonstrationError
from .goals import Region
from .phases import Phase, Phases, subspace
from .space import spread

MAX_CONFIGURATIONS = 1 << 22   # a breadth-first search over them takes a few seconds


class EventModel:
    """The events of a task on discrete goal dimensions. ``values`` (K,): each goal
    dimension's number of values; ``effects`` (E, K) int: each kind's change;
    ``centres`` (E, S) and ``half_widths`` (E, S): each kind's trigger, a box over the
    dimensions of ``skill_space`` in their own units; ``goal_cols``: the goal
    dimensions' columns in the task's state."""

    def __init__(self, goal_cols, values, effects, skill_space, centres, half_widths,
                 approach_distances=None):
        self.goal_cols = np.asarray(goal_cols, int)
        self.values = np.asarray(values, np.int64)
        self.effects = np.asarray(effects, np.int64).reshape(-1, len(self.values))
        self.skill_space = skill_space
        self.centres = np.asarray(centres, np.float64)
        self.half_widths = np.asarray(half_widths, np.float64)
        self.approach_distances = (np.zeros(len(self.centres)) if approach_distances is None
                                   else np.asarray(approach_distances, np.float64))
        n = int(np.prod(self.values))
        if n > MAX_CONFIGURATIONS:
            raise ValueError(f"{n} configurations of the goal's dimensions: more than the "
                             f"{MAX_CONFIGURATIONS} a breadth-first search here covers")
        self._radix = np.cumprod(np.r_[1, self.values[:-1]])
        digits = (np.arange(n)[:, None] // self._radix) % self.values
        # successor of every configuration under every kind: (E, n)
        self._next = np.stack([self._index((digits + e) % self.values) for e in self.effects]) \
            if len(self.effects) else np.zeros((0, n), np.int64)
        self._distances = {}
        self._kind_of = {tuple(int(v) for v in e): k for k, e in enumerate(self.effects)}

    def __len__(self):
        return len(self.effects)

    def _index(self, digits):
        return np.asarray(digits, np.int64) @ self._radix

    def configuration(self, state):
        """The index of the goal dimensions' configuration at ``state`` (D,)."""
        v = np.rint(np.asarray(state, np.float64)[self.goal_cols]).astype(np.int64)
        return int(self._index(np.clip(v, 0, self.values - 1)))

    def goal_configuration(self, goal, space):
        """The configuration a goal asks for: a :class:`Region` on ``space`` (the middle
        of its bounds on the goal dimensions) or a state (D,)."""
        if isinstance(goal, Region):
            names = [space.names[c] for c in self.goal_cols]
            missing = [n for n in names if n not in goal.bounds]
            if missing:
                raise ValueError(f"goal {goal.name!r} does not bound {missing}: an event "
                                 "task's goal gives every goal dimension's value")
            state = np.zeros(space.dim)
            state[self.goal_cols] = [sum(goal.bounds[n]) / 2 for n in names]
            return self.configuration(state)
        return self.configuration(goal)

    def distances(self, target):
        """The fewest events from every configuration to ``target`` (-1: none reach it)."""
        if target not in self._distances:
            d = np.full(self._next.shape[1], -1, np.int64)
            d[target] = 0
            level = 0
            while True:
                reach = ((d < 0) & (d[self._next] == level).any(0)) if len(self) else None
                if reach is None or not reach.any():
                    break
                level += 1
                d[reach] = level
            self._distances[target] = d
        return self._distances[target]

    def kinds_toward(self, configuration, target):
        """The kinds that begin a shortest sequence of events from ``configuration`` to
        ``target`` (none at the target, or where no sequence of known kinds reaches it)."""
        d = self.distances(target)
        here = d[configuration]
        if here <= 0:
            return np.zeros(0, int)
        return np.flatnonzero(d[self._next[:, configuration]] == here - 1)

    def pieces(self, states):
        """``[(start, stop, kind)]``: the rows of an episode's states (N, D) from its
        start or an event's state to the next event's (``stop`` inclusive), one per
        event of a known kind (a piece that ends in an accident is left out)."""
        out, start = [], 0
        for t, effect in _jumps(states, self.goal_cols, self.values):
            kind = self._kind_of.get(effect)
            if kind is not None and t + 1 > start:
                out.append((start, t + 1, kind))
            start = t + 1
        return out

    def distance_to_trigger(self, kind, x):
        """How far skill state ``x`` (S,) is from kind ``kind``'s trigger centre
        (normalised coordinates of ``skill_space``)."""
        sp = self.skill_space
        return float(np.linalg.norm(sp.encode(np.asarray(x)[None])[0]
                                    - sp.encode(self.centres[kind][None])[0]))

    def trigger(self, kind):
        """Kind ``kind``'s trigger as a :class:`Region` on ``skill_space``."""
        c, h, sp = self.centres[kind], self.half_widths[kind], self.skill_space
        return Region(sp, predicate=lambda S: (np.abs(sp.difference(S, c)) <= h).all(1),
                      name=f"trigger of event kind {kind}", dims=sp.names)


class EventFinder:
    """``EventFinder(goal_dims, ...)``: parameters as in the module's docstring.
    ``fit(space, demos)`` reads demonstrations whose states (N, D) are in ``space`` and
    sets ``model_``, ``phases_`` and ``report_``."""

    def __init__(self, goal_dims, atol=1e-3, min_events=10, exit_spread=0.2, coverage=0.9,
                 approach_steps=5):
        self.goal_dims = tuple(goal_dims)
        if not self.goal_dims:
            raise ValueError("goal_dims: the dimensions the task's goal is on, at least one")
        for name, v in (("exit_spread", exit_spread), ("coverage", coverage)):
            if not 0.0 < v <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v}")
        if min_events < 2 or not atol > 0 or approach_steps < 1:
            raise ValueError("min_events must be >= 2, atol > 0 and approach_steps >= 1")
        self.approach_steps = int(approach_steps)
        self.atol, self.min_events = float(atol), int(min_events)
        self.exit_spread, self.coverage = float(exit_spread), float(coverage)

    def fit(self, space, demos):
        missing = [n for n in self.goal_dims if n not in space.names]
        if missing:
            raise ValueError(f"goal_dims {missing} are not dimensions of {space}")
        episodes = [np.asarray(d.states, np.float64) for d in demos if len(d) > 1]
        if not episodes:
            raise ValueError("no demonstration of two states or more to find events in")
        X = np.concatenate(episodes)
        cols = np.array([space.names.index(n) for n in self.goal_dims])
        G = X[:, cols]
        off = np.abs(G - np.rint(G)).max(0)
        if (off > self.atol).any() or (np.rint(G) < 0).any():
            bad = [n for n, o in zip(self.goal_dims, off) if o > self.atol]
            raise ValueError(f"goal dimensions {bad or list(self.goal_dims)} are not "
                             "discrete (integers from 0): no events to find")
        values = np.rint(G).max(0).astype(np.int64) + 1
        effects, triggers, before = self._events(episodes, cols, values)
        kinds = [e for e in effects if len(triggers[e]) >= self.min_events]
        if not kinds:
            raise ValueError(f"no kind of event happens {self.min_events} times or more")
        data_spread = np.array([spread(X[:, c], bool(p)) for c, p in enumerate(space.periodic)])
        other = [c for c in range(space.dim) if c not in cols and data_spread[c] > 0]
        tells = {e: [c for c in other
                     if spread(np.array(triggers[e])[:, c], bool(space.periodic[c]))
                     <= self.exit_spread * data_spread[c]] for e in kinds}
        telling = [c for c in other if sum(c in t for t in tells.values()) >= len(kinds) / 2]
        if not telling:
            raise ValueError("no dimension tells where the events happen")
        # held: kept within a fifth of its range by the data, but not constant (a
        # gripper closed at each episode's start and kept so has no 10-90 % spread)
        held = [c for c in range(space.dim) if c not in cols and c not in telling
                and np.ptp(X[:, c]) > 0 and data_spread[c] <= self.exit_spread * space.span[c]]
        skill = sorted(telling + held)
        sub = subspace(space, [space.names[c] for c in skill])
        centres, widths, approach, report = [], [], [], []
        for e in kinds:
            T = np.array(triggers[e])[:, skill]
            c = _centre(T, sub.periodic)
            h = np.quantile(np.abs(sub.difference(T, c)), self.coverage, axis=0)
            centres.append(c)
            widths.append(np.maximum(h, 1e-6 * sub.span))
            B = sub.encode(np.array(before[e])[:, skill]) if before[e] else sub.encode(c[None])
            approach.append(float(np.median(np.linalg.norm(B - sub.encode(c[None]), axis=1))))
            report.append({"changes": [self.goal_dims[k] for k in np.flatnonzero(e)],
                           "events": len(triggers[e]), "at": c.tolist(),
                           "half_widths": widths[-1].tolist(), "approach_distance": approach[-1]})
        self.model_ = EventModel(cols, values, kinds, sub, centres, widths, approach)
        self.phases_ = EventPhases(space, sub, self.model_)
        seen = len({tuple(r) for r in np.rint(G).astype(np.int64)})
        self.report_ = {"goal_dims": list(self.goal_dims), "values": values.tolist(),
                        "configurations_seen": seen, "skill_dims": sub.names,
                        "held_dims": [space.names[c] for c in held],
                        "events": int(sum(len(v) for v in triggers.values())),
                        "accidents": int(sum(len(triggers[e]) for e in effects if e not in kinds)),
                        "kinds": report}
        return self

    def _events(self, episodes, cols, values):
        """``{effect: [state after the event, ...]}`` over every step of every episode
        after which the goal's dimensions differ, and ``{effect: [state
        approach_steps before it, ...]}`` (where no other event came between)."""
        triggers, before = {}, {}
        for S in episodes:
            last = -1
            for t, effect in _jumps(S, cols, values):
                triggers.setdefault(effect, []).append(S[t + 1])
                b = before.setdefault(effect, [])
                if t + 1 - self.approach_steps > last:
                    b.append(S[t + 1 - self.approach_steps])
                last = t + 1
        return list(triggers), triggers, before


class EventPhases(Phases):
    """One phase per kind of event of ``model``, named ``event-K``, each over the
    skill's space ``sub``; a phase's demonstrations are the pieces of the episodes
    that end in an event of its kind (:meth:`EventModel.pieces`). Which phase comes
    next depends on the goal, not on the state alone: the controller chooses
    (:class:`~crowdskill.synthesis.events.EventController`)."""

    def __init__(self, space, sub, model):
        super().__init__(space, [Phase(f"event-{k}", sub) for k in range(len(model))],
                         select=self._chosen_by_the_controller)
        self.model = model

    @staticmethod
    def _chosen_by_the_controller(state, previous):
        raise RuntimeError("an event task's next phase depends on its goal: "
                           "EventController chooses it")

    def demonstrations(self, demos):
        out = {ph.name: [] for ph in self.phases}
        for d in demos:
            if d.state_names is not None and list(d.state_names) != self.space.names:
                raise DemonstrationError("state_names", f"must be {self.space.names} for "
                                                        "an event task's pieces")
            for a, b, kind in self.model.pieces(d.states):
                ph = self.phases[kind]
                out[ph.name].append(dataclasses.replace(
                    d, t=d.t[a:b + 1] - d.t[a], states=self.cut(ph.name, d.states[a:b + 1]),
                    controls=d.controls[a:b + 1], state_names=None))
        return out


def _jumps(states, cols, values):
    """``[(t, effect)]``: each step t of states (N, D) after which the discrete columns
    ``cols`` differ, and the change, each column's modulo its ``values``."""
    V = np.rint(np.asarray(states, np.float64)[:, cols]).astype(np.int64)
    return [(int(t), tuple(int(x) for x in (V[t + 1] - V[t]) % values))
            for t in np.flatnonzero((V[1:] != V[:-1]).any(1))]


def _centre(X, periodic):
    """The median of each column of ``X`` (N, D), an angle's (``periodic`` (D,)) its
    circular mean."""
    c = np.median(X, 0)
    if periodic.any():
        c[periodic] = np.angle(np.exp(1j * X[:, periodic]).mean(0))
    return c
