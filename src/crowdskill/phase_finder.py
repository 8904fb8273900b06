"""A task's phases found in its demonstrations, with no knowledge of the task but the
dimensions its goal is on.

A manipulation task is skills that follow one another: reach the object, then carry
it. :class:`PhaseFinder` finds where one ends and the next begins, and what each one's
state is, from the episodes alone:

1. **The mode.** A dimension whose values fall in two well-separated groups (Otsu's
   split explains at least ``min_bimodality`` of its variance) and that changes group
   within at least ``min_switching`` of the episodes, the cleanest such (a gripper's
   contact flag; a gripper's opening is bimodal too, less cleanly). A change counts
   once the new value has held ``min_run`` steps, so a flicker is no phase.
2. **Which side is which.** The phase in which the goal's dimensions move (the object
   is carried) has the episode's goal; the other's goal is to enter it (the grasp).
3. **Each phase's state**: the mode, the goal's dimensions in the phase that moves
   them, in the other phase every dimension it *holds* (its spread there at most
   ``exit_spread`` of the data's: the object's height while the arm reaches), and
   every feature that tells the phase's exit, among each moving dimension
   and its residual against the dimensions that stay *still* inside the phase (in the
   run of the typical step: noisy data's short slips, in which a dropped object falls,
   do not outvote the long reaches in which it rests; a linear
   regression at the exit states: the effector less where the grasp puts it, given
   where the object lies) and, for an angle, its difference with each still angle
   times k in :data:`ANGLE_ORDERS` (an object that looks the same every quarter turn
   gives k = 4). A feature tells the exit when its spread at the exits is at most
   ``exit_spread`` (a fifth) of its spread over the phase (10-90 % ranges; an angle's
   about its circular mean), so where the phase ends is decided in it; a feature predicted by those
   chosen before (R^2 >= ``redundancy``) is left out. A residual is measured as
   asinh(r / s), with s its spread at the exits: fine where the exit is decided,
   coarse far from it.

The result is :class:`~crowdskill.phases.Phases` (``phases_``) and what was found and
why (``report_``, JSON-ready). A task with no mode gets one phase.
"""
from __future__ import annotations

import numpy as np

from .goals import Region
from .phases import Phase, Phases
from .space import StateSpace, spread, wrap_angle

ANGLE_ORDERS = (1, 2, 3, 4, 6)


def otsu(x):
    """Otsu's split of ``x`` (N,): ``(threshold, share of the variance it explains)``."""
    xs = np.sort(np.asarray(x, np.float64))
    n = len(xs)
    if n < 2 or xs[-1] - xs[0] <= 0:
        return float(xs[0]) if n else 0.0, 0.0
    c = np.cumsum(xs)
    k = np.arange(1, n)
    m0, m1 = c[:-1] / k, (c[-1] - c[:-1]) / (n - k)
    between = (k / n) * (1 - k / n) * (m0 - m1) ** 2
    i = int(np.argmax(between))
    return float((xs[i] + xs[i + 1]) / 2), float(between[i] / xs.var())


def debounced(high, min_run):
    """``high`` (N,) bool with every run shorter than ``min_run`` steps given to the run
    before it (the first run stands as it is)."""
    b = np.asarray(high, bool).copy()
    start = 0
    for i in range(1, len(b) + 1):
        if i == len(b) or b[i] != b[start]:
            if start > 0 and i - start < min_run:
                b[start:i] = b[start - 1]
            start = i
    return b


def runs(mode):
    """The runs of a mode sequence (N,) bool: ``[(start, stop, value)]``."""
    cut = np.flatnonzero(np.diff(mode.astype(np.int8))) + 1
    edges = np.r_[0, cut, len(mode)]
    return [(int(a), int(b), bool(mode[a])) for a, b in zip(edges[:-1], edges[1:])]


class Features:
    """A phase's state of task states: each term a dimension (``("dim", i)``), a
    residual ``asinh((x_i - a - C . b) / s)`` (``("residual", i, cols, a, b, s)``) or an
    angle ``k (x_i - x_j)`` wrapped (``("angle", i, j, k)``). Call it on (..., D)."""

    def __init__(self, terms):
        self.terms = [tuple(t) for t in terms]

    def __call__(self, states):
        X = np.asarray(states, np.float64)
        out = []
        for t in self.terms:
            if t[0] == "dim":
                out.append(X[..., t[1]])
            elif t[0] == "residual":
                _, i, cols, a, b, s = t
                out.append(np.arcsinh((X[..., i] - a - X[..., list(cols)] @ np.asarray(b)) / s))
            else:
                _, i, j, k = t
                out.append(wrap_angle(k * (X[..., i] - X[..., j])))
        return np.stack(out, axis=-1)


