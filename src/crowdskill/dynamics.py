"""Local forward model of the dynamics: the next state from the state and the control.

The paper's GP is an inverse model, (state, target) -> control: nothing in it predicts
where a control takes the system. A forward model fitted on the archived transitions
near the state says which way each control moves each state, which is what feedback
needs; on an unstable system it is the whole skill (the double pendulum balances from
a least-squares model of the crowd's near-upright transitions, docs/design.md,
"Model-based control").

:class:`LocalDynamics` is an affine model in normalised units, fitted by ridge
regression on standardised inputs::

    z' - z = A z + B v + c        v = u / the controls' range

so ``F = I + A`` and ``B`` are the linearisation an LQR needs. Inputs that do not vary
in the local data (a dimension nobody moved) get no coefficient, not a wild one.
"""
from __future__ import annotations

import numpy as np


class LocalDynamics:
    """Affine forward model ``z' = F z + B v + c`` fitted on local transitions.

    Parameters
    ----------
    ridge : float
        Ridge penalty per row, on inputs standardised to unit variance: 1e-3 keeps a
        well-excited input's coefficient within about 0.1 % of least squares (the
        double pendulum's kinematics need that: a penalty of 1 shrank its angle rates'
        effect to a third) and gives an input the data barely move almost nothing.

    Attributes after :meth:`fit`
    ----------------------------
    F_ : (E, E), B_ : (E, C), c_ : (E,)
    residual_ : (E,) root-mean-square one-step error on the fitted rows (normalised)
    n_ : rows fitted
    """

    def __init__(self, ridge=1e-3):
        if not float(ridge) > 0:
            raise ValueError(f"ridge must be > 0, not {ridge!r}")
        self.ridge = float(ridge)

    def fit(self, Z, V, Z_next):
        """``Z`` (n, E) states, ``V`` (n, C) controls (normalised), ``Z_next`` (n, E)."""
        Z, V, Zn = (np.asarray(a, np.float64) for a in (Z, V, Z_next))
        if not (len(Z) == len(V) == len(Zn)) or len(Z) == 0:
            raise ValueError("LocalDynamics.fit needs n >= 1 rows of Z, V and Z_next alike")
        E = Z.shape[1]
        X = np.hstack([Z, V])
        Y = Zn - Z
        xm, ym = X.mean(0), Y.mean(0)
        Xc, Yc = X - xm, Y - ym
        var = (Xc ** 2).mean(0)
        # a penalty scaled by each input's own variance is ridge on standardised inputs;
        # the floor gives a constant input (variance 0) a coefficient of 0
        pen = self.ridge * len(X) * np.maximum(var, 1e-12) + 1e-12
        W = np.linalg.solve(Xc.T @ Xc + np.diag(pen), Xc.T @ Yc)   # (E + C, E)
        self.F_ = np.eye(E) + W[:E].T
        self.B_ = W[E:].T
        self.c_ = ym - xm @ W
        self.residual_ = np.sqrt(((Yc - Xc @ W) ** 2).mean(0))
        self.n_ = len(X)
        return self

    def predict(self, z, v):
        """The next state (E,) or (n, E) from ``z`` and ``v``."""
        return np.asarray(z) @ self.F_.T + np.asarray(v) @ self.B_.T + self.c_
