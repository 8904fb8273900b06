"""Model-based regulation: an LQR on a local forward model.

Where the controller has to keep the system at a state rather than move it along a
route (holding at the goal), or get back onto the library from outside it, the inverse
GP has nothing to go on but the mentors' own motions there, and on an unstable system
those are what falls over. :class:`ModelRegulator` fits the forward model
(:class:`~crowdskill.dynamics.LocalDynamics`) on the archived transitions nearest the
state and plays the finite-horizon LQR's feedback: toward the rest state nearest an aim
(:func:`fixed_point`: a state the model can hold, and the control that holds it), or
along the nearest archived transition (:meth:`ModelRegulator.follow`). ``Q`` weighs
every normalised dimension alike but the relative ones (0), ``R = rho I`` in units of
the controls' range.

Along a route the GP stays: tracking the stitched route's states with the same LQR
solved 0 of 40 bottle starts where the GP solved 8 (docs/design.md, "Model-based
control").
"""
from __future__ import annotations

import numpy as np

from ..dynamics import LocalDynamics


def riccati(F, B, Q, R, steps):
    """The first gain ``K`` (C, E) and cost matrix ``P`` (E, E) of a finite-horizon LQR
    over ``steps`` periods with the time-invariant model ``e' = F e + B v``."""
    P = np.asarray(Q, np.float64)
    K = np.zeros((B.shape[1], B.shape[0]))
    for _ in range(int(steps)):
        BtP = B.T @ P
        K = np.linalg.solve(R + BtP @ B, BtP @ F)
        P = Q + F.T @ P @ (F - B @ K)
        P = 0.5 * (P + P.T)
    return K, P


def fixed_point(model, z, weights, rho=1.0):
    """The rest state of ``model`` nearest ``z`` and the control that keeps it there:
    ``(r, v)`` minimising ``|r - z|_W^2 + rho |v|^2`` with ``r = F r + B v + c``. Where a
    dimension can rest at one value only (a velocity the model damps) ``r`` takes it;
    where the model lets it rest anywhere, ``z``'s own value."""
    E, C = model.B_.shape
    W = np.diag(np.asarray(weights, np.float64) + 1e-9)
    G = model.F_ - np.eye(E)
    K = np.zeros((2 * E + C, 2 * E + C))
    K[:E, :E] = W
    K[E:E + C, E:E + C] = rho * np.eye(C)
    K[:E, E + C:] = G.T
    K[E:E + C, E + C:] = model.B_.T
    K[E + C:, :E] = G
    K[E + C:, E:E + C] = model.B_
    rhs = np.concatenate([W @ z, np.zeros(C), -model.c_])
    sol = np.linalg.lstsq(K, rhs, rcond=None)[0]
    return sol[:E], sol[E:E + C]


class ModelRegulator:
    """An LQR on a forward model of the archived transitions nearest the state.

    Parameters
    ----------
    transitions : callable ``(z (E,), n) -> (Z, V, Z_next)``
        The archived transitions nearest a normalised state
        (:class:`~crowdskill.synthesis.training.NearbyTransitions`).
    weights : (E,) the diagonal of Q (0 for the relative dimensions)
    rho : float
        R = rho I, controls in units of their range.
    points : int
        Transitions the forward model is fitted on (400: the double pendulum's
        near-upright model held 50 of 60 tuning starts with it).
    steps : int
        Control periods the LQR looks ahead.
    ridge : float
        :class:`~crowdskill.dynamics.LocalDynamics`' penalty.
    """

    def __init__(self, transitions, weights, rho=1.0, points=400, steps=50, ridge=1e-3):
        if not float(rho) > 0:
            raise ValueError(f"rho must be > 0, not {rho!r}")
        if int(points) < 2 or int(steps) < 1:
            raise ValueError("points must be >= 2 and steps >= 1")
        self.transitions = transitions
        self.w = np.asarray(weights, np.float64)
        self.rho, self.points, self.steps = float(rho), int(points), int(steps)
        self.model = LocalDynamics(ridge)

    def fit(self, z, aim=None):
        """Fit the model around normalised state ``z`` and aim at the rest state nearest
        ``aim`` (both with the relative columns zeroed); without an aim, :meth:`follow`
        follows the archived transitions the model was fitted on."""
        self.rows_ = self.transitions(z, self.points)
        self.model.fit(*self.rows_)
        if aim is not None:
            self.rest_, self.v_rest_ = fixed_point(self.model, aim, self.w, self.rho)
        C = self.model.B_.shape[1]
        self.K_, self.P_ = riccati(self.model.F_, self.model.B_, np.diag(self.w),
                                   self.rho * np.eye(C), self.steps)
        return self

    def follow(self, z):
        """The control of the archived transition nearest ``z``, with the LQR's feedback
        from its state: move on as a mentor there did, corrected toward where they were."""
        Z, V, _ = self.rows_
        j = int(np.argmin((((Z - z) ** 2) * self.w).sum(1)))
        return V[j] - self.K_ @ (z - Z[j])

    def __call__(self, z):
        """``(v, predicted cost)``: the control (in units of the controls' range) and
        the LQR's cost to go from ``z`` to the rest state."""
        e = z - self.rest_
        return self.v_rest_ - self.K_ @ e, float(e @ self.P_ @ e)
