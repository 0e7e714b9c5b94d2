"""Coulomb joint friction (EQUATIONS.md §10): two constructions, signs, limits."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from hexapod_control import friction as fr


def _cases(n=500, seed=0):
    rng = np.random.default_rng(seed)
    R = rng.normal(size=(n, 3)) * 800.0
    w = rng.normal(size=(n, 3)) * 0.5
    w[:20] = rng.normal(size=(20, 3)) * 1e-3 + np.array([0, 0, 0.3])   # s nearly along W's Z
    return R, w


def test_two_constructions_agree():
    """Frame-free root selection equals the paper's (103)–(106) with both roots."""
    R, w = _cases()
    t1, n1 = fr.coulomb_torque(R, w, 0.1, 0.025)
    t2, n2 = fr.coulomb_torque_paper(R, w, 0.1, 0.025)
    assert np.array_equal(n1, n2) and n1.sum() < 0.05 * len(n1)  # R inside the cone: rare
    assert_allclose(t1, t2, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('mu', [0.05, 0.1, 0.3])
def test_torque_opposes_rotation_with_coulomb_magnitude(mu):
    R, w = _cases(seed=1)
    r = 0.025
    tau, nos = fr.coulomb_torque(R, w, mu, r, omega_eps=1e-12)
    # (106) has a root exactly when R is at least atan μ away from the screw axis
    s = w / np.linalg.norm(w, axis=1, keepdims=True)
    ang = np.arccos(np.abs(np.einsum('ij,ij->i', R, s)) / np.linalg.norm(R, axis=1))
    assert np.array_equal(nos, ang < np.arctan(mu))
    assert np.all(np.einsum('ij,ij->i', tau, w) < 0)
    F = mu / np.sqrt(1 + mu * mu) * np.linalg.norm(R, axis=1)        # (99)–(100)
    assert_allclose(np.linalg.norm(tau, axis=1), r * F, rtol=1e-9)


def test_zero_at_rest_and_zero_mu():
    R, w = _cases(seed=2)
    tau, _ = fr.coulomb_torque(R, np.zeros_like(w), 0.1, 0.025)
    assert np.all(tau == 0)
    tau, _ = fr.coulomb_torque(R, w, 0.0, 0.025)
    assert np.all(tau == 0)


def test_regularisation_near_reversal_is_smooth_and_bounded():
    """|τ| grows smoothly from 0 through the reversal, never beyond r|F|."""
    R = np.array([300.0, -500.0, 200.0])
    axis = np.array([0.3, 0.4, -0.2])
    speeds = np.linspace(-0.01, 0.01, 201)
    tau, _ = fr.coulomb_torque(np.broadcast_to(R, (201, 3)), speeds[:, None] * axis, 0.1, 0.025)
    mag = np.linalg.norm(tau, axis=1)
    F = 0.1 / np.sqrt(1.01) * np.linalg.norm(R)
    assert mag[100] == 0.0 and np.all(mag <= 0.025 * F * (1 + 1e-12))
    assert np.all(np.diff(mag[100:]) >= 0) and np.all(np.diff(mag[:101]) <= 0)
    v = 0.01 * np.linalg.norm(axis)
    assert_allclose(mag[-1], 0.025 * F * v / np.hypot(v, fr.OMEGA_EPS), rtol=1e-12)


def test_no_coulomb_solution_is_reported_not_nan():
    """R within atan μ of the screw axis: (106) has no real root."""
    R = np.array([[0.0, 0.0, 1000.0], [1.0, 0.0, 1000.0]])
    w = np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.2]])
    for f in (fr.coulomb_torque, fr.coulomb_torque_paper):
        tau, nos = f(R, w, 0.1, 0.025, omega_eps=1e-12)
        assert nos.all()
        assert np.all(np.isfinite(tau))
        assert np.all(np.einsum('ij,ij->i', tau, w) < 0)
