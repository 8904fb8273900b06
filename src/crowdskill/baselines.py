"""Baselines trained on the same demonstrations: behaviour cloning (an MLP), k-nearest
neighbour action regression (VINN-style), replay of the nearest demonstration,
crowdskill's own first route played open loop (:class:`OpenLoopRoute`), and for goals
that change per episode plain graph search on crowdskill's cells (:class:`GraphSearch`)
and goal-conditioned BC (:class:`GoalConditionedBC`).

Each sees the same features as crowdskill: the encoded state with the ``ignore``
dimensions left out (crowdskill's ``relative`` dimensions, e.g. the bottle's tool-frame
yaw). Their hyperparameters are constructor arguments, chosen by
:func:`crowdskill.evaluation.grid_search` on validation episodes like ours.
"""
from __future__ import annotations

import warnings
from contextlib import contextmanager

import numpy as np


@contextmanager
def _budget():
    """Training to ``max_iter`` epochs is the stated budget, not a fault: scikit-learn's
    warning that it stopped there is silenced."""
    from sklearn.exceptions import ConvergenceWarning
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        yield


class Features:
    """Encoded states without the ``ignore`` dimensions (names of non-periodic
    dimensions): ``__call__(states (N, D)) -> (N, F)``."""

    def __init__(self, space, ignore=()):
        self.space = space
        lin = [n for n, p in zip(space.names, space.periodic) if not p]
        for n in ignore:
            if n not in lin:
                raise ValueError(f"ignored dimension {n!r} is not a non-periodic state name")
        self.keep = np.array([i for i in range(space.encoded_dim)
                              if i >= len(lin) or lin[i] not in ignore], int)

    def __call__(self, states):
        return self.space.encode(np.atleast_2d(states))[:, self.keep]


class BehaviourCloning:
    """An MLP (scikit-learn's ``MLPRegressor``, early stopping) from features to controls.

    ``hidden``: layer widths; ``alpha``: L2 weight decay; ``max_iter``: epochs at most.
    """

    def __init__(self, space, controls, hidden=(64, 64), alpha=1e-3, max_iter=400,
                 ignore=(), seed=0):
        self.space, self.controls = space, controls
        self.hidden, self.alpha, self.max_iter = tuple(hidden), float(alpha), int(max_iter)
        self.ignore, self.seed = tuple(ignore), seed
        self.model_ = None

    def fit(self, demos):
        from sklearn.neural_network import MLPRegressor
        from sklearn.preprocessing import StandardScaler
        self.features_ = Features(self.space, self.ignore)
        if not demos:
            return self
        X = np.vstack([self.features_(d.states) for d in demos])
        Y = np.vstack([d.controls for d in demos])
        self.scaler_ = StandardScaler().fit(X)
        m = MLPRegressor(hidden_layer_sizes=self.hidden, alpha=self.alpha,
                         early_stopping=len(X) >= 20, max_iter=self.max_iter,
                         random_state=self.seed)
        with _budget():
            self.model_ = m.fit(self.scaler_.transform(X), Y.ravel() if Y.shape[1] == 1 else Y)
        return self

    def reset(self, start=None):
        pass

    def __call__(self, state, t=0.0):
        if self.model_ is None:
            return np.zeros(self.controls.dim)
        u = self.model_.predict(self.scaler_.transform(self.features_(state))).reshape(-1)
        return np.clip(u, self.controls.low, self.controls.high)


class KNNRegression:
    """k-nearest-neighbour action regression (VINN-style: distance-weighted mean of the
    neighbours' controls). ``scale``: "standard" (features standardised) or "none"
    (the space's own normalisation, the one crowdskill's cells use)."""

    def __init__(self, space, controls, k=5, scale="standard", ignore=()):
        if scale not in ("standard", "none"):
            raise ValueError("scale must be 'standard' or 'none'")
        self.space, self.controls, self.k, self.scale = space, controls, int(k), scale
        self.ignore = tuple(ignore)
        self.model_ = None

    def fit(self, demos):
        from sklearn.neighbors import KNeighborsRegressor
        from sklearn.preprocessing import StandardScaler
        self.features_ = Features(self.space, self.ignore)
        X = np.vstack([self.features_(d.states) for d in demos])
        Y = np.vstack([d.controls for d in demos])
        self.scaler_ = StandardScaler(with_mean=False, with_std=self.scale == "standard").fit(X)
        self.model_ = KNeighborsRegressor(min(self.k, len(X)), weights="distance").fit(
            self.scaler_.transform(X), Y)
        return self

    def reset(self, start=None):
        pass

    def __call__(self, state, t=0.0):
        u = self.model_.predict(self.scaler_.transform(self.features_(state))).reshape(-1)
        return np.clip(u, self.controls.low, self.controls.high)