class ModeRule:
    """The phase of a state: ``high`` where dimension ``col`` is at least
    ``threshold``, else ``low`` (the rule :class:`~crowdskill.phases.Phases` calls)."""

    def __init__(self, col, threshold, low, high):
        self.col, self.threshold, self.low, self.high = int(col), float(threshold), low, high

    def __call__(self, state, previous=None):
        return self.high if state[self.col] >= self.threshold else self.low


class PhaseFinder:
    """``PhaseFinder(goal_dims, ...)``: parameters as in the module's docstring.
    ``fit(space, demos)`` reads demonstrations whose states (N, D) are in ``space``
    (a :class:`~crowdskill.space.StateSpace`, its angles periodic) and sets
    ``phases_`` and ``report_``."""

    def __init__(self, goal_dims, min_bimodality=0.98, min_switching=0.2, min_run=3,
                 exit_spread=0.2, redundancy=0.95, still=0.05, min_exits=10):
        self.goal_dims = tuple(goal_dims)
        if not self.goal_dims:
            raise ValueError("goal_dims: the dimensions the task's goal is on, at least one")
        for name, v in (("min_bimodality", min_bimodality), ("min_switching", min_switching),
                        ("exit_spread", exit_spread), ("redundancy", redundancy),
                        ("still", still)):
            if not 0.0 < v <= 1.0:
                raise ValueError(f"{name} must be in (0, 1], got {v}")
        if min_run < 1 or min_exits < 2:
            raise ValueError("min_run must be >= 1 and min_exits >= 2")
        self.min_bimodality, self.min_switching = float(min_bimodality), float(min_switching)
        self.min_run, self.exit_spread = int(min_run), float(exit_spread)
        self.redundancy, self.still, self.min_exits = float(redundancy), float(still), int(min_exits)

    def fit(self, space, demos):
        missing = [n for n in self.goal_dims if n not in space.names]
        if missing:
            raise ValueError(f"goal_dims {missing} are not dimensions of {space}")
        episodes = [np.asarray(d.states, np.float64) for d in demos if len(d) > 1]
        if not episodes:
            raise ValueError("no demonstration of two states or more to find phases in")
        X = np.concatenate(episodes)
        self.report_ = {"mode": None}
        mode = self._mode(space, episodes, X)
        if mode is None:
            self.phases_ = Phases.single(space)
            return self
        col, thr = mode
        labels = [debounced(e[:, col] >= thr, self.min_run) for e in episodes]
        switches = sum(len(runs(lab)) - 1 for lab in labels)
        if switches < 2 * self.min_exits:  # each side's exits are about half of them
            self.report_["mode_rejected"] = (f"{space.names[col]} switches {switches} times "
                                             f"in all: too few to tell each phase's exit "
                                             f"(at least {2 * self.min_exits})")
            self.phases_ = Phases.single(space)
            return self
        moving = self._phase_that_moves_the_goal(space, episodes, labels, col)
        data_spread = np.array([spread(X[:, c], bool(p)) if X[:, c].std() >= 1e-3 * s else 0.0
                                for c, (p, s) in enumerate(zip(space.periodic, space.span))])
        name = space.names[col]
        names = {False: f"{name}-low", True: f"{name}-high"}
        phases, report = [], {}
        for side in (not moving, moving):
            ph, rep = self._phase(space, episodes, labels, side, col, thr, names[side],
                                  goal_phase=side == moving, data_spread=data_spread)
            phases.append(ph)
            report[names[side]] = rep
        self.report_.update({"mode": name, "threshold": thr, "goal_phase": names[moving],
                             "phases": report})
        # a change holds min_run steps before the controller follows it, as in the data:
        # a flicker of contact does not hand the arm from one skill to the other and back
        self.phases_ = Phases(space, phases, ModeRule(col, thr, names[False], names[True]),
                              hold=self.min_run)
        return self

    # -- the mode --------------------------------------------------------------------

    def _mode(self, space, episodes, X):
        found = []
        for c in np.flatnonzero(~space.periodic):
            if X[:, c].std() < 1e-3 * space.span[c]:
                continue
            thr, eta = otsu(X[:, c])
            if eta < self.min_bimodality:
                continue
            switching = np.mean([len(runs(debounced(e[:, c] >= thr, self.min_run))) > 1
                                 for e in episodes])
            if switching >= self.min_switching:
                found.append((eta, int(c), thr, float(switching)))
        self.report_["mode_candidates"] = {space.names[c]: {"bimodality": eta, "switching": s}
                                           for eta, c, _, s in found}
        if not found:
            return None
        _, c, thr, _ = max(found)
        return c, thr

    def _phase_that_moves_the_goal(self, space, episodes, labels, mode):
        # the mode itself is no measure: its flickers lie inside the runs
        cols = [c for c in (space.names.index(n) for n in self.goal_dims) if c != mode] or [mode]
        motion = {False: [], True: []}
        for e, lab in zip(episodes, labels):
            for a, b, v in runs(lab):
                if b - a > 1:
                    d = np.diff(e[a:b, cols], axis=0)
                    per = space.periodic[cols]
                    d[:, per] = wrap_angle(d[:, per])
                    step = np.abs(d) / space.span[cols]
                    motion[v].append(step.sum(1))
        mean = {v: float(np.concatenate(m).mean()) if m else 0.0 for v, m in motion.items()}
        self.report_["goal_motion"] = {str(v): m for v, m in mean.items()}
        return mean[True] >= mean[False]

    # -- a phase's state -------------------------------------------------------------

    def _phase(self, space, episodes, labels, side, col, thr, name, goal_phase, data_spread):
        inside, exits, moved, lengths = [], [], [], []
        for e, lab in zip(episodes, labels):
            rr = runs(lab)
            for k, (a, b, v) in enumerate(rr):
                if v != side:
                    continue
                inside.append(e[a:b])
                moved.append(np.sqrt((_about_mean(e[a:b], space.periodic) ** 2).mean(0)))
                lengths.append(b - a)
                if k + 1 < len(rr) and rr[k + 1][1] - rr[k + 1][0] >= self.min_run:
                    exits.append(e[b - 1])
        V, E = np.concatenate(inside), np.asarray(exits)
        # still: in the run of the typical step it moves little beside how runs differ
        # (the median over runs weighted by their length: a cube that tumbles when let
        # go, or falls in a short run between a slip and the next grasp, is still in
        # the long runs)
        across = np.sqrt((_about_mean(V, space.periodic) ** 2).mean(0))
        still = (_weighted_median(np.asarray(moved), np.asarray(lengths, np.float64))
                 <= self.still * (across + 1e-12))
        terms = [("dim", col)]
        named = [space.names[col]]
        if goal_phase:
            for n in self.goal_dims:
                if n not in named:
                    terms.append(("dim", space.names.index(n)))
                    named.append(n)
        # held: what the phase that leads into the goal's keeps where the data elsewhere
        # do not (the object's height while the arm reaches). The goal phase takes none:
        # its state is the goal's (the gripper's opening held while carrying did not
        # help on the cube's tuning data)
        held = [] if goal_phase else [
            c for c in range(space.dim) if c != col and data_spread[c] > 0
            and spread(V[:, c], bool(space.periodic[c])) <= self.exit_spread * data_spread[c]]
        terms += [("dim", c) for c in held]
        named += [space.names[c] for c in held]
        chosen, scores = [], {}
        if len(E) >= self.min_exits:
            for c in range(space.dim):
                if c == col or still[c] or space.names[c] in named:
                    continue
                best = self._best_feature(space, c, V, E, still)
                scores[best[1]] = best[0]
                if best[0] <= self.exit_spread:
                    chosen.append(best)
        chosen.sort(key=lambda t: t[0])
        kept = self._without_redundant(chosen, V, space, Features(terms)(V))
        terms += [t for _, _, t in kept]
        named += [n for _, n, _ in kept]
        feats = Features(terms)
        Y = feats(V)
        pspace = self._space(space, terms, named, Y)
        # the other phase's goal: to be on the goal phase's side of the threshold
        toward = (thr, float(space.high[col])) if not side else (float(space.low[col]), thr)
        goal = None if goal_phase else Region(
            pspace, {named[0]: toward},
            name=f"{named[0]} {'>=' if not side else '<='} {thr:.3g}")
        report = {"exits": len(E), "features": named, "exit_spread": scores,
                  "held": [space.names[c] for c in held],
                  "still": [space.names[c] for c in np.flatnonzero(still)]}
        return Phase(name, pspace, goal=goal, features=feats), report

    def _best_feature(self, space, c, V, E, still):
        """``(spread ratio, name, term)`` of dimension ``c``'s best candidate feature
        (a residual's ratio measured before its asinh)."""
        n = space.names[c]
        periodic = bool(space.periodic[c])
        best = (_spread_ratio(V[:, c], E[:, c], periodic), n, ("dim", c))
        if periodic:
            for j in np.flatnonzero(still & space.periodic):
                for k in ANGLE_ORDERS:
                    t = ("angle", c, int(j), k)
                    f = Features([t])
                    ratio = _spread_ratio(f(V)[:, 0], f(E)[:, 0], True)
                    if ratio < best[0] - 1e-9:
                        best = (ratio, f"{n}-{space.names[j]} x{k}", t)
            return best
        cols = np.flatnonzero(still & ~space.periodic)
        if cols.size and len(E) >= 5 * (cols.size + 1):  # else it fits the exits' noise
            A = np.column_stack([np.ones(len(E)), E[:, cols]])
            coef, *_ = np.linalg.lstsq(A, E[:, c], rcond=None)

            def residual(S):
                return S[:, c] - coef[0] - S[:, cols] @ coef[1:]
            ratio = _spread_ratio(residual(V), residual(E), False)
            if ratio < best[0]:
                s = max(float(np.percentile(np.abs(residual(E)), 90)), 1e-3 * float(space.span[c]))
                best = (ratio, f"{n}-rel", ("residual", c, tuple(int(x) for x in cols),
                                            float(coef[0]), tuple(float(x) for x in coef[1:]), s))
        return best

    def _without_redundant(self, chosen, V, space, given):
        """``chosen`` less every feature that those before it and ``given`` (N, k)
        predict (an angle is kept: it is not regressed on lines)."""
        kept, F = [], [np.ones(len(V))] + list(given.T)
        for cov, name, t in chosen:
            y = Features([t])(V)[:, 0]
            if t[0] == "angle" or (t[0] == "dim" and space.periodic[t[1]]):
                kept.append((cov, name, t))
                continue
            A = np.column_stack(F)
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            r2 = 1.0 - np.var(y - A @ coef) / max(np.var(y), 1e-18)
            if r2 >= self.redundancy:
                continue
            kept.append((cov, name, t))
            F.append(y)
        return kept

    @staticmethod
    def _space(space, terms, names, Y):
        """The phase's space: a task dimension keeps its range; an angle is periodic on
        [-pi, pi); a residual spans the data's range, a tenth wider each side."""
        low, high, per = [], [], []
        for k, t in enumerate(terms):
            if t[0] == "dim":
                i = t[1]
                low.append(space.low[i]); high.append(space.high[i]); per.append(bool(space.periodic[i]))
            elif t[0] == "angle":
                low.append(-np.pi); high.append(np.pi); per.append(True)
            else:
                lo, hi = float(Y[:, k].min()), float(Y[:, k].max())
                pad = 0.1 * max(hi - lo, 1e-6)
                low.append(lo - pad); high.append(hi + pad); per.append(False)
        return StateSpace(names, low, high, periodic=per, tolerance=1.0)


def _about_mean(X, periodic):
    """``X`` (N, D) less its mean, an angle's (``periodic`` (D,)) less its circular mean
    and wrapped: a yaw near +-pi is not spread over the circle."""
    out = X - X.mean(0)
    if periodic.any():
        A = X[:, periodic]
        out[:, periodic] = wrap_angle(A - np.angle(np.exp(1j * A).mean(0)))
    return out


def _spread_ratio(values, exits, periodic):
    """The spread of ``exits`` over that of ``values`` (:func:`_spread`)."""
    return float(spread(exits, periodic) / max(spread(values, periodic), 1e-12))


def _weighted_median(X, w):
    """The median of each column of ``X`` (N, D), row i counted ``w[i]`` times."""
    order = np.argsort(X, axis=0)
    cw = np.cumsum(w[order], axis=0)
    k = (cw >= 0.5 * w.sum()).argmax(0)
    cols = np.arange(X.shape[1])
    return X[order[k, cols], cols]
