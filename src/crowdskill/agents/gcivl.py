"""Goal-conditioned implicit V-learning (GCIVL), OGBench's simplest value-based agent, as
its reference trains it (OGBench's ``impls/agents/gcivl.py``).

A goal-conditioned value V(s, g) (two networks of three 512-wide GELU layers with layer
norm, and their slowly following targets, ``tau``) learns by expectile regression
(``expectile``) toward r + discount * V_target(s', g), the reward -1 until the goal's own
row is reached (0 there, the episode's value ending): OGBench's "IVL" loss, whose
weight comes from the targets' advantage and whose error from each network's own
target. The actor (as GCBC's) is fitted by advantage-weighted regression: each
transition's squared error weighted by exp(``alpha`` * (V(s', g) - V(s, g))), at most
100. Value goals: the state itself (``value_p_current``), a later one of the same
episode at a geometric offset (``value_p_future``), else any state; actor goals: a later
state, uniformly (``actor_p_future``), else any state. Adam at 3e-4 on both losses
summed, batches of 1,024, 1M steps; :func:`reference_config` gives the reference's
per-dataset settings. Training runs ``max_steps`` (the value loss on held-out episodes
is logged, not used to stop: an actor weighted by a moving value has no loss that
settles) and keeps the last weights, as the reference evaluates them.
"""
from __future__ import annotations

import copy

import numpy as np

from ..baselines import Features
from .data import GoalData, relabel
from .policy import TorchGoalPolicy
from .training import ACTOR_OUT_SCALE, mlp, train

CONFIG = {
    "hidden": (512, 512, 512),        # actor_hidden_dims
    "value_hidden": (512, 512, 512),  # value_hidden_dims, with layer norm
    "lr": 3e-4,
    "batch_size": 1024,
    "discount": 0.99,
    "tau": 0.005,
    "expectile": 0.9,
    "alpha": 10.0,
    "value_p_current": 0.2, "value_p_future": 0.5,   # the rest: a random state
    "actor_p_future": 1.0,                          # the rest: a random state
    "max_steps": 1_000_000,
    "eval_every": 2_000,
    "val_fraction": 0.05,
    "val_samples": 16_384,
}


def reference_config(dataset):
    """OGBench's settings for ``dataset`` beside :data:`CONFIG` (its
    ``hyperparameters.sh``): half the actor's goals random on a stitch dataset, a
    discount of 0.995 in the giant mazes."""
    out = {}
    if "stitch" in dataset:
        out["actor_p_future"] = 0.5
    if "giant" in dataset:
        out["discount"] = 0.995
    return out


def expectile_loss(weight_from, diff, expectile):
    """Mean of ``diff``**2 weighted ``expectile`` where ``weight_from`` >= 0, else
    ``1 - expectile``."""
    import torch
    w = torch.where(weight_from >= 0, expectile, 1.0 - expectile)
    return (w * diff ** 2).mean()