class NearestReplay:
    """Open-loop replay of the controls of the demonstration whose start is nearest."""

    def __init__(self, space, controls, demos, ignore=()):
        self.space, self.controls, self.demos = space, controls, demos
        self.features_ = Features(space, ignore)
        self.starts_ = np.vstack([self.features_(d.states[0]) for d in demos])
        self.current = None

    def reset(self, start):
        i = int(np.argmin(((self.starts_ - self.features_(start)) ** 2).sum(1)))
        self.current = self.demos[i]

    def __call__(self, state, t=0.0):
        d = self.current
        k = int(np.searchsorted(d.t - d.t[0], t, side="right")) - 1
        return d.controls[k] if k < len(d) else np.zeros(self.controls.dim)


class OpenLoopRoute:
    """crowdskill without re-synthesis: ``controller`` (a
    :class:`~crowdskill.synthesis.SkillController` whose periodic re-planning never
    comes, ``replan_period=inf``) acts until it has a route; from then on the route's
    stitched controls are played by time, whatever the state does (mode "open-loop")."""

    def __init__(self, controller):
        self.controller = controller

    def reset(self, start=None):
        self.controller.reset(start)
        self.decision = self.controller.decision
        self._plan = None

    def __call__(self, state, t=0.0):
        ctrl = self.controller
        if self._plan is None:
            u = ctrl(state, t)
            self.decision = ctrl.decision
            if ctrl.route is not None:
                self._plan = (t, ctrl.route)
            return u
        from .synthesis import Decision
        cell, dist = ctrl.lib.locate(np.asarray(state, np.float64), ctrl.cell)
        self.decision = Decision(cell=int(cell), distance=float(dist),
                                 off_library=bool(dist > 1.0), mode="open-loop")
        t0, route = self._plan
        k = int(np.searchsorted(route.t, t - t0, side="right")) - 1
        if k >= len(route.t) - 1:
            return np.zeros(ctrl.lib.controls.dim)
        return route.controls[max(k, 0)]


def goal_state(space, goal):
    """A goal as one state: a state itself, or a Region's box centre in the dimensions it
    bounds (the middle of the range in the others)."""
    from .goals import Region
    if not isinstance(goal, Region):
        return np.asarray(goal, np.float64)
    x = 0.5 * (space.low + space.high)
    for k, (lo, hi) in goal.bounds.items():
        x[space.names.index(k)] = 0.5 * (lo + hi)
    return x


class GraphSearch:
    """Plain graph search on crowdskill's cells, no GP: Dijkstra from the state's cell to
    the goal's cells, then

    - ``steer="velocity"``, for a velocity-commanded system (its controls are its
      state's rates: as many controls as state dimensions): the control ``gain * (next
      cell's centre - state)`` (clipped; in a goal cell, toward the goal's centre);
    - ``steer="replay"``, for any system: the archived control of the route's point
      nearest the state (among its first ``horizon`` segments; in a goal cell, of the
      goal cell's own segments), which is the route played closed loop by nearest
      neighbour instead of by the GP.
    """

    NOT_APPLICABLE = ("graph search steers the state directly: it needs as many controls "
                      "as state dimensions")

    def __init__(self, library, gain=5.0, steer="velocity", horizon=4):
        if steer not in ("velocity", "replay"):
            raise ValueError(f"steer must be 'velocity' or 'replay', not {steer!r}")
        if steer == "velocity" and not self.applies(library.space, library.controls):
            raise ValueError(self.NOT_APPLICABLE)
        self.lib, self.gain, self.steer, self.horizon = library, float(gain), steer, int(horizon)

    @staticmethod
    def applies(space, controls):
        """Whether velocity steering can run on a task with this state space and controls."""
        return controls.dim == space.dim

    def set_goal(self, goal):
        self.goal = goal
        self.targets_ = self.lib.target_cells(goal)
        self._in_goal = set(self.targets_.tolist())
        self._aim_goal = goal_state(self.lib.space, goal)
        self._route = {}

    def reset(self, start=None):
        from .synthesis import Decision
        self.decision = Decision()

    def _route_of(self, cell):
        """The route's cells and segments from ``cell`` (None: no route), cached."""
        from .routing import NoRoute
        if cell not in self._route:
            try:
                r = self.lib.route_from_cell(cell, self.goal, targets=self.targets_)
                self._route[cell] = (r.cells, r.segments)
            except NoRoute:
                self._route[cell] = None
        return self._route[cell]

    def _replay(self, x, segment_ids):
        """The archived control at the point of ``segment_ids`` nearest ``x``."""
        lib = self.lib
        segs = [lib.segment(s) for s in segment_ids]
        if not segs:
            return np.zeros(lib.controls.dim)
        Z = lib.space.encode(np.vstack([s.states for s in segs]))
        U = np.vstack([s.controls for s in segs])
        return U[int(np.argmin(((Z - lib.space.encode(x)) ** 2).sum(1)))]

    def __call__(self, state, t=0.0):
        from .synthesis import Decision
        x = np.asarray(state, np.float64)
        cell, dist = self.lib.locate(x)
        d = Decision(cell=int(cell), distance=float(dist), off_library=bool(dist > 1.0))
        if cell in self._in_goal:
            d.mode = "hold"
            if self.steer == "replay":
                u = self._replay(x, self.lib.segments_from(cell))
            else:
                u = self.gain * self.lib.space.difference(self._aim_goal, x)
        else:
            r = self._route_of(cell)
            if r is None:
                d.mode, d.reason = "fallback", "no route"
                self.decision = d
                return np.zeros(self.lib.controls.dim)
            d.mode = "route"
            if self.steer == "replay":
                u = self._replay(x, r[1][:self.horizon])
            else:
                u = self.gain * self.lib.space.difference(self.lib.cell_states[r[0][1]], x)
        self.decision = d
        return np.clip(u, self.lib.controls.low, self.lib.controls.high)


