"""The networks the agents are made of and the one training loop they share."""
from __future__ import annotations

import copy
import time

import numpy as np

# OGBench's actors start near the zero action: their output layer's initial weights are
# a tenth of the others' scale (variance scaling 1e-2)
ACTOR_OUT_SCALE = 0.1


def mlp(n_in, hidden, n_out, layer_norm=False, out_scale=1.0):
    """OGBench's MLP: GELU hidden layers (each followed by a LayerNorm with
    ``layer_norm``, as its value networks have), Xavier-uniform weights (the output
    layer's times ``out_scale``), zero biases."""
    import torch
    layers, k = [], n_in
    for h in hidden:
        layers += [torch.nn.Linear(k, h), torch.nn.GELU()]
        if layer_norm:
            layers.append(torch.nn.LayerNorm(h))
        k = h
    layers.append(torch.nn.Linear(k, n_out))
    for m in layers:
        if isinstance(m, torch.nn.Linear):
            torch.nn.init.xavier_uniform_(m.weight)
            torch.nn.init.zeros_(m.bias)
    with torch.no_grad():
        layers[-1].weight.mul_(out_scale)
    return torch.nn.Sequential(*layers)


def train(step, validate, weights, max_steps, eval_every, patience=None, min_gain=0.0,
          bar=None):
    """Run ``step()`` (one optimisation step; returns its loss) up to ``max_steps`` times,
    ``validate()`` (the held-out loss) every ``eval_every`` steps and at the end.
    ``patience`` (None: never): stop after that many checks without a ``min_gain``
    relative improvement on the last check that made one. ``weights()``: a state to keep
    (a ``state_dict``), taken at the lowest validation loss (None: nothing kept, and no
    ``best_step``). Returns ``(record, kept)``: ``steps``, ``stopped`` ("plateau" or
    "max_steps"), ``best_step``, ``best_val_loss``, ``seconds``, ``history`` ([step,
    mean training loss since the last check, validation loss] per check), and the kept
    weights. A validation loss that is not finite stops training with an error."""
    best = gained = np.inf
    best_step, kept, since, history, running = 0, None, 0, [], []
    stopped, t0, k = "max_steps", time.perf_counter(), 0
    for k in range(1, max_steps + 1):
        running.append(step())
        if bar is not None:
            bar.update(1)
        if k % eval_every and k < max_steps:
            continue
        v = validate()
        if not np.isfinite(v):
            raise RuntimeError(f"the validation loss is {v} at step {k}")
        history.append([k, float(np.mean(running)), v])
        running = []
        if bar is not None:
            bar.set_postfix(val_loss=f"{v:.4f}")
        if v < best:
            best, best_step = v, k
            kept = None if weights is None else copy.deepcopy(weights())
        if v < gained * (1.0 - min_gain):
            gained, since = v, 0
        else:
            since += 1
            if patience is not None and since >= patience:
                stopped = "plateau"
                break
    out = {"steps": k, "stopped": stopped, "best_val_loss": best,
           "seconds": time.perf_counter() - t0, "history": history}
    if weights is not None:
        out["best_step"] = best_step
    return out, kept
