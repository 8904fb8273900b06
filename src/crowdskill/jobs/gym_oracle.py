"""The upper bound of a crowd whose task defines a segment oracle
(``docs/gym-protocol.md``, the InvertedPendulum partial crowd's rule 3): BC and k-NN on
the segments the oracle marks right, alone. It says what the data hold; it is not a
method (no learner has the oracle)."""
from __future__ import annotations

import numpy as np

from .. import progress
from ..cells import segment_bounds
from ..demonstrations import Demonstration
from ..evaluation import evaluate
from .gym_methods import DEFAULTS, make_methods


def right_segments(desc, demos, segment_points):
    """Each demonstration cut to the points of the segments ``desc.segment_oracle``
    marks right (demonstrations with none are left out)."""
    out = []
    for d in demos:
        if len(d) < 2:
            continue
        b = segment_bounds(len(d), segment_points)
        keep = np.asarray(desc.segment_oracle(d, segment_points), bool)
        idx = np.concatenate([np.arange(b[k], b[k + 1]) for k in np.flatnonzero(keep)]
                             ) if keep.any() else np.zeros(0, int)
        if len(idx):
            out.append(Demonstration(d.t[idx], d.states[idx], d.controls[idx], d.mentor,
                                     d.task, d.source, d.outcome))
    return out


def upper_bound(desc, demos, starts, seed, env=None):
    """BC and k-NN (default parameters) on the right segments only (the segment oracle:
    what the data hold; not a method). ``{"bc_right_segments": summary, ...}``."""
    sel = right_segments(desc, demos, DEFAULTS["crowdskill"]["segment_points"])
    kept = sum(len(d) for d in sel)
    total = sum(len(d) for d in demos)
    if not sel:
        return {"points_kept": 0, "points": total}
    pols = make_methods(desc, sel, DEFAULTS, seed, which=("bc", "knn"))[0]
    with progress.bar(total=2 * len(starts), desc="upper bound", unit="ep") as bar:
        res = evaluate(desc.task, {f"{k}_right_segments": v for k, v in pols.items()}, starts,
                       seed=seed, bar=bar, env=env)
    out = {k: v.to_dict() for k, v in res.items()}
    out.update(points_kept=kept, points=total,
               successes=max(v.successes for v in res.values()), starts=len(starts))
    return out
