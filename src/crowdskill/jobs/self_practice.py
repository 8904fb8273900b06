"""The robot's own practice as demonstrations (paper §5: the library also learns from
the robot's attempts)."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration
from ..evaluation import evaluate


def as_demonstration(episode, task, name):
    """An episode of the robot's (:class:`crowdskill.evaluation.Episode`) as a
    demonstration of its own (``mentor="robot"``, ``source="self-practice"``): states
    wrapped and clipped into the task's space, the outcome the episode's."""
    sp = task.space
    X = np.clip(sp.wrap(episode.states), sp.low, sp.high)
    dt = episode.seconds / max(episode.steps, 1)
    return Demonstration(np.arange(len(X)) * dt, X, episode.controls, mentor="robot",
                         task=name, source="self-practice",
                         outcome="success" if episode.success else "failure")


def practice_round(task, lib, ctrl, starts, name, seed=0, bar=None, env=None):
    """One round of the robot's practice: ``ctrl`` (planning on ``lib`` as it was when
    the round began) runs from every start, through :func:`~crowdskill.evaluation.evaluate`
    (so on Ray workers when a runner is in use, the same episodes), then every attempt
    joins ``lib`` in the starts' order (its failures logged, not routed). Returns the
    episodes and the attempts' :class:`~crowdskill.library.knowledge.AddResult`. The library does not change under the round's episodes: an attempt added
    in mid-round used to change the ones after it, which no parallel run could repeat."""
    _, kept = evaluate(task, {"practice": ctrl}, starts, seed=seed, bar=bar, env=env, keep=True)
    episodes = kept["practice"]
    added = lib.add_many([as_demonstration(e, task, name) for e in episodes])
    return episodes, added