class GoalConditionedBC:
    """Goal-conditioned behaviour cloning (GCBC, the OGBench paper's first baseline): an
    MLP from (state features, goal features) to the control, trained with hindsight
    goals: each sampled point's goal is a later state of its own episode, uniformly
    drawn. ``samples``: training points drawn (with replacement) from all episodes.
    ``goal_dims``: the state dimensions (names) a goal is given in, the others left out
    of the goal's features (None: all; the cube's goal is its position, whatever the
    arm does)."""

    def __init__(self, space, controls, hidden=(256, 256), alpha=1e-4, max_iter=30,
                 samples=200_000, ignore=(), goal_dims=None, seed=0):
        self.space, self.controls = space, controls
        self.hidden, self.alpha, self.max_iter = tuple(hidden), float(alpha), int(max_iter)
        self.samples, self.ignore, self.seed = int(samples), tuple(ignore), seed
        self.goal_dims = None if goal_dims is None else tuple(goal_dims)

    def fit(self, demos):
        from sklearn.neural_network import MLPRegressor
        from sklearn.preprocessing import StandardScaler
        unknown = sorted(set(self.goal_dims or ()) - set(self.space.names))
        if unknown:
            raise ValueError(f"goal_dims {unknown} are not state dimensions of this space "
                             f"({', '.join(self.space.names)})")
        self.features_ = Features(self.space, self.ignore)
        rng = np.random.default_rng(self.seed)
        n = np.array([len(d) for d in demos])
        which = rng.choice(len(demos), self.samples, p=n / n.sum())
        i = (rng.random(self.samples) * (n[which] - 1)).astype(int)
        f = i + (rng.random(self.samples) * (n[which] - i)).astype(int)
        S = np.array([demos[w].states[k] for w, k in zip(which, i)])
        G = np.array([demos[w].states[k] for w, k in zip(which, f)])
        U = np.array([demos[w].controls[k] for w, k in zip(which, i)])
        X = np.hstack([self.features_(S), self._goal_features(G)])
        self.scaler_ = StandardScaler().fit(X)
        with _budget():
            self.model_ = MLPRegressor(hidden_layer_sizes=self.hidden, alpha=self.alpha,
                                       early_stopping=True, max_iter=self.max_iter,
                                       random_state=self.seed).fit(self.scaler_.transform(X), U)

        self._states = np.vstack([d.states for d in demos])
        return self

    def _goal_features(self, G):
        if self.goal_dims is None:
            return self.features_(G)
        return np.atleast_2d(G)[:, [self.space.names.index(n) for n in self.goal_dims]]

    def set_goal(self, goal):
        """A state goal as given; a region as the mean of the demonstrations' states
        inside it (what hindsight goals were: states the episodes reached), or its
        box centre where none lies inside."""
        from .goals import Region
        g = goal_state(self.space, goal)
        if isinstance(goal, Region):
            inside = self._states[goal.contains(self._states)]
            if len(inside):
                g = inside.mean(0)
        self._g = self._goal_features(g)

    def reset(self, start=None):
        pass

    def __call__(self, state, t=0.0):
        x = np.hstack([self.features_(state), self._g])
        u = self.model_.predict(self.scaler_.transform(x)).reshape(-1)
        return np.clip(u, self.controls.low, self.controls.high)
