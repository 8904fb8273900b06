"""The forward model and the LQR tracker, on systems whose dynamics are known."""
import numpy as np
import pytest

from crowdskill.dynamics import LocalDynamics
from crowdskill.synthesis.regulator import ModelRegulator, fixed_point, riccati


def _closed_loop_data(F, B, c, n=400, noise=0.05, seed=0):
    """Transitions of z' = F z + B v + c under a mentor's own feedback v = -0.5 z[:C]
    plus noise: the closed-loop data a crowd gives (controls depend on states)."""
    rng = np.random.default_rng(seed)
    E, C = B.shape
    Z, V, Zn = [], [], []
    z = rng.normal(size=E) * 0.1
    for _ in range(n):
        v = -0.5 * z[:C] + noise * rng.normal(size=C)
        zn = F @ z + B @ v + c + 1e-4 * rng.normal(size=E)
        Z.append(z), V.append(v), Zn.append(zn)
        z = zn if np.abs(zn).max() < 1 else rng.normal(size=E) * 0.1
    return np.array(Z), np.array(V), np.array(Zn)


def test_the_model_recovers_the_control_effect_from_closed_loop_data():
    B = np.array([[0.2, 0.0], [0.0, 0.1], [0.05, 0.02]])
    F = np.array([[1.0, 0.0, 0.02], [0.0, 0.98, 0.0], [0.0, 0.0, 1.0]])
    c = np.array([0.001, 0.0, -0.002])
    m = LocalDynamics().fit(*_closed_loop_data(F, B, c))
    assert np.abs(m.B_ - B).max() < 0.1 * np.abs(B).max()
    assert np.abs(m.F_ - F).max() < 0.05
    z, v = np.array([0.05, -0.02, 0.01]), np.array([0.1, -0.1])
    assert np.allclose(m.predict(z, v), F @ z + B @ v + c, atol=2e-3)


def test_the_model_recovers_state_dependent_dynamics():
    F = np.array([[1.0, 0.1], [-0.2, 0.9]])    # a damped oscillator
    B = np.array([[0.0], [0.1]])
    m = LocalDynamics().fit(*_closed_loop_data(F, B, np.zeros(2), noise=0.2))
    assert np.abs(m.F_ - F).max() < 0.03
    assert np.abs(m.B_ - B).max() < 0.01


def test_an_input_that_never_varies_gets_no_coefficient():
    Z, V, Zn = _closed_loop_data(np.eye(3), np.eye(3)[:, :2] * 0.1, np.zeros(3))
    Z[:, 2] = 0.3                               # a dimension nobody moved
    m = LocalDynamics().fit(Z, V, Zn)
    assert np.abs(m.F_[:, 2] - np.eye(3)[:, 2]).max() < 1e-6
    assert np.isfinite(m.F_).all() and np.isfinite(m.c_).all()


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="ridge"):
        LocalDynamics(ridge=0)
    with pytest.raises(ValueError, match="rows"):
        LocalDynamics().fit(np.zeros((0, 2)), np.zeros((0, 1)), np.zeros((0, 2)))
    with pytest.raises(ValueError, match="rho"):
        ModelRegulator(lambda z, n: None, np.ones(2), rho=-1)


def test_the_riccati_gain_stabilises_an_unstable_system():
    F = np.array([[1.05, 0.05], [0.1, 1.0]])     # open loop unstable
    B = np.array([[0.0], [0.05]])
    K, P = riccati(F, B, np.eye(2), np.eye(1) * 0.1, 200)
    assert np.abs(np.linalg.eigvals(F)).max() > 1
    assert np.abs(np.linalg.eigvals(F - B @ K)).max() < 1
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_the_rest_state_is_one_the_model_can_hold():
    m = LocalDynamics()
    m.F_ = np.array([[1.0, 0.05], [0.0, 0.8]])   # position, damped velocity
    m.B_ = np.array([[0.0], [0.05]])
    m.c_ = np.array([0.0, -0.01])                 # a constant pull (gravity)
    r, v = fixed_point(m, np.array([0.3, 0.2]), np.ones(2))
    assert np.allclose(m.predict(r, v), r, atol=1e-9)      # it stays there
    assert abs(r[0] - 0.3) < 1e-6 and abs(r[1]) < 1e-6      # where asked, at rest
    assert abs(v[0] - 0.2) < 1e-6                           # holding against the pull


def _pendulum_near_upright(n=2000, seed=0):
    """Transitions of an inverted pendulum, linearised, dt = 0.02 (theta, omega), under
    a noisy mentor's feedback: the crowd's near-upright data."""
    F = np.array([[1.0, 0.02], [0.2, 1.0]])
    B = np.array([[0.0], [0.04]])
    rng = np.random.default_rng(seed)
    Z, V, Zn = [], [], []
    z = rng.normal(size=2) * 0.05
    for _ in range(n):
        v = np.array([-(8.0 * z[0] + 2.0 * z[1])]) + 0.3 * rng.normal(size=1)
        zn = F @ z + B @ v
        Z.append(z), V.append(v), Zn.append(zn)
        z = zn if np.abs(zn).max() < 0.3 else rng.normal(size=2) * 0.05
    return F, B, (np.array(Z), np.array(V), np.array(Zn))


def test_the_regulator_balances_an_unstable_system_from_its_crowds_transitions():
    F, B, (Z, V, Zn) = _pendulum_near_upright()
    from scipy.spatial import cKDTree
    tree = cKDTree(Z)
    near = lambda z, n: tuple(a[tree.query(z, k=n)[1]] for a in (Z, V, Zn))
    reg = ModelRegulator(near, np.ones(2), rho=0.1)
    z = np.array([0.15, 0.0])
    reg.fit(z, np.zeros(2))
    for _ in range(300):
        z = F @ z + B @ reg(z)[0]
    assert np.abs(z).max() < 1e-3
