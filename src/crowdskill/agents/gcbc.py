"""Goal-conditioned behaviour cloning (GCBC) as OGBench's reference trains it.

The reference (OGBench's ``impls/agents/gcbc.py``): an MLP of three 512-wide GELU layers
from (observation, goal) to the action's mean, a Gaussian of constant unit standard
deviation (so its negative log-likelihood is half the squared error plus a constant),
Adam at 3e-4, batches of 1,024 transitions drawn uniformly, each with a goal drawn
uniformly from the later states of its own episode, 1M steps, the mean action clipped to
the control range at evaluation.

Here the same network, loss, optimiser, batch and goal sampling, with two changes that a
2-core machine asks for, both reported by :attr:`GCBC.training_`: training ends at a
plateau of the loss on held-out episodes (``patience`` checks ``eval_every`` steps apart
without a ``min_gain`` relative improvement on the last check that made one) or at
``max_steps``, whichever comes first, keeping the weights of the lowest validation loss; and the inputs are standardised by the training
data's mean and spread (the reference feeds raw observations), which changes nothing the
network could not learn but lets one learning rate serve every dataset's units.
"""
from __future__ import annotations

import copy
import time

import numpy as np

from ..baselines import Features, GoalConditionedBC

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


def hindsight_goals(rows, ends, rng):
    """For each row of ``rows`` (indices into episodes stacked end to end; ``ends[r]``:
    the last row of row r's episode), a goal row drawn uniformly from the later rows of
    the same episode (the last row's goal is itself)."""
    rows = np.asarray(rows)
    later = ends[rows] - rows
    return np.minimum(rows + 1 + (rng.random(len(rows)) * later).astype(np.int64), ends[rows])


def episode_ends(lengths):
    """``ends`` for :func:`hindsight_goals`: each row's episode's last row."""
    lengths = np.asarray(lengths, np.int64)
    return np.repeat(np.cumsum(lengths) - 1, lengths)


def mlp(n_in, hidden, n_out):
    """OGBench's actor body: GELU layers, Xavier-uniform weights, zero biases."""
    import torch
    layers, k = [], n_in
    for h in hidden:
        layers += [torch.nn.Linear(k, h), torch.nn.GELU()]
        k = h
    layers.append(torch.nn.Linear(k, n_out))
    for m in layers:
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.xavier_uniform_(m.weight)
            torch.nn.init.zeros_(m.bias)
    return torch.nn.Sequential(*layers)


class GCBC(GoalConditionedBC):
    """GCBC on PyTorch at OGBench's scale (:data:`CONFIG`), over ``space``'s encoded state
    (:class:`~crowdskill.baselines.Features`) and the goal in ``goal_dims`` (None: every
    state dimension), the policy protocol of :class:`~crowdskill.baselines.GoalConditionedBC`
    (``set_goal``, ``reset``, ``__call__(state, t) -> control (C,)``).

    ``fit(demos, bar=None)`` trains; ``bar`` (a :func:`crowdskill.progress.bar`) is
    advanced by steps. Afterwards ``training_`` says what training was given and where
    it stopped: ``steps``, ``stopped`` ("plateau" or "max_steps"), ``best_step``,
    ``seconds``, ``history`` ([step, mean training loss since the last check,
    validation loss] per check) and the episodes and transitions it learned from.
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

    def fit(self, demos, bar=None):
        import torch
        demos = [d for d in demos if len(d) >= 2]
        if len(demos) < 2:
            raise ValueError("GCBC needs at least two episodes of two or more steps "
                             "(one is held out for the validation loss)")
        unknown = sorted(set(self.goal_dims or ()) - set(self.space.names))
        if unknown:
            raise ValueError(f"goal_dims {unknown} are not state dimensions of this space "
                             f"({', '.join(self.space.names)})")
        torch.manual_seed(self.seed)
        rng = np.random.default_rng(self.seed)
        self.features_ = Features(self.space)
        val = np.zeros(len(demos), bool)
        val[rng.choice(len(demos), max(1, int(round(self.val_fraction * len(demos)))),
                       replace=False)] = True
        S = np.vstack([d.states for d in demos])
        U = torch.as_tensor(np.vstack([d.controls for d in demos]), dtype=torch.float32)
        lengths = [len(d) for d in demos]
        ends = episode_ends(lengths)
        in_val = np.repeat(val, lengths)
        F, G = self.features_(S), self._goal_features(S)
        train_rows = np.flatnonzero(~in_val)
        self.mean_ = np.concatenate([F[train_rows].mean(0), G[train_rows].mean(0)])
        self.std_ = np.concatenate([F[train_rows].std(0), G[train_rows].std(0)]) + 1e-6
        X = torch.as_tensor((np.hstack([F, G]) - self.mean_) / self.std_, dtype=torch.float32)
        nf = F.shape[1]
        self._states = S[train_rows]   # set_goal's region means: the training episodes

        def pairs(rows):
            goals = hindsight_goals(rows, ends, rng)
            return torch.cat([X[rows, :nf], X[goals, nf:]], 1), U[rows]

        val_rows = np.flatnonzero(in_val)
        xv, uv = pairs(val_rows[rng.integers(len(val_rows), size=self.val_samples)])
        net = mlp(X.shape[1], self.hidden, U.shape[1])
        opt = torch.optim.Adam(net.parameters(), lr=self.lr)
        best = gained = np.inf
        best_step, best_state, since, history, running = 0, None, 0, [], []
        stopped, t0 = "max_steps", time.perf_counter()
        for step in range(1, self.max_steps + 1):
            xb, ub = pairs(train_rows[rng.integers(len(train_rows), size=self.batch_size)])
            loss = 0.5 * ((net(xb) - ub) ** 2).sum(1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            running.append(loss.item())
            if bar is not None:
                bar.update(1)
            if step % self.eval_every and step < self.max_steps:
                continue
            with torch.no_grad():
                v = float(0.5 * ((net(xv) - uv) ** 2).sum(1).mean())
            history.append([step, float(np.mean(running)), v])
            running = []
            if bar is not None:
                bar.set_postfix(val_loss=f"{v:.4f}")
            if v < best:
                best, best_step, best_state = v, step, copy.deepcopy(net.state_dict())
            if v < gained * (1.0 - self.min_gain):
                gained, since = v, 0
            else:
                since += 1
                if since >= self.patience:
                    stopped = "plateau"
                    break
        if best_state is None:
            raise RuntimeError(f"GCBC: the validation loss was {v} at every check")
        net.load_state_dict(best_state)
        net.eval()
        self.model_ = net
        self.training_ = {"steps": step, "stopped": stopped, "best_step": best_step,
                          "best_val_loss": best, "seconds": time.perf_counter() - t0,
                          "history": history, "episodes": int((~val).sum()),
                          "val_episodes": int(val.sum()), "transitions": int(len(train_rows))}
        return self

    def __call__(self, state, t=0.0):
        import torch
        x = np.hstack([self.features_(state).reshape(-1), np.reshape(self._g, -1)])
        x = (x - self.mean_) / self.std_
        with torch.inference_mode():
            u = self.model_(torch.as_tensor(x, dtype=torch.float32)[None])[0].numpy()
        return np.clip(u.astype(np.float64), self.controls.low, self.controls.high)
