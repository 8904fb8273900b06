"""Synthetic state streams for index benchmarks, in the unit cube.

``crowd_trajectories``: a crowd repeating a few skills. Each trajectory follows a piece
of one of a few smooth prototype curves, with its own smooth deviation, so trajectories
of the same skill pass near each other (the merges the index has to find) while their
variations keep creating cells. ``uniform``: independent uniform points (no coherence).
"""
from __future__ import annotations

import numpy as np


def _smooth_curves(rng, n_curves, dim, n_modes, n_samples):
    """n_curves smooth random curves sampled at n_samples points in s in [0, 1]."""
    s = np.linspace(0.0, 1.0, n_samples)
    freq = np.arange(1, n_modes + 1)
    amp = rng.normal(size=(n_curves, dim, n_modes)) / freq ** 1.5
    phase = rng.uniform(0, 2 * np.pi, size=(n_curves, dim, n_modes))
    arg = 2 * np.pi * freq[None, None, :, None] * s + phase[..., None]
    return (amp[..., None] * np.sin(arg)).sum(axis=2).transpose(0, 2, 1)


def crowd_trajectories(dim, n_traj, points, step, seed=0, n_skills=16, spread=3.0,
                       skill_seed=0):
    """``n_traj`` trajectories of ``points`` points each, consecutive points about
    ``step`` apart; deviations from the skill are about ``spread * step * 3`` wide.

    The skills depend on ``skill_seed`` only, so streams with different ``seed`` are
    new trajectories of the same crowd (held-out data). Returns a list of float32
    arrays of shape (points, dim) inside [0, 1]^dim.
    """
    fine = 4096
    protos = _smooth_curves(np.random.default_rng([skill_seed, dim]), n_skills, dim, 5, fine)
    rng = np.random.default_rng(seed)
    lo, hi = protos.min(axis=(0, 1)), protos.max(axis=(0, 1))
    protos = 0.1 + 0.8 * (protos - lo) / (hi - lo)
    seglen = np.linalg.norm(np.diff(protos, axis=1), axis=2)
    arclen = np.concatenate([np.zeros((n_skills, 1)), np.cumsum(seglen, axis=1)], axis=1)
    out = []
    dev_basis = _smooth_curves(rng, n_traj, dim, 3, points)
    for i in range(n_traj):
        p = rng.integers(n_skills)
        total = arclen[p, -1]
        length = step * (points - 1) * rng.uniform(0.8, 1.2)
        a0 = rng.uniform(0, max(total - length, 1e-9))
        speed = 1.0 + 0.3 * np.sin(np.linspace(0, rng.uniform(1, 4), points) + rng.uniform(0, 6))
        a = a0 + np.concatenate([[0.0], np.cumsum(speed[1:])]) * length / speed[1:].sum()
        base = np.stack([np.interp(a, arclen[p], protos[p, :, k]) for k in range(dim)], axis=1)
        width = spread * step * 3.0 * rng.uniform(0.2, 1.0)
        traj = base + width * dev_basis[i] / (np.abs(dev_basis[i]).max() + 1e-12)
        out.append(np.clip(traj, 0.0, 1.0).astype(np.float32))
    return out


def uniform(dim, n, seed=0):
    return np.random.default_rng(seed).random((n, dim), dtype=np.float32)
