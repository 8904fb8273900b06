"""Goal-conditioned behaviour cloning (GCBC) as OGBench's reference trains it.

The reference (OGBench's ``impls/agents/gcbc.py``): an MLP of three 512-wide GELU layers
from (observation, goal) to the action's mean, a Gaussian of constant unit standard
deviation (so its negative log-likelihood is half the squared error plus a constant),
Adam at 3e-4, batches of 1,024 transitions drawn uniformly, each with a goal drawn
uniformly from the later states of its own episode, 1M steps, the mean action clipped to
the control range at evaluation.

Here the same network (its output layer started small, as the reference's), loss,
optimiser, batch and goal sampling, with two changes, both reported by
:attr:`GCBC.training_`. Training ends at a plateau of the loss on held-out episodes
(``patience`` checks ``eval_every`` steps apart without a ``min_gain`` relative
improvement on the last check that made one) or at ``max_steps``, whichever comes first,
keeping the weights of the lowest validation loss: a 2-core machine cannot give every
dataset 1M steps. And the inputs are standardised by the training data's mean and spread
(the reference feeds raw observations), which changes nothing the network could not
learn but lets one learning rate serve every dataset's units.
"""
from __future__ import annotations

import numpy as np

from ..baselines import Features
from .data import GoalData, relabel
from .policy import TorchGoalPolicy
from .training import ACTOR_OUT_SCALE, mlp, train

# OGBench's GCBC configuration, and the plateau rule that replaces its fixed 1M steps
CONFIG = {
    "hidden": (512, 512, 512),   # actor_hidden_dims
    "lr": 3e-4,
    "batch_size": 1024,
    "max_steps": 1_000_000,      # the reference's training length
    "eval_every": 2_000,         # steps between two validation losses
    "patience": 5,               # checks without a min_gain improvement: a plateau
    "min_gain": 0.01,            # relative
    "val_fraction": 0.05,        # of the episodes, held out for the validation loss
    "val_samples": 16_384,       # (state, goal) pairs drawn once from them
}


class GCBC(TorchGoalPolicy):
    """GCBC on PyTorch at OGBench's scale (:data:`CONFIG`), over ``space``'s encoded state
    (:class:`~crowdskill.baselines.Features`) and the goal in ``goal_dims`` (None: every
    state dimension), the policy protocol of :class:`~crowdskill.baselines.GoalConditionedBC`
    (``set_goal``, ``reset``, ``__call__(state, t) -> control (C,)``).

    ``fit(demos, val_demos=None, bar=None)`` trains on ``demos``, validating on
    ``val_demos`` (None: a ``val_fraction`` of ``demos`` held out); ``bar`` (a
    :func:`crowdskill.progress.bar`) is advanced by steps. Afterwards ``training_`` says
    what training was given and where it stopped: ``steps``, ``stopped`` ("plateau" or
    "max_steps"), ``best_step``, ``seconds``, ``history`` ([step, mean training loss
    since the last check, validation loss] per check) and the episodes and transitions
    it learned from.
    """

    def __init__(self, space, controls, goal_dims=None, hidden=CONFIG["hidden"],
                 lr=CONFIG["lr"], batch_size=CONFIG["batch_size"],
                 max_steps=CONFIG["max_steps"], eval_every=CONFIG["eval_every"],
                 patience=CONFIG["patience"], min_gain=CONFIG["min_gain"],
                 val_fraction=CONFIG["val_fraction"], val_samples=CONFIG["val_samples"],
                 seed=0):
        super().__init__(space, controls, hidden=hidden, goal_dims=goal_dims, seed=seed)
        self.lr, self.batch_size, self.max_steps = float(lr), int(batch_size), int(max_steps)
        self.eval_every, self.patience = int(eval_every), int(patience)
        self.min_gain, self.val_fraction = float(min_gain), float(val_fraction)
        self.val_samples = int(val_samples)
        for name in ("batch_size", "max_steps", "eval_every", "patience", "val_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")

    def fit(self, demos, val_demos=None, bar=None):
        import torch
        self.check_goal_dims()
        torch.manual_seed(self.seed)
        rng = np.random.default_rng(self.seed)
        self.features_ = Features(self.space)
        data = GoalData(demos, self.features_, self._goal_features, self.val_fraction, rng,
                        val_demos)
        self.mean_, self.std_ = data.mean, data.std

        def batch(rows):   # OGBench's GCBC goals: a later state, uniformly
            return data.inputs(rows, relabel(rows, data.ends, rng)), data.U[rows]

        xv, uv = batch(data.sample(data.val_rows, self.val_samples, rng))
        net = mlp(data.X.shape[1], self.hidden, data.U.shape[1], out_scale=ACTOR_OUT_SCALE)
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)

        def step():
            xb, ub = batch(data.sample(data.train_rows, self.batch_size, rng))
            loss = 0.5 * ((net(xb) - ub) ** 2).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            return loss.item()

        def validate():
            with torch.no_grad():
                return float(0.5 * ((net(xv) - uv) ** 2).sum(1).mean())

        record, kept = train(step, validate, net.state_dict, self.max_steps, self.eval_every,
                             self.patience, self.min_gain, bar)
        net.load_state_dict(kept)
        net.eval()
        self.model_ = net
        self.training_ = {**record, "episodes": data.episodes,
                          "val_episodes": data.val_episodes,
                          "transitions": int(len(data.train_rows))}
        return self