class GCIVL(TorchGoalPolicy):
    """GCIVL on PyTorch (:data:`CONFIG`; any of its keys a constructor argument), over
    ``space``'s encoded state and the goal in ``goal_dims``, with GCBC's policy protocol.
    ``fit(demos, val_demos=None, bar=None)`` trains (``val_demos``: as GCBC's);
    ``training_`` then says for how long (``steps``, ``seconds``, ``history`` of [step,
    training loss, held-out value loss]); the weights are the last step's."""

    def __init__(self, space, controls, goal_dims=None, seed=0, **config):
        unknown = sorted(set(config) - set(CONFIG))
        if unknown:
            raise ValueError(f"unknown GCIVL settings {unknown} (known: {', '.join(CONFIG)})")
        self.config = {**CONFIG, **config}
        super().__init__(space, controls, hidden=self.config["hidden"], goal_dims=goal_dims,
                         seed=seed)
        self.max_steps = int(self.config["max_steps"])
        for name in ("batch_size", "max_steps", "eval_every", "val_samples"):
            if int(self.config[name]) < 1:
                raise ValueError(f"{name} must be at least 1, got {self.config[name]}")
        for name in ("val_fraction", "expectile", "tau", "discount"):
            if not 0.0 < self.config[name] < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {self.config[name]}")
        for who, p in (("value", self.config["value_p_current"] + self.config["value_p_future"]),
                       ("actor", self.config["actor_p_future"])):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"the {who} goals' probabilities add up to {p}, not at most 1")

    def fit(self, demos, val_demos=None, bar=None):
        import torch
        c = self.config
        self.check_goal_dims()
        torch.manual_seed(self.seed)
        rng = np.random.default_rng(self.seed)
        self.features_ = Features(self.space)
        data = GoalData(demos, self.features_, self._goal_features, c["val_fraction"], rng,
                        val_demos)
        self.mean_, self.std_ = data.mean, data.std
        n_in, n_u = data.X.shape[1], data.U.shape[1]
        values = torch.nn.ModuleList(
            [mlp(n_in, c["value_hidden"], 1, layer_norm=True) for _ in range(2)])
        targets = copy.deepcopy(values).requires_grad_(False)
        actor = mlp(n_in, c["hidden"], n_u, out_scale=ACTOR_OUT_SCALE)
        opt = torch.optim.Adam([*values.parameters(), *actor.parameters()], lr=c["lr"])

        def value_batch(rows):
            goals = relabel(rows, data.ends, rng, c["value_p_current"], c["value_p_future"],
                            c["discount"], pool=data.train_rows)
            reached = torch.as_tensor(goals == rows, dtype=torch.float32)
            return data.inputs(rows, goals), data.inputs(rows + 1, goals), reached

        def value_loss(x, x_next, reached, nets):
            with torch.no_grad():
                nt = [t(x_next)[:, 0] for t in targets]
                keep = c["discount"] * (1.0 - reached)
                adv = (reached - 1.0) + keep * torch.minimum(*nt) - 0.5 * sum(
                    t(x)[:, 0] for t in targets)
            return sum(expectile_loss(adv, (reached - 1.0) + keep * n - v(x)[:, 0],
                                      c["expectile"]) for n, v in zip(nt, nets))

        def step():
            rows = data.sample(data.train_steps, c["batch_size"], rng)
            loss = value_loss(*value_batch(rows), values)
            goals = relabel(rows, data.ends, rng, 0.0, c["actor_p_future"],
                            pool=data.train_rows)
            xa, xa_next = data.inputs(rows, goals), data.inputs(rows + 1, goals)
            with torch.no_grad():
                adv = 0.5 * sum(v(xa_next)[:, 0] - v(xa)[:, 0] for v in values)
                w = torch.exp(c["alpha"] * adv).clamp(max=100.0)
            err = 0.5 * ((actor(xa) - data.U[rows]) ** 2).sum(1)
            loss = loss + (w * err).mean()
            opt.zero_grad()
            loss.backward()
            with torch.no_grad():   # toward the weights this step's losses used, as OGBench
                for t, v in zip(targets, values):
                    for pt, pv in zip(t.parameters(), v.parameters()):
                        pt.mul_(1.0 - c["tau"]).add_(c["tau"] * pv)
            opt.step()
            return loss.item()

        val = value_batch(data.sample(data.val_steps, c["val_samples"], rng))

        def validate():
            with torch.no_grad():
                return float(value_loss(*val, values))

        record, _ = train(step, validate, None, self.max_steps, c["eval_every"], bar=bar)
        actor.eval()
        self.model_, self.values_ = actor, values
        self.training_ = {**record, "episodes": data.episodes,
                          "val_episodes": data.val_episodes,
                          "transitions": int(len(data.train_rows))}
        return self

    def value(self, states, goal_states):
        """V(s, g) (N,) for states (N, D) and goal states (N, D) given in the state
        space: about minus the steps from s to g, as the data's episodes go."""
        import torch
        with torch.inference_mode():
            x = torch.as_tensor(self.inputs(states, goal_states), dtype=torch.float32)
            return (0.5 * sum(v(x)[:, 0] for v in self.values_)).numpy().astype(np.float64)
