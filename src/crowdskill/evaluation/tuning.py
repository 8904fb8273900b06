"""Choosing a method's parameters on a tuning split: every candidate gets the same
validation episodes, and every method the same budget."""
from __future__ import annotations

from .episodes import evaluate
from .seeds import TuningSplit


def coarser(params):
    """How much a tie prefers a cell-based candidate: the smaller library (fewer Sobol
    centres), then the larger cell size (a factor of the data scale, or a multiple of
    the centres' spacing). Constant for parameters without cells, whose ties then go
    to the first listed."""
    return (-params.get("cells", 0),
            params.get("cell_size_factor", params.get("spacing", 0.0)))


def grid_search(task, candidates, build, split, sampler, log=print, name="method",
                prefer=None):
    """The candidate with the most successes over the split's validation episodes.

    ``candidates``: a list of parameter dicts; ``build(params, crowd_index) -> policy``
    (the method fitted on the split's ``crowd_index``-th crowd); ``sampler(rng) ->
    start``. Ties go to the tied candidate with the largest ``prefer(params)`` (for a
    cell-based method: the coarsest library, the most regularised model among equals),
    then to the one listed first, and are said: list the default first. Returns
    ``(best_params, scores, episodes_used)``, ``scores`` a list of
    ``{"params", "successes", "episodes"}``.
    """
    if not isinstance(split, TuningSplit):
        raise TypeError("grid_search needs a TuningSplit (which holds only tuning seeds)")
    if not candidates:
        raise ValueError("no candidates to choose from")
    env = task.make_env()
    scores = []
    for p in candidates:
        ok = n = 0
        for ci in range(len(split.crowd_seeds)):
            policy = build(p, ci)
            r = evaluate(task, {"v": policy}, split.starts(sampler, ci), seed=ci, env=env)["v"]
            ok += r.successes
            n += r.starts
        scores.append({"params": p, "successes": ok, "episodes": n})
    rank = prefer or (lambda p: 0)
    best = max(range(len(scores)),
               key=lambda i: (scores[i]["successes"], rank(scores[i]["params"]), -i))
    tied = [s["params"] for s in scores if s["successes"] == scores[best]["successes"]]
    used = sum(s["episodes"] for s in scores)
    how = "the first listed" if prefer is None else "the preferred (then the first listed)"
    log(f"{name}: " + "; ".join(f"{s['params']}: {s['successes']}/{s['episodes']}" for s in scores)
        + f" -> {scores[best]['params']}"
        + (f" (tie among {len(tied)}: {how})" if len(tied) > 1 else ""))
    return scores[best]["params"], scores, used
