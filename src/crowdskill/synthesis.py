"""Skill synthesis and the online re-synthesis controller (paper §2, §5).

``SkillController(library, goal)`` is called every control period with the measured
state. It locates the state's cell, routes from it to the goal through the archived
segments (Dijkstra), fits a local Gaussian process on the data points of the segments
along the next stretch of the route, and returns the control the GP infers for
(actual state, target state a few points ahead on the route). It re-synthesizes (locate
+ route + refit) every ``replan_period`` seconds, and at once when the state leaves the
route's cells, so the plan follows the system's actual response: this is what makes
open-loop-unstable skills work.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .gp import GPHyperparameters, LocalGP
from .goals import Region
from .routing import NoRoute


def _single_thread_blas():
    """Small dense algebra (a few hundred points) is fastest and steadiest on one
    thread; multi-threaded BLAS makes each factorisation several times slower here."""
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1, user_api="blas")
    except ImportError:  # pragma: no cover
        pass


@dataclass
class Decision:
    """Why the controller acted as it did at the last call."""
    cell: int = -1
    distance: float = 0.0          # to the cell's centre, in units of the cell size t
    off_library: bool = False      # farther than t from every cell
    route_cells: list = field(default_factory=list)
    route_cost: float = float("nan")
    mode: str = "idle"             # "route", "hold" (at the goal), "approach" (off the
    #                                library: toward the nearest cell), "fallback" (no route)
    reason: str | None = None      # why a fallback: "no route", "goal has no cell"
    variance: float = float("nan")  # GP predictive variance, as a fraction of the prior
    replanned: bool = False
    target: np.ndarray | None = None


class SkillController:
    """A closed-loop controller synthesized from a knowledge library.

    Parameters
    ----------
    library : KnowledgeLibrary
    goal : state (D,) or Region
    via : optional list of key states, visited in order
    replan_period : float
        Seconds between re-syntheses (0: every call). ``None``: plan once, never again
        (the open-loop baseline: follows the first route's stitched controls).
    lookahead : int
        How many data points ahead on the route the GP's target state lies.
    horizon : int
        Route edges ahead whose archived segments train the local GP.
    max_points : int
        Most data points in the local GP.
    history : bool
        Also give the GP the last step (x - x_prev): where the state omits velocities
        (the bottle's tool), the control that makes a given change depends on them.
    global_prior : bool
        Fit a linear inverse-dynamics model on all archived data as the GP's prior mean
        (the route's few segments then only correct it).
    relative : sequence of state names
        Dimensions whose value the skill does not depend on (the bottle's tool-frame yaw:
        the puzzle is symmetric about the bottle's axis). They are left out of the GP's
        state input, and the target there is the state's own value plus the archived
        change: mentors' absolute values differ there, and steering toward another
        mentor's value would spin the tool.
    min_step : float
        Targets come only from archived points that move at least this far (normalised
        state, over ``lookahead`` points): the nearest point is often in a mentor's
        pause, and steering toward its future asks for no motion, so a tool at rest
        stays at rest. 0: any point.
    stall_seconds : float, optional
        When the route's cost to the goal has not fallen for this long, the route's first
        arc is made ten times dearer for the rest of the episode and the route is planned
        anew: an archived motion the robot cannot reproduce (a mentor's lucky plunge) is
        otherwise chosen again at every period. None: off.
    hyper : GPHyperparameters, optional
        Fitted on a sample of the library when not given (cached on the controller).
    fallback : {"approach", "nearest", "zero"}
        Control when the state is farther than ``fallback_distance`` cell sizes from
        every cell (mode "approach"), or no route to the goal exists at all (mode
        "fallback"): steer toward the nearest cell with a GP on its segments, the
        control of the nearest archived data point, or zero. Off-library states closer
        than that are still controlled along the route of the nearest cell (the GP's
        variance says how far it extrapolates); the decision flags them either way.
        Where this cell has no route, the route of the nearest cell that has one is
        joined (its dual-graph neighbours first, then any cell).
    """

    def __init__(self, library, goal, via=(), replan_period=0.0, lookahead=3, horizon=4,
                 max_points=250, hyper=None, fallback="approach", fallback_distance=2.0,
                 history=False, global_prior=False, relative=(), min_step=0.0,
                 stall_seconds=None, seed=0):
        if fallback not in ("approach", "nearest", "zero"):
            raise ValueError("fallback must be 'approach', 'nearest' or 'zero'")
        _single_thread_blas()
        self.lib = library
        self.goal = goal
        self.via = list(via)
        self.replan_period = replan_period
        self.lookahead = int(lookahead)
        self.horizon = int(horizon)
        self.max_points = int(max_points)
        self.fallback = fallback
        self.fallback_distance = float(fallback_distance)
        self.hold_candidates = 8
        self.stall_seconds = stall_seconds
        self.min_step = float(min_step)
        self.seed = seed
        self._target_cells = library.target_cells(goal)
        self.targets = set(self._target_cells.tolist())
        self.no_route = None
        self._fallback_reason = None
        if not len(self._target_cells):
            self.no_route = self._no_goal_message(library, goal)
            warnings.warn(self.no_route, stacklevel=2)
        self.history = bool(history)
        self.rel = self.relative_mask(library.space, relative)
        self.hyper = hyper or self.fit_hyperparameters(library, lookahead, seed=seed,
                                                       history=self.history, rel=self.rel)
        self.prior = (self.fit_prior(library, lookahead, self.history, seed, rel=self.rel)
                      if global_prior else None)
        self.gp = LocalGP(self.hyper, prior=self.prior)
        self.replans = 0
        self.resynth_seconds = []
        self._ctg, self._reachable = None, {}   # per controller: the library is fixed
        self._pair_rows = {}                     # segment -> its GP training rows
        self.reset()

    @staticmethod
    def _no_goal_message(lib, goal):
        """Why no cell accepts the goal, with how far the nearest archived state is."""
        msg = "no demonstration reaches the goal region"
        pts = [s.states for s in (lib.segment(i) for i in lib.segment_ids())]
        if pts and isinstance(goal, Region):
            d = goal.distance(np.vstack(pts))
            msg += (f"; nearest archived state is {d.min():.3g} away (normalised units; "
                    f"{d.min() / lib.cell_size:.1f} cell sizes)")
        return msg

    # -- training pairs ------------------------------------------------------------------
    @staticmethod
    def relative_mask(space, names):
        """Encoded columns of the ``relative`` state dimensions (non-periodic ones)."""
        mask = np.zeros(space.encoded_dim, bool)
        lin = [n for n, p in zip(space.names, space.periodic) if not p]
        for n in names:
            if n not in lin:
                raise ValueError(f"relative dimension {n!r} is not a non-periodic state name")
            mask[lin.index(n)] = True
        return mask

    @staticmethod
    def pairs(lib, segments, lookahead, history=False, rel=None):
        """GP inputs [x, target - x] (normalised; with ``history`` also the last step
        x - x_prev; the ``rel`` columns of x zeroed) and outputs u from segments'
        points; the target of point i is point i + lookahead of the same segment."""
        X, U = [], []
        E = lib.space.encoded_dim
        for s in segments:
            z = lib.space.encode(s.states)
            n = len(z)
            j = np.minimum(np.arange(n) + lookahead, n - 1)
            keep = np.arange(n - 1) if n > 1 else np.arange(n)
            parts = [z[keep], z[j[keep]] - z[keep]]
            if rel is not None and rel.any():
                parts[0] = parts[0].copy()
                parts[0][:, rel] = 0.0
            if history:
                dz = np.diff(z, axis=0, prepend=z[:1])
                if n > 1:
                    dz[0] = z[1] - z[0]
                parts.append(dz[keep])
            X.append(np.hstack(parts))
            U.append(s.controls[keep])
        if not X:
            return (np.zeros((0, (3 if history else 2) * E)), np.zeros((0, lib.controls.dim)))
        return np.vstack(X), np.vstack(U)

    def _training_pairs(self, segments):
        """:meth:`pairs` of ``segments``; each segment's rows are computed once per
        controller (re-synthesis refits on mostly the same segments every period)."""
        rows = []
        for s in segments:
            key = (s.id, s.demo_id, s.start)
            if key not in self._pair_rows:
                self._pair_rows[key] = self.pairs(self.lib, [s], self.lookahead, self.history,
                                                  self.rel)
            rows.append(self._pair_rows[key])
        if not rows:
            return self.pairs(self.lib, [], self.lookahead, self.history, self.rel)
        return np.vstack([r[0] for r in rows]), np.vstack([r[1] for r in rows])

    @classmethod
    def fit_prior(cls, lib, lookahead, history, seed=0, n_max=20_000, rel=None):
        """A linear map (state, change[, last step]) -> control fitted on all archived
        data: the intent-free part of the inverse dynamics, the GP's prior mean."""
        from .gp import LinearModel
        X, U = cls.pairs(lib, [lib.segment(i) for i in lib.segment_ids()], lookahead, history, rel)
        if len(X) > n_max:
            keep = np.random.default_rng(seed).choice(len(X), n_max, replace=False)
            X, U = X[keep], U[keep]
        return LinearModel().fit(X, U)

    @classmethod
    def fit_hyperparameters(cls, lib, lookahead=3, n_sample=400, seed=0, history=False,
                            rel=None):
        ids = lib.segment_ids()
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(ids), min(len(ids), 300), replace=False)
        X, U = cls.pairs(lib, [lib.segment(ids[i]) for i in pick], lookahead, history, rel)
        return GPHyperparameters.fit(X, U, n_sample=n_sample, seed=seed)

    # -- control -----------------------------------------------------------------------
    def reset(self, start=None):
        """Start an episode (from ``start``, which this controller does not need); the
        same start then gives the same episode."""
        self.rng = np.random.default_rng(self.seed)
        self.route = None
        self.t_plan = -np.inf
        self.cell = -1
        self.decision = Decision()
        self._open_loop = None
        self._approach_cell = None
        self._z_prev = None
        self._penalty = {}       # arc (a, b) -> cost factor, for this episode
        self._weights = None
        self._best_cost, self._t_best = np.inf, None
        self._replan_now = False
        self._defer = False

    def __call__(self, state, t):
        x = np.asarray(state, np.float64)
        d = Decision()
        cell, dist = self.lib.locate(x, self.cell)
        d.cell, d.distance, d.off_library = int(cell), float(dist), bool(dist > 1.0)
        z = self.lib.space.encode(x)
        if self.replan_period is None and self._open_loop is not None:
            return self._play_open_loop(t, d)
        periodic = (self.replan_period is not None and not self._defer
                    and t - self.t_plan >= self.replan_period - 1e-9)
        self._defer = False
        due = self.route is None or self._replan_now or periodic
        left = self.route is not None and cell not in self._route_cells
        if due or left:
            self._resynthesize(cell, t, z)
            d.replanned = True
        if self.stall_seconds is not None and self._mode == "route":
            self._check_stall(t)
        d.mode = self._mode
        d.route_cells = list(self.route.cells) if self.route is not None else []
        d.route_cost = self.route.cost if self.route is not None else float("nan")
        if self._mode == "fallback" or d.distance > self.fallback_distance:
            u = self._fallback(x)
            if self._mode == "fallback":
                d.reason = self._fallback_reason
            else:
                d.mode = "approach"
        else:
            target = z + np.clip(self._target(z) - z, -self._dz_max, self._dz_max)
            d.target = target
            u, var = self.gp.predict(self._input(z, target))
            d.variance = float(var)
        self.cell = int(cell)
        self._z_prev = z
        self.decision = d
        if self.replan_period is None and self._mode == "route":
            self._open_loop = (t, self.route)
        return np.clip(u, self.lib.controls.low, self.lib.controls.high)

    def defer(self):
        """Skip the periodic re-synthesis at the next call (it still re-plans when the
        state leaves the route, stalls or has no route): an ensemble of controllers
        re-synthesizes its members in turn."""
        self._defer = True

    def _check_stall(self, t):
        cost = self.route.cost
        if cost < self._best_cost - 1e-9:
            self._best_cost, self._t_best = cost, t
        elif t - self._t_best > self.stall_seconds and len(self.route.cells) > 1:
            arc = (self.route.cells[0], self.route.cells[1])
            self._penalty[arc] = self._penalty.get(arc, 1.0) * 10.0
            self._weights = None
            self._best_cost, self._t_best = np.inf, t
            self._replan_now = True

    def _route_weights(self):
        """The routing graph's arc costs with this episode's stall penalties."""
        if not self._penalty:
            return None
        g = self.lib.graph()
        if self._weights is None or self._weights[0] is not g:
            w = g.weights.copy()
            for (a, b), f in self._penalty.items():
                w[g.arc(a, b)] *= f
            self._weights = (g, w)
        return self._weights[1]

    def _route_from(self, cell):
        return self.lib.route_from_cell(cell, self.goal, self.via, targets=self._target_cells,
                                        weights=self._route_weights())

    def _input(self, z, target):
        zs = np.where(self.rel, 0.0, z)
        parts = [zs, target - z]
        if self.history:
            parts.append(z - (self._z_prev if self._z_prev is not None else z))
        return np.concatenate(parts)

    def _resynthesize(self, cell, t, z=None):
        t0 = time.perf_counter()
        self._replan_now = False
        self.replans += 1
        self.t_plan = t
        route_segs, hold = [], None
        self.route, self._route_cells = None, set()
        start = cell
        if cell not in self.targets:
            try:
                self.route = self._route_from(cell)
            except NoRoute as e:
                self.no_route = str(e)
                # recover: join the route of a nearby cell from which the goal is reachable
                start = self._reachable_neighbour(cell)
                if start is not None and start not in self.targets:
                    self.route = self._route_from(start)
        if self.route is not None:
            self._mode = "route"
            self._route_cells = set(self.route.cells) | {cell}
            for sid in self.route.segments[:self.horizon]:
                s = self.lib.segment(sid)
                route_segs.extend(self.lib.segment(k) for k in self.lib.edge_segments(s.src, s.dst))
            # the dwelling in this cell (its self-loops) of the mentors who took the way
            # out comes first: without it the plan runs ahead of what they did here
            if self.route.segments:
                first = self.lib.segment(self.route.segments[0])
                who = {self.lib.segment(k).demo_id for k in self.lib.edge_segments(first.src, first.dst)}
                route_segs = [self.lib.segment(k) for k in self.lib.edge_segments(cell, cell)
                              if self.lib.segment(k).demo_id in who] + route_segs
        elif start is not None:
            hold = self._hold_segments(start)
            self._mode = "hold" if hold else "fallback"
            self._fallback_reason = "no data at the goal"
        else:
            self._mode = "fallback"
            self._fallback_reason = ("goal has no cell" if not len(self._target_cells)
                                     else "no route")
        if self._mode != "fallback":
            # the GP learns from the segments the route chose (or that keep the goal),
            # not from all data near the state: on the pendulum's partial crowd, all
            # nearby data gave 0-5/20 successes against 18/20 (the mentors' controls
            # given (state, change) differ with what they meant to do)
            segs = route_segs or hold
            X, U = self._training_pairs(segs)
            if len(X) > self.max_points:
                zc = self.lib.index.centres[cell] if z is None else z
                zc = np.where(self.rel, 0.0, zc)
                keep = np.argsort(((X[:, :len(zc)] - zc) ** 2).sum(1))[:self.max_points]
                X, U = X[keep], U[keep]
            self.gp.fit(X, U)
            E = self.lib.space.encoded_dim
            # ask only for changes the local data show: a target across a jump between
            # stitched segments would otherwise demand forces nobody applied
            self._dz_max = np.abs(X[:, E:2 * E]).max(0) + 1e-12
            # the points a target may come from (see min_step), chosen once per fit
            moving = np.sqrt((X[:, E:2 * E] ** 2).sum(1)) >= self.min_step
            self._route_ref = X[moving] if moving.any() else X
            if self._mode == "hold":
                self._hold_ref = self._in_goal(X[:, :2 * E])  # [z, dz]: the GP's own data
        self.resynth_seconds.append(time.perf_counter() - t0)

    def cost_to_go(self):
        """Route cost from every cell to the goal (inf where unreachable), by Dijkstra on
        the reversed routing graph from the goal's cells; computed once."""
        if self._ctg is None:
            from scipy.sparse import csr_matrix
            from scipy.sparse.csgraph import dijkstra
            g = self.lib.graph()
            n = g.n
            A = csr_matrix((g.weights + 1e-12, (g.dst, g.src)), shape=(n, n))
            if len(self._target_cells):
                d = dijkstra(A, directed=True, indices=self._target_cells, min_only=True)
            else:
                d = np.full(n, np.inf)
            self._ctg = d
        return self._ctg

    def _reachable_neighbour(self, cell):
        """The cell nearest to ``cell`` among its dual-graph neighbours (two hops) from
        which the goal is reachable, or None; fixed per controller, like the cost-to-go."""
        if cell not in self._reachable:
            self._reachable[cell] = self._nearest_reachable(cell)
        return self._reachable[cell]

    def _nearest_reachable(self, cell):
        ctg = self.cost_to_go()
        nb = self.lib.index.neighbours
        first = nb(cell)
        cands = set(first.tolist())
        for c in first:
            cands.update(nb(c).tolist())
        cands.discard(cell)
        cands = [c for c in cands if np.isfinite(ctg[c])]
        C = self.lib.index.centres
        if not cands:  # none near: the nearest cell anywhere from which the goal is reachable
            cands = [c for c in np.flatnonzero(np.isfinite(ctg)).tolist() if c != cell]
        if not cands:
            return None
        d = ((C[cands] - C[cell]) ** 2).sum(1)
        return int(cands[int(np.argmin(d))])

    def _hold_segments(self, cell):
        """At the goal: the segments from this cell and its dual-graph neighbours that
        end in the goal region (the mentors' motions that keep the goal; the GP keeps
        the points nearest to the state)."""
        near = [cell] + self.lib.index.neighbours(cell).tolist()
        out = []
        for c in near:
            out.extend(self.lib.segment(s) for s in self.lib.segments_from(c))
        if isinstance(self.goal, Region):
            ends = self.goal.contains(np.array([s.states[-1] for s in out])) if out else []
            stay = [s for s, e in zip(out, ends) if e and s.src in self.targets]
        else:
            stay = [s for s in out if s.dst in self.targets and s.src in self.targets]
        return stay or out

    def _in_goal(self, X):
        """Training points (inputs [z, dz]) to hold on: those whose future state lies in
        the goal region, i.e. the mentors' motions that end in the goal (all of them
        when none does or the goal is a state)."""
        if not isinstance(self.goal, Region):
            return X
        E = X.shape[1] // 2
        inside = self.goal.contains(self._decode(X[:, :E] + X[:, E:]))
        return X[inside] if inside.any() else X

    def _goal_centre(self, z):
        """The goal state nearest in spirit to z: for a region, the box centre in the
        dimensions it bounds and z's own values elsewhere (normalised)."""
        if not isinstance(self.goal, Region):
            return self.lib.space.encode(self.goal)
        x = self._decode(z[None])[0]
        for k, (lo, hi) in self.goal.bounds.items():
            x[self.lib.space.names.index(k)] = 0.5 * (lo + hi)
        return self.lib.space.encode(x)

    def _decode(self, Z):
        sp = self.lib.space
        D = sp.dim
        lin, per = np.flatnonzero(~sp.periodic), np.flatnonzero(sp.periodic)
        S = np.empty((len(Z), D))
        S[:, lin] = sp.low[lin] + Z[:, :len(lin)] * sp.span[lin]
        if len(per):
            c = Z[:, len(lin):len(lin) + len(per)]
            s_ = Z[:, len(lin) + len(per):]
            S[:, per] = sp.low[per] + (np.arctan2(s_, c) % (2 * np.pi)) / (2 * np.pi) * sp.span[per]
        return S

    def _target(self, z):
        """Where to go next: along the route, the future (``lookahead`` points on, in its
        own segment) of the nearest archived point of the route's segments that moves
        (``min_step``); when
        holding, of the demonstrated motions from the nearest states the one that ends
        closest to the goal's centre."""
        E = len(z)
        zq = np.where(self.rel, 0.0, z)      # how the GP's data hold the state
        own = np.where(self.rel, z, 0.0)     # the relative dimensions' own values
        if self.route is None:  # holding
            H = self._hold_ref
            near = np.argsort(((H[:, :E] - zq) ** 2).sum(1))[:self.hold_candidates]
            F = H[near, :E] + H[near, E:] + own
            c = self._goal_centre(z)
            return F[int(np.argmin(((F - c) ** 2).sum(1)))]
        H = self._route_ref
        i = int(np.argmin(((H[:, :E] - zq) ** 2).sum(1)))
        return H[i, :E] + H[i, E:2 * E] + own

    def _fallback(self, x):
        if self.fallback == "zero":
            return np.zeros(self.lib.controls.dim)
        cell, _ = self.lib.locate(x, self.cell)
        if self.fallback == "approach":
            if getattr(self, "_approach_cell", None) != cell:
                near = [cell] + self.lib.index.neighbours(cell).tolist()
                segs = [self.lib.segment(s) for c in near for s in self.lib.segments_from(c)]
                if segs:
                    X, U = self._training_pairs(segs)
                    if len(X) > self.max_points:
                        keep = self.rng.choice(len(X), self.max_points, replace=False)
                        X, U = X[keep], U[keep]
                    self._approach_gp = LocalGP(self.hyper, prior=self.prior).fit(X, U)
                else:
                    self._approach_gp = None
                self._approach_cell = cell
            if self._approach_gp is not None:
                z = self.lib.space.encode(x)
                target = np.where(self.rel, z, self.lib.index.centres[cell])
                return self._approach_gp.predict(self._input(z, target), False)
        best, bd = None, np.inf
        z = self.lib.space.encode(x)
        for sid in self.lib.segments_from(cell):
            s = self.lib.segment(sid)
            dd = ((self.lib.space.encode(s.states) - z) ** 2).sum(1)
            i = int(np.argmin(dd))
            if dd[i] < bd:
                bd, best = dd[i], s.controls[i]
        return best if best is not None else np.zeros(self.lib.controls.dim)

    def _play_open_loop(self, t, d):
        t0, route = self._open_loop
        k = int(np.searchsorted(route.t, t - t0, side="right")) - 1
        d.mode = "open-loop"
        self.decision = d
        if k >= len(route.t) - 1:
            return np.zeros(self.lib.controls.dim)
        return route.controls[max(k, 0)]

    def stats(self):
        r = np.array(self.resynth_seconds) * 1e3
        return {"replans": self.replans,
                "resynth_p50_ms": float(np.median(r)) if len(r) else None,
                "resynth_p99_ms": float(np.percentile(r, 99)) if len(r) else None}
