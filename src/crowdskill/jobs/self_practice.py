"""The robot's own practice as demonstrations (paper §5: the library also learns from
the robot's attempts)."""
from __future__ import annotations

import numpy as np

from ..demonstrations import Demonstration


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
