"""Local Gaussian-process control model (paper §2, ref. [23]).

Maps (actual state, next target state) to the control, from the archived data points
of the segments around the current route. The kernel is squared-exponential with one
length scale per input (ARD) shared by all control outputs; hyperparameters are fitted
once per library on a sample (maximum marginal likelihood) and then reused, so each
re-synthesis only refactors a small kernel matrix.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, lapack, solve_triangular
from scipy.optimize import minimize


def _sqdist(A, B, inv_ls):
    a = A * inv_ls
    b = B * inv_ls
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


class GPHyperparameters:
    """ARD length scales (n_inputs,), signal variance and noise variance (per output,
    relative to the output's variance)."""

    def __init__(self, length_scales, signal_var=1.0, noise_var=1e-2):
        self.length_scales = np.asarray(length_scales, np.float64)
        self.signal_var = float(signal_var)
        self.noise_var = float(noise_var)

    @classmethod
    def fit(cls, X, Y, n_sample=400, seed=0, restarts=2):
        """Maximise the marginal likelihood (summed over outputs, outputs standardised)
        on a random sample of (X (n, d), Y (n, c))."""
        X = np.asarray(X, np.float64)
        Y = np.asarray(Y, np.float64).reshape(len(X), -1)
        rng = np.random.default_rng(seed)
        if len(X) > n_sample:
            idx = rng.choice(len(X), n_sample, replace=False)
            X, Y = X[idx], Y[idx]
        Y = (Y - Y.mean(0)) / (Y.std(0) + 1e-12)
        n, d = X.shape
        spread = X.std(0) + 1e-6

        def nll(theta):
            ls = np.exp(theta[:d])
            sf2, sn2 = np.exp(theta[d]), np.exp(theta[d + 1]) + 1e-8
            D2 = _sqdist(X, X, 1.0 / ls)
            Kf = sf2 * np.exp(-0.5 * D2)
            K = Kf + sn2 * np.eye(n)
            try:
                L = np.linalg.cholesky(K)
            except np.linalg.LinAlgError:
                return 1e10, np.zeros_like(theta)
            A = cho_solve((L, True), Y)
            c = Y.shape[1]
            val = 0.5 * np.sum(Y * A) + c * np.log(np.diag(L)).sum()
            Kinv = cho_solve((L, True), np.eye(n))
            W = c * Kinv - A @ A.T           # d nll / d K = 0.5 W
            g = np.empty_like(theta)
            for k in range(d):
                diff2 = (X[:, k:k + 1] - X[:, k:k + 1].T) ** 2 / ls[k] ** 2
                g[k] = 0.5 * np.sum(W * Kf * diff2)
            g[d] = 0.5 * np.sum(W * Kf)
            g[d + 1] = 0.5 * np.trace(W) * (sn2 - 1e-8)
            return val, g

        best = None
        for r in range(restarts):
            th0 = np.concatenate([np.log(spread * (1.0 if r == 0 else rng.uniform(0.3, 3.0, d))),
                                  [0.0, np.log(0.05 if r == 0 else 0.2)]])
            res = minimize(nll, th0, jac=True, method="L-BFGS-B",
                           bounds=[(-7, 5)] * d + [(-5, 5), (-12, 1)])
            if best is None or res.fun < best.fun:
                best = res
        th = best.x
        return cls(np.exp(th[:d]), np.exp(th[d]), np.exp(th[d + 1]) + 1e-8)

    def to_dict(self):
        return {"length_scales": self.length_scales.tolist(), "signal_var": self.signal_var,
                "noise_var": self.noise_var}


def _inverse_sd(X):
    """1 / the columns' standard deviations, 0 for constant columns."""
    sd = X.std(0)
    return np.where(sd > 1e-9, 1.0 / np.maximum(sd, 1e-12), 0.0)


class LocalGP:
    """GP regression with fixed hyperparameters on a small local training set.

    ``fit(X (n, d), Y (n, c))`` factors the kernel matrix (O(n^3), n <= a few hundred);
    ``predict(x (d,))`` returns the mean control (c,) and the predictive variance, as a
    fraction of the prior variance (0: at the data, 1: far from it).

    The prior mean is a ridge-regularised linear fit of the local data (``ridge``; None
    for a constant mean): away from the data a controller then extrapolates like the
    linear law the data show instead of reverting to the mentors' average.
    """

    def __init__(self, hyper: GPHyperparameters, ridge=1e-2):
        self.h = hyper
        self.inv_ls = 1.0 / hyper.length_scales
        self.ridge = ridge
        self.X = None

    def _linear(self, X):
        return np.hstack([np.ones((len(X), 1)), (X - self.xm) * self.x_inv_sd])

    def fit(self, X, Y):
        X = np.asarray(X, np.float64)
        Y = np.asarray(Y, np.float64).reshape(len(X), -1)
        if len(X) == 0:
            raise ValueError("LocalGP.fit needs at least one point")
        self.mu = Y.mean(0)
        self.sd = Y.std(0) + 1e-9
        Yn = (Y - self.mu) / self.sd
        self.xm = X.mean(0)
        # the linear part in standardised inputs: the kernel's length scales say how far
        # similarity reaches, not how strongly a input moves the control
        self.x_inv_sd = _inverse_sd(X)
        if self.ridge is not None and len(X) > X.shape[1] + 1:
            A = self._linear(X)
            R = self.ridge * len(X) * np.eye(A.shape[1])
            R[0, 0] = 0.0
            self.beta = np.linalg.solve(A.T @ A + R, A.T @ Yn)
            Yn = Yn - A @ self.beta
        else:
            self.beta = np.zeros((X.shape[1] + 1, Y.shape[1]))
        K = self.h.signal_var * np.exp(-0.5 * _sqdist(X, X, self.inv_ls))
        K[np.diag_indices_from(K)] += self.h.noise_var
        L, info = lapack.dpotrf(K, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError("kernel matrix is not positive definite")
        self.L = L
        self.alpha = lapack.dpotrs(L, Yn, lower=1)[0]
        self.X = X
        self.Xs = X * self.inv_ls
        self.xs2 = (self.Xs ** 2).sum(1)
        return self

    def predict(self, x, return_var=True):
        xs = np.asarray(x, np.float64) * self.inv_ls
        d2 = np.maximum(self.xs2 + xs @ xs - 2.0 * (self.Xs @ xs), 0.0)
        k = self.h.signal_var * np.exp(-0.5 * d2)
        lin = self.beta[0] + ((np.asarray(x, np.float64) - self.xm) * self.x_inv_sd) @ self.beta[1:]
        mean = self.mu + self.sd * (k @ self.alpha + lin)
        if not return_var:
            return mean
        v = solve_triangular(self.L, k, lower=True, check_finite=False)
        var = max(self.h.signal_var - v @ v, 0.0) / self.h.signal_var
        return mean, var
