"""Baselines trained on the same demonstrations: behaviour cloning (an MLP), k-nearest
neighbour action regression (VINN-style) and replay of the nearest demonstration."""
from __future__ import annotations

import numpy as np


def _features(space, states):
    return space.encode(np.atleast_2d(states))


class BehaviourCloning:
    """MLPRegressor (2 x 64, early stopping) from encoded states (and optionally goal
    states) to controls; the weight decay is picked on held-out demonstrations."""

    def __init__(self, space, controls, alphas=(1e-4, 1e-3, 1e-2), seed=0, goal_dims=0):
        self.space, self.controls, self.alphas, self.seed = space, controls, alphas, seed
        self.model = None

    def fit(self, demos, goals=None):
        from sklearn.neural_network import MLPRegressor
        from sklearn.preprocessing import StandardScaler
        if not demos:
            return self
        rng = np.random.default_rng(self.seed)
        idx = rng.permutation(len(demos))
        n_val = max(1, len(demos) // 5) if len(demos) >= 5 else 0
        val, tr = idx[:n_val], idx[n_val:]

        def xy(ids):
            X = [self._x(demos[i].states, None if goals is None else goals[i]) for i in ids]
            return np.vstack(X), np.vstack([demos[i].controls for i in ids])
        Xtr, Ytr = xy(tr)
        self.scaler = StandardScaler().fit(Xtr)
        best = None
        for a in self.alphas:
            m = MLPRegressor(hidden_layer_sizes=(64, 64), alpha=a, early_stopping=len(Xtr) >= 20,
                             max_iter=400, random_state=self.seed)
            m.fit(self.scaler.transform(Xtr), Ytr.ravel() if Ytr.shape[1] == 1 else Ytr)
            if n_val:
                Xv, Yv = xy(val)
                err = np.mean((m.predict(self.scaler.transform(Xv)).reshape(len(Xv), -1) - Yv) ** 2)
            else:
                err = 0.0
            if best is None or err < best[0]:
                best = (err, m)
        self.model = best[1]
        return self

    def _x(self, states, goal):
        f = _features(self.space, states)
        if goal is None:
            return f
        g = np.broadcast_to(self.space.encode(goal), (len(f), self.space.encoded_dim))
        return np.hstack([f, g])

    def __call__(self, state, t=0.0, goal=None):
        if self.model is None:
            return np.zeros(self.controls.dim)
        u = self.model.predict(self.scaler.transform(self._x(state, goal))).reshape(-1)
        return np.clip(u, self.controls.low, self.controls.high)


class KNNRegression:
    """k-nearest-neighbour action regression on standardised encoded states (VINN-style:
    distance-weighted mean of the neighbours' controls)."""

    def __init__(self, space, controls, k=5):
        self.space, self.controls, self.k = space, controls, k
        self.model = None

    def fit(self, demos):
        from sklearn.neighbors import KNeighborsRegressor
        from sklearn.preprocessing import StandardScaler
        X = np.vstack([_features(self.space, d.states) for d in demos])
        Y = np.vstack([d.controls for d in demos])
        self.scaler = StandardScaler().fit(X)
        self.model = KNeighborsRegressor(min(self.k, len(X)), weights="distance").fit(
            self.scaler.transform(X), Y)
        return self

    def __call__(self, state, t=0.0):
        u = self.model.predict(self.scaler.transform(_features(self.space, state))).reshape(-1)
        return np.clip(u, self.controls.low, self.controls.high)


class NearestReplay:
    """Open-loop replay of the controls of the demonstration whose start is nearest."""

    def __init__(self, space, controls, demos):
        self.space, self.controls, self.demos = space, controls, demos
        self.starts = np.array([space.encode(d.states[0]) for d in demos])
        self.current = None

    def reset(self, start):
        i = int(np.argmin(((self.starts - self.space.encode(start)) ** 2).sum(1)))
        self.current = self.demos[i]

    def __call__(self, state, t=0.0):
        d = self.current
        k = int(np.searchsorted(d.t - d.t[0], t, side="right")) - 1
        return d.controls[k] if k < len(d) else np.zeros(self.controls.dim)
