"""Coulomb joint friction (docs/equations.md §10): two constructions, signs, limits."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from hexapod_control import dynamics as dyn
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


# ---------------------------------------------------------------------------
# the fixed point (§10): one pose on floats, batches per state, warm starts
# ---------------------------------------------------------------------------

def test_float_coulomb_equals_numpy():
    """The one-joint float construction used by the single-pose solve equals
    coulomb_torque: random, near-Z, no-solution, zero-speed, μ = 0 and reversal cases."""
    R, w = _cases(seed=3)
    R = np.concatenate((R, [[0.0, 0.0, 1000.0], [1.0, 0.0, 1000.0], [300.0, -500.0, 200.0],
                            [0.0, 0.0, 0.0]]))
    w = np.concatenate((w, [[0.0, 0.0, 0.2], [0.0, 0.0, 0.2], [0.0, 0.0, 0.0], [0.1, 0.2, 0.3]]))
    for mu in (0.0, 0.1, 0.3):
        for eps in (fr.OMEGA_EPS, 1e-12):
            tau, nos = fr.coulomb_torque(R, w, mu, 0.025, omega_eps=eps)
            one = [fr._coulomb1(*Rk, *wk, mu, 0.025, eps) for Rk, wk in zip(R.tolist(), w.tolist())]
            assert_allclose(np.array([t[:3] for t in one]), tau, rtol=1e-12, atol=1e-12)
            assert np.array_equal(np.array([t[3] for t in one]), nos)
    assert all(np.isnan(fr._coulomb1(np.nan, 1.0, 2.0, 0.1, 0.2, 0.3, 0.1, 0.025, 1e-3)[:3]))
    assert np.all(np.isnan(fr.coulomb_torque([np.nan, 1.0, 2.0], [0.1, 0.2, 0.3], 0.1, 0.025)[0]))


def test_float_fixed_point_never_converges_on_nan():
    """A NaN strut force anywhere (not only first) keeps the state unconverged."""
    for k in range(6):
        def forces(ta, tb, k=k):
            f = [1.0] * 6
            if ta is not None:
                f[k] = np.nan
            return f, [(100.0, 0.0, 0.0)] * 6, [(100.0, 0.0, 0.0)] * 6
        out = fr.fixed_point_floats(forces, [(0.0, 0.1, 0.0)] * 6, None, 0.1, 0.025, max_iter=3)
        assert out[3] is False and out[4] == 3 and np.isnan(out[5])


@pytest.fixture(scope='module', params=['US', 'SU', 'SS'])
def friction_case(request):
    """A layout with friction on (μ = 0.1) and 40 random states."""
    from _helpers import make_model, random_states
    from hexapod_control import kinematics as kin
    m = make_model(request.param)
    q, qd, qdd = random_states(m, 40, seed=131, vmax=0.5, amax=3.0)
    return m, q, qd, qdd, kin.strut_motion(m, q, qd, qdd)


def test_batch_states_converge_independently(friction_case):
    """Each state iterates until it has converged itself: a batch equals its
    states solved one by one (same iteration counts), and the reactions equal
    the reference Newton-Euler with the final torques."""
    from hexapod_control import dynamics as dyn
    from hexapod_control import kinematics as kin
    m, q, qd, qdd, sm = friction_case
    res = dyn.solve_friction(m, sm, q=q)
    assert res.converged.all() and res.iterations.min() >= 1
    assert res.iterations.max() > res.iterations.min()               # they do differ
    for k in (0, 7, 39):
        one = dyn.solve_friction(m, kin.strut_motion(m, q[k], qd[k], qdd[k]), q=q[k])
        assert one.iterations == res.iterations[k]
        assert_allclose(one.reactions.strut_forces, res.reactions.strut_forces[k], rtol=1e-11, atol=1e-9)
        assert_allclose(one.tau_a, res.tau_a[k], rtol=1e-11, atol=1e-12)
    ref = dyn.newton_euler(m, sm, tau_a=res.tau_a, tau_b=res.tau_b, q=q)
    for f in ('strut_forces', 'cartesian_forces', 'axial', 'normal', 'universal_moments', 'N',
              'reaction_a', 'reaction_b'):
        a = getattr(ref, f)
        assert_allclose(getattr(res.reactions, f), a, rtol=0, atol=1e-10 * (1 + np.abs(a).max()), err_msg=f)
    # the torques are those of the final reactions' predecessor: one more update moves F by < tol
    ta, tb, _ = fr.joint_friction_torques(m, sm, res.reactions.reaction_a, res.reactions.reaction_b)
    F1 = dyn.newton_euler(m, sm, tau_a=ta, tau_b=tb, q=q).strut_forces
    F = res.reactions.strut_forces
    assert np.all(np.abs(F1 - F) / (1 + np.abs(F1)) < 1e-8)


def test_warm_start_same_forces_fewer_iterations(friction_case):
    """tau_guess = the converged torques of a nearby state (one 1 kHz servo
    cycle earlier): the same fixed point within the tolerance, fewer updates."""
    from hexapod_control import kinematics as kin
    m, q, qd, qdd, sm = friction_case
    dt = 1e-3
    q0, qd0 = q - dt * qd, qd - dt * qdd                             # the previous cycle
    prev = dyn.solve_friction(m, kin.strut_motion(m, q0, qd0, qdd), q=q0)
    cold = dyn.solve_friction(m, sm, q=q)
    warm = dyn.solve_friction(m, sm, q=q, tau_guess=(prev.tau_a, prev.tau_b))
    assert warm.converged.all()
    assert np.all(warm.iterations <= cold.iterations) and warm.iterations.sum() < cold.iterations.sum()
    F = cold.reactions.strut_forces
    assert_allclose(warm.reactions.strut_forces, F, rtol=0, atol=1e-7 * (1 + np.abs(F).max()))
    # started at the fixed point itself: one update confirms it
    again = dyn.solve_friction(m, sm, q=q, tau_guess=(cold.tau_a, cold.tau_b))
    assert np.all(again.iterations == 1)
    assert_allclose(again.reactions.strut_forces, F, rtol=0, atol=1e-8 * (1 + np.abs(F).max()))
    # a guess broadcast over the batch
    one = dyn.solve_friction(m, sm, q=q, tau_guess=(cold.tau_a[0], cold.tau_b[0]))
    assert one.converged.all()
    assert_allclose(one.reactions.strut_forces, F, rtol=0, atol=1e-7 * (1 + np.abs(F).max()))
