"""What the agents learn from: the episodes stacked end to end, a held-out share of them
for validation, and OGBench's goal relabelling (``GCDataset``) over the rows.

Goal relabelling, per sampled row: the row itself (``p_current``), a later row of the
same episode (``p_future``: uniform, or geometric with parameter ``1 - discount``, the
episode's last row where that runs past it), or any row of the data (the rest).
"""
from __future__ import annotations

import numpy as np


def episode_ends(lengths):
    """Each row's episode's last row, for episodes of ``lengths`` stacked end to end."""
    lengths = np.asarray(lengths, np.int64)
    return np.repeat(np.cumsum(lengths) - 1, lengths)


def future_goals(rows, ends, rng, discount=None):
    """For each of ``rows``, a later row of the same episode (``ends``:
    :func:`episode_ends`): uniform over the later rows, or ``discount`` given, a
    geometric offset (mean ``1 / (1 - discount)``) cut at the episode's last row. The
    last row's goal is itself."""
    rows = np.asarray(rows)
    if discount is None:
        later = ends[rows] - rows
        goals = rows + 1 + (rng.random(len(rows)) * later).astype(np.int64)
    else:
        goals = rows + rng.geometric(1.0 - discount, size=len(rows))
    return np.minimum(goals, ends[rows])


def relabel(rows, ends, rng, p_current=0.0, p_future=1.0, discount=None, pool=None):
    """Goal rows for ``rows`` by OGBench's mixture: the row itself with probability
    ``p_current``, a future row (:func:`future_goals`) with ``p_future``, else a row
    drawn uniformly from ``pool`` (default every row)."""
    rows = np.asarray(rows)
    goals = future_goals(rows, ends, rng, discount)
    u = rng.random(len(rows))
    rand = u >= p_current + p_future
    if rand.any():
        pool = np.arange(len(ends)) if pool is None else np.asarray(pool)
        goals[rand] = pool[rng.integers(len(pool), size=int(rand.sum()))]
    goals[u < p_current] = rows[u < p_current]
    return goals


class GoalData:
    """Demonstrations ``demos`` (and the held-out ``val_demos``) as flat float32
    tensors: ``X`` (N, F + G) the state features then the goal features of every row,
    standardised by the training rows' mean and spread (``mean``, ``std``: NumPy, for
    the policy's own inputs), ``U`` (N, C) the controls; ``ends`` each row's episode's
    last row; ``train_rows`` and ``val_rows``: the rows of the training and the held-out
    episodes (``val_demos``, as OGBench validates on a dataset's own validation file;
    None: a ``val_fraction`` of ``demos``, at least one); ``train_steps`` and
    ``val_steps``: those of them with a next row. ``features`` and ``goal_features`` map
    states (N, D) to their state and goal features."""

    def __init__(self, demos, features, goal_features, val_fraction, rng, val_demos=None):
        import torch
        demos = [d for d in demos if len(d) >= 2]
        held = [d for d in (val_demos or ()) if len(d) >= 2]
        if len(demos) + len(held) < 2 or (val_demos is not None and not held):
            raise ValueError("an agent needs at least two episodes of two or more steps "
                             "(one is held out for the validation loss)")
        if val_demos is None:
            val = np.zeros(len(demos), bool)
            val[rng.choice(len(demos), max(1, int(round(val_fraction * len(demos)))),
                           replace=False)] = True
        else:
            val = np.r_[np.zeros(len(demos), bool), np.ones(len(held), bool)]
            demos = demos + held
        lengths = [len(d) for d in demos]
        self.ends = episode_ends(lengths)
        in_val = np.repeat(val, lengths)
        self.train_rows, self.val_rows = np.flatnonzero(~in_val), np.flatnonzero(in_val)
        # rows with a next row in their episode: the transitions a value function learns
        self.train_steps = self.train_rows[self.ends[self.train_rows] != self.train_rows]
        self.val_steps = self.val_rows[self.ends[self.val_rows] != self.val_rows]
        self.states = np.vstack([d.states for d in demos])
        F, G = features(self.states), goal_features(self.states)
        both = np.hstack([F, G])
        self.mean = both[self.train_rows].mean(0)
        self.std = both[self.train_rows].std(0) + 1e-6
        self.n_features = F.shape[1]
        self.X = torch.as_tensor((both - self.mean) / self.std, dtype=torch.float32)
        self.U = torch.as_tensor(np.vstack([d.controls for d in demos]), dtype=torch.float32)
        self.episodes, self.val_episodes = int((~val).sum()), int(val.sum())

    def inputs(self, rows, goals):
        """(len(rows), F + G): the state features of ``rows`` beside the goal features of
        ``goals``."""
        import torch
        return torch.cat([self.X[rows, :self.n_features], self.X[goals, self.n_features:]], 1)

    @staticmethod
    def sample(rows, n, rng):
        """``n`` of ``rows``, drawn uniformly with replacement."""
        return rows[rng.integers(len(rows), size=n)]
