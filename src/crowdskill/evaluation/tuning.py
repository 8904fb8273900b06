"""Choosing a method's parameters on a tuning split: every candidate gets the same
validation episodes, and every method the same budget."""
from __future__ import annotations

import math

from .. import progress
from .episodes import evaluate
from .seeds import TuningSplit

Z95 = 1.959964  # the two-sided 95 % normal quantile


def wilson(k, n, z=Z95):
    """The 95 % Wilson score interval ``(low, high)`` of a success rate k / n."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    c = p + z * z / (2 * n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return ((c - h) / (1 + z * z / n), (c + h) / (1 + z * z / n))


def apart(k1, n1, k2, n2, z=Z95):
    """Whether success counts k1 / n1 and k2 / n2 differ at 95 % (a pooled two-proportion
    z-test): what a tuning split must show before it prefers one candidate to another."""
    p = (k1 + k2) / (n1 + n2)
    se = math.sqrt(p * (1 - p) * (1 / n1 + 1 / n2)) if 0 < p < 1 else 0.0
    return se > 0 and abs(k1 / n1 - k2 / n2) / se > z


_WORK = {}  # what forked workers of grid_search read: (build, task, split, sampler)


def _unit(args):
    """One candidate on one tuning crowd, in a forked worker: its successes."""
    i, ci = args
    task, candidates, build, split, sampler = _WORK["job"]
    r = evaluate(task, {"v": build(candidates[i], ci)}, split.starts(sampler, ci), seed=ci)
    return r["v"].successes


def coarser(params):
    """How much a tie prefers a cell-based candidate: the smaller library (fewer Sobol
    centres), then the larger cell size (a factor of the data scale, or a multiple of
    the centres' spacing). Constant for parameters without cells, whose ties then go
    to the first listed."""
    return (-params.get("cells", 0),
            params.get("cell_size_factor", params.get("spacing", 0.0)))


def grid_search(task, candidates, build, split, sampler, log=print, name="method",
                prefer=None, tell_apart=False, jobs=1):
    """The candidate with the most successes over the split's validation episodes.

    ``candidates``: a list of parameter dicts; ``build(params, crowd_index) -> policy``
    (the method fitted on the split's ``crowd_index``-th crowd); ``sampler(rng) ->
    start``. Ties go to the tied candidate with the largest ``prefer(params)`` (for a
    cell-based method: the coarsest library, the most regularised model among equals),
    then to the one listed first, and are said: list the default first. With
    ``tell_apart``, a candidate replaces the first listed (the default) only where the
    95 % interval tells them apart (:func:`apart`); else the default stays (the
    simpler choice). ``jobs`` > 1: the (candidate, crowd) units run in that many forked
    processes (the same episodes). Returns ``(best_params, scores, episodes_used)``,
    ``scores`` a list of ``{"params", "successes", "episodes", "ci95"}``.
    """
    if not isinstance(split, TuningSplit):
        raise TypeError("grid_search needs a TuningSplit (which holds only tuning seeds)")
    if not candidates:
        raise ValueError("no candidates to choose from")
    units = [(i, ci) for i in range(len(candidates)) for ci in range(len(split.crowd_seeds))]
    if jobs > 1:
        import multiprocessing as mp
        _WORK["job"] = (task, candidates, build, split, sampler)
        try:  # fork: the workers inherit ``build`` (a closure) and its caches
            with mp.get_context("fork").Pool(jobs) as pool, progress.bar(
                    total=len(units), desc=f"tuning {name}", unit="crowd") as bar:
                got = []
                for g in pool.imap(_unit, units, chunksize=1):
                    got.append(g)
                    bar.set_postfix(solved=f"{sum(got)}")
                    bar.update(1)
        finally:
            _WORK.pop("job", None)
    else:
        env = task.make_env()
        with progress.bar(total=len(units), desc=f"tuning {name}", unit="crowd") as bar:
            got = []
            for i, ci in units:
                got.append(evaluate(task, {"v": build(candidates[i], ci)},
                                    split.starts(sampler, ci), seed=ci, env=env)["v"].successes)
                bar.update(1)
    scores = []
    for i, p in enumerate(candidates):
        ok = sum(g for (j, _), g in zip(units, got) if j == i)
        n = split.n_starts * len(split.crowd_seeds)
        scores.append({"params": p, "successes": ok, "episodes": n,
                       "ci95": [round(v, 4) for v in wilson(ok, n)]})
    rank = prefer or (lambda p: 0)
    best = max(range(len(scores)),
               key=lambda i: (scores[i]["successes"], rank(scores[i]["params"]), -i))
    kept = ""
    if tell_apart and best != 0 and not apart(scores[best]["successes"], scores[best]["episodes"],
                                              scores[0]["successes"], scores[0]["episodes"]):
        kept = (f" (the best, {scores[best]['params']}, is not told apart from the first "
                "listed at 95 %: the first stays)")
        best = 0
    tied = [s["params"] for s in scores if s["successes"] == scores[best]["successes"]]
    used = sum(s["episodes"] for s in scores)
    how = "the first listed" if prefer is None else "the preferred (then the first listed)"
    log(f"{name}: " + "; ".join(f"{s['params']}: {s['successes']}/{s['episodes']} "
                                f"[{s['ci95'][0]:.2f}, {s['ci95'][1]:.2f}]" for s in scores)
        + f" -> {scores[best]['params']}"
        + (f" (tie among {len(tied)}: {how})" if len(tied) > 1 and not kept else "") + kept)
    return scores[best]["params"], scores, used
