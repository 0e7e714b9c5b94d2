"""Kinematics against the paper and against finite differences (docs/equations.md §1, §3–5)."""
import numpy as np
import pytest
from numpy.testing import assert_allclose

from hexapod_control import kinematics as kin
from _helpers import make_model, random_poses, random_states

# The paper's example: pose (30), its strut lengths (31) printed with 4 decimals.
Q_PAPER = np.array([0.2, 0.3, -0.4, 0.1, -1.4, 0.1])
L_PAPER = np.array([3.0508, 3.2324, 3.2997, 3.4560, 3.5797, 3.6935])
# Table III: Newton-Raphson iterates from q0 (k = 0) to the solution (k = 3).
TABLE_III = np.array([
    [0.25, 0.25, -0.45, 0.07, -1.7, 0.07],
    [0.1933094, 0.3077386, -0.4089530, 0.1126940, -1.404225, 0.1023974],
    [0.2000163, 0.2999979, -0.4000039, 0.0999466, -1.400029, 0.0999672],
    [0.2000000, 0.3000000, -0.4000000, 0.1000000, -1.400000, 0.1000000],
])
# printed precision per column: seven decimals, θ with six
TABLE_III_TOL = np.array([1e-7, 1e-7, 1e-7, 1e-7, 1e-6, 1e-7]) * (0.5 + 1e-9) + 1e-12


def num_diff(f, x, h=1e-6):
    """Central difference of f: (..., 6) -> (..., m) at x: returns (..., m, 6)."""
    cols = []
    for j in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[j] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def test_num_diff_itself():
    """The finite-difference helper on a function with a known Jacobian."""
    A = np.random.default_rng(3).normal(size=(4, 6))
    f = lambda x: np.sin(x) @ A.T  # noqa: E731
    x = np.random.default_rng(4).normal(size=(6,))
    assert_allclose(num_diff(f, x), A * np.cos(x), rtol=1e-8, atol=1e-10)


def test_paper_strut_lengths(model):
    """(31): lengths at the pose (30) to the printed digits.

    Five of six round to the printed value; strut 2 is 3.232344 m where the
    paper prints 3.2324 (its last digit rounded up), so the bound is one unit
    of the last printed digit, and the other five are checked to half a unit.
    """
    l = kin.strut_lengths(model, Q_PAPER)
    assert_allclose(l, L_PAPER, atol=1e-4)
    others = [0, 2, 3, 4, 5]
    assert_allclose(l[others], L_PAPER[others], atol=0.5e-4)


def test_home_lengths_alternate(model):
    l = kin.strut_lengths(model, model.home_pose)
    assert_allclose(l[0::2], 3.2897, atol=1e-4)
    assert_allclose(l[1::2], 3.4264, atol=1e-4)


def test_table_iii_iterates(model):
    """Table III: iterates 2 and 3 to the printed digits, iterate 1 within 2e-6."""
    l = kin.strut_lengths(model, Q_PAPER)
    r = kin.forward_kinematics(model, l, TABLE_III[0], tol=1e-6)
    assert r.converged and r.reason == kin.FK_OK
    assert r.iterations == 3 and r.history.shape == (4, 6)
    assert_allclose(r.history[0], TABLE_III[0], atol=0)
    assert np.all(np.abs(r.history[1] - TABLE_III[1]) < 2e-6)
    for k in (2, 3):
        err = np.abs(r.history[k] - TABLE_III[k])
        assert np.all(err < TABLE_III_TOL * 2), (k, err)
    assert r.residual < 1e-6


def test_fk_from_rounded_lengths_lands_elsewhere(model):
    """The Note of §4: the 4 printed digits of (31) give a pose ~3e-4 away."""
    r = kin.forward_kinematics(model, L_PAPER, TABLE_III[0])
    assert r.converged
    d = np.abs(r.q - Q_PAPER).max()
    assert 1e-5 < d < 2e-3


def test_rotation_is_proper_and_zxz(model):
    e = np.random.default_rng(0).uniform(-3, 3, (50, 3))
    R = kin.rotation_zxz(e)
    assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-14)
    assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    def rz(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    def rx(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    for ei, Ri in zip(e[:5], R[:5]):
        assert_allclose(Ri, rz(ei[0]) @ rx(ei[1]) @ rz(ei[2]), atol=1e-15)


def test_euler_from_rotation_round_trip():
    e = np.random.default_rng(1).uniform(-3, 3, (200, 3))
    e[:, 1] = -np.abs(e[:, 1]) - 1e-3
    back = kin.euler_zxz_from_rotation(kin.rotation_zxz(e), reference=e)
    assert_allclose(back, e, atol=1e-9)


def test_inverse_jacobian_vs_finite_differences(model):
    """J⁻¹ = ∂l/∂q on 100 seeded random reachable poses (rtol 1e-7)."""
    Q = random_poses(model, 100, seed=11)
    J = kin.inverse_jacobian(model, Q)
    Jn = num_diff(lambda x: kin.strut_lengths(model, x), Q)
    assert_allclose(J, Jn, rtol=1e-7, atol=1e-8)
    # single-pose fast path equals the batched path
    for q, Jb in zip(Q[:10], J[:10]):
        assert_allclose(kin.inverse_jacobian(model, q), Jb, rtol=1e-14, atol=1e-14)
        assert_allclose(kin.strut_lengths(model, q), kin.inverse_position(model, q).l, rtol=1e-15)


def test_jacobian_factors(model):
    Q = random_poses(model, 20, seed=12)
    J1, J2 = kin.inverse_jacobian_parts(model, Q)
    assert_allclose(J1 @ J2, kin.inverse_jacobian(model, Q), atol=1e-14)


def test_inverse_jacobian_rate_vs_differences(model):
    """dJ⁻¹/dt against central differences of J⁻¹ along q̇."""
    q, qd, _ = random_states(model, 50, seed=13)
    h = 1e-6
    dJn = (kin.inverse_jacobian(model, q + h * qd) - kin.inverse_jacobian(model, q - h * qd)) / (2 * h)
    assert_allclose(kin.inverse_jacobian_rate(model, q, qd), dJn, rtol=1e-6, atol=1e-8)


def test_strut_acceleration_two_ways(layout_model):
    """(18) (in strut_motion) equals (23), and l̇ equals J⁻¹q̇."""
    m = layout_model
    q, qd, qdd = random_states(m, 50, seed=14)
    sm = kin.strut_motion(m, q, qd, qdd)
    assert_allclose(sm.ldd, kin.strut_accelerations(m, q, qd, qdd), rtol=1e-12, atol=1e-12)
    assert_allclose(sm.ld, kin.strut_rates(m, q, qd), rtol=1e-12, atol=1e-13)
    # and l̈ against a second difference of l along the trajectory q(t)
    h = 1e-4
    qt = lambda t: q + qd * t + 0.5 * qdd * t * t  # noqa: E731
    ldd_n = (kin.strut_lengths(m, qt(h)) - 2 * kin.strut_lengths(m, qt(0)) + kin.strut_lengths(m, qt(-h))) / h**2
    assert_allclose(sm.ldd, ldd_n, rtol=1e-5, atol=1e-5)


def _traj(q, qd, qdd):
    return lambda t: (q + qd * t + 0.5 * qdd * t * t, qd + qdd * t, qdd)


def test_platform_omega_alpha_vs_rotation_differences(model):
    """(4), (5): skew(ω) = Ṙ Rᵀ and α = dω/dt along q(t)."""
    q, qd, qdd = random_states(model, 30, seed=15)
    f = _traj(q, qd, qdd)
    h = 1e-5
    Rp, Rm, R0 = (kin.rotation_zxz(f(t)[0][:, 3:]) for t in (h, -h, 0))
    W = (Rp - Rm) / (2 * h) @ np.swapaxes(R0, -1, -2)
    w_num = np.stack((W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]), -1)
    assert_allclose(W + np.swapaxes(W, -1, -2), 0, atol=1e-8)
    w = kin.angular_velocity(q[:, 3:], qd[:, 3:])
    assert_allclose(w, w_num, rtol=1e-8, atol=1e-9)
    wt = lambda t: kin.angular_velocity(f(t)[0][:, 3:], f(t)[1][:, 3:])  # noqa: E731
    a_num = (wt(h) - wt(-h)) / (2 * h)
    assert_allclose(kin.angular_acceleration(q[:, 3:], qd[:, 3:], qdd[:, 3:]), a_num, rtol=1e-6, atol=1e-8)


def _strut_frame(m, q):
    """Rigid strut frame [n, v, n × v] (..., 6, 3, 3) for a universal layout."""
    ip = kin.inverse_position(m, q)
    u = kin.universal_axes_world(m, ip.R)
    v = np.cross(u, ip.n)
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return np.stack((ip.n, v, np.cross(ip.n, v)), axis=-1)


@pytest.mark.parametrize('layout', ['US', 'SU'])
def test_strut_omega_alpha_universal_vs_frame_differences(layout):
    """(37)–(48): ωᵢ from Ṙᵢ Rᵢᵀ of the strut's rigid frame, αᵢ = dωᵢ/dt."""
    m = make_model(layout)
    q, qd, qdd = random_states(m, 30, seed=16)
    f = _traj(q, qd, qdd)
    h = 1e-5
    Fp, Fm, F0 = (_strut_frame(m, f(t)[0]) for t in (h, -h, 0))
    W = (Fp - Fm) / (2 * h) @ np.swapaxes(F0, -1, -2)
    w_num = np.stack((W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]), -1)
    sm = kin.strut_motion(m, q, qd, qdd)
    assert_allclose(sm.omega_s, w_num, rtol=1e-7, atol=1e-8)
    ws = lambda t: kin.strut_motion(m, *f(t)).omega_s  # noqa: E731
    assert_allclose(sm.alpha_s, (ws(h) - ws(-h)) / (2 * h), rtol=1e-6, atol=1e-7)
    # the joint constraint itself: no rotation about c relative to the body holding u
    rel = sm.omega_s - (0 if layout == 'US' else sm.omega[..., None, :])
    assert_allclose(np.einsum('...k,...k->...', rel, sm.c), 0, atol=1e-12)


def test_strut_omega_alpha_spherical_vs_differences():
    """(49), (50): no spin, ωᵢ × nᵢ = ṅᵢ, αᵢ = dωᵢ/dt."""
    m = make_model('SS')
    q, qd, qdd = random_states(m, 30, seed=17)
    f = _traj(q, qd, qdd)
    h = 1e-5
    sm = kin.strut_motion(m, q, qd, qdd)
    n = lambda t: kin.inverse_position(m, f(t)[0]).n  # noqa: E731
    nd_num = (n(h) - n(-h)) / (2 * h)
    assert_allclose(np.cross(sm.omega_s, sm.n), nd_num, rtol=1e-7, atol=1e-9)
    assert_allclose(np.einsum('...k,...k->...', sm.omega_s, sm.n), 0, atol=1e-14)
    ws = lambda t: kin.strut_motion(m, *f(t)).omega_s  # noqa: E731
    assert_allclose(sm.alpha_s, (ws(h) - ws(-h)) / (2 * h), rtol=1e-6, atol=1e-7)
    # the paper's closed forms (49), (50)
    ip_a = np.cross(sm.n, sm.ad) / sm.l[..., None]
    assert_allclose(sm.omega_s, ip_a, atol=1e-14)
    assert_allclose(sm.alpha_s, (np.cross(sm.n, sm.add) - 2 * sm.ld[..., None] * sm.omega_s) / sm.l[..., None],
                    atol=1e-12)


def test_universal_base_matches_paper_closed_forms():
    """(39), (40), (42)–(46) for a universal base joint, term by term."""
    m = make_model('US')
    q, qd, qdd = random_states(m, 30, seed=18)
    s = kin.strut_motion(m, q, qd, qdd)
    dot = lambda a, b: np.einsum('...k,...k->...', a, b)  # noqa: E731
    l, n, u, v, c = s.l, s.n, s.u, s.v, s.c
    nc = dot(n, c)
    rel = s.ad - s.ld[..., None] * n
    wu = -dot(rel, v) / (l * nc)                                        # (39)
    wv = dot(rel, u) / (l * nc)                                         # (40)
    w = wu[..., None] * u + wv[..., None] * v                           # (38)
    assert_allclose(s.omega_s, w, rtol=1e-12, atol=1e-13)
    wwn = np.cross(w, np.cross(w, n))
    ldd = dot(s.add, n) - l * dot(wwn, n)                               # (42)
    assert_allclose(s.ldd, ldd, rtol=1e-10, atol=1e-12)
    a_p = (s.add - (wu * wv * l)[..., None] * np.cross(c, n) - ldd[..., None] * n
           - 2 * s.ld[..., None] * np.cross(w, n) - l[..., None] * wwn)  # (46)
    au = -dot(a_p, v) / (l * nc)                                        # (44)
    av = dot(a_p, u) / (l * nc)                                         # (45)
    alpha = au[..., None] * u + av[..., None] * v + (wu * wv)[..., None] * c   # (43)
    assert_allclose(s.alpha_s, alpha, rtol=1e-10, atol=1e-11)


def test_universal_joint_strut_spins():
    """The paper's point: with a universal joint the strut spins (ωᵢ·nᵢ ≠ 0)."""
    m = make_model('US')
    q, qd, qdd = random_states(m, 30, seed=19)
    spin = np.einsum('...k,...k->...', kin.strut_motion(m, q, qd, qdd).omega_s,
                     kin.inverse_position(m, q).n)
    assert np.abs(spin).max() > 1e-3


def test_fk_round_trip_1000_poses(model):
    """FK(IK(q)) = q on 1000 random reachable poses, warm start 1 cm / 0.02 rad off."""
    Q = random_poses(model, 1000, seed=21)
    rng = np.random.default_rng(22)
    q0 = Q + rng.uniform(-1, 1, Q.shape) * np.array([0.01] * 3 + [0.02] * 3)
    r = kin.forward_kinematics(model, kin.strut_lengths(model, Q), q0, tol=1e-10)
    assert r.converged.all() and np.all(r.reason == kin.FK_OK)
    assert_allclose(r.q, Q, atol=1e-8)
    assert r.iterations.max() <= 6
    assert r.history is None and r.converged.shape == (1000,)


def test_fk_batch_equals_one_by_one(model):
    Q = random_poses(model, 40, seed=23)
    L = kin.strut_lengths(model, Q)
    q0 = Q + 0.03
    L[3] = np.nan                 # one bad element does not disturb the others
    L[5, 0] = 10.0
    rb = kin.forward_kinematics(model, L.reshape(5, 8, 6), q0.reshape(5, 8, 6))
    assert rb.q.shape == (5, 8, 6) and rb.converged.shape == (5, 8)
    for i in range(40):
        r1 = kin.forward_kinematics(model, L[i], q0[i])
        assert bool(r1.converged) == bool(rb.converged.flat[i])
        assert r1.reason == rb.reason.flat[i]
        assert r1.iterations == rb.iterations.flat[i]
        if r1.converged:
            assert_allclose(r1.q, rb.q.reshape(-1, 6)[i], atol=1e-12)


@pytest.mark.parametrize('case, reason', [
    ('nan', kin.FK_INVALID),
    ('too_long', kin.FK_OUT_OF_RANGE),
    ('triangle', kin.FK_TRIANGLE),
    ('iteration_limit', kin.FK_ITERATION_LIMIT),
    ('diverged', kin.FK_DIVERGED),
])
def test_fk_failures_are_reported(model, case, reason):
    l = kin.strut_lengths(model, model.home_pose)
    q0 = model.home_pose
    kw = {}
    if case == 'nan':
        l[2] = np.nan
    elif case == 'too_long':
        l[0] = model.strut.length_range[1] + 0.1
    elif case == 'triangle':
        l[0], l[1] = 1.0, 20.0
        kw = dict(check_range=False)
    elif case == 'iteration_limit':
        l = kin.strut_lengths(model, Q_PAPER)
        q0 = TABLE_III[0]
        kw = dict(max_iter=1)
    elif case == 'diverged':
        l = kin.strut_lengths(model, Q_PAPER)
        kw = dict(max_step=0.05)
    r = kin.forward_kinematics(model, l, q0, **kw)
    assert not r.converged
    assert r.reason == reason
    assert not bool(r)


def test_fk_near_formulation_singularity(model):
    """|sin θ| small: the rotation-matrix update still converges to the pose."""
    q = np.array([0.05, 0.2, -0.05, 0.4, 0.004, -0.3])      # platform nearly vertical
    l = kin.strut_lengths(model, q)
    r = kin.forward_kinematics(model, l, q + np.array([0.01, -0.01, 0.01, 0.05, 0.02, -0.05]),
                               tol=1e-10, check_range=False, min_sin_theta=0.05)
    assert r.converged, r.reason
    assert_allclose(kin.strut_lengths(model, r.q), l, atol=1e-9)
    assert_allclose(kin.rotation_zxz(r.q[3:]), kin.rotation_zxz(q[3:]), atol=1e-8)
    assert_allclose(r.q[:3], q[:3], atol=1e-9)


def test_check_pose_and_margins(model):
    assert kin.check_pose(model, model.home_pose) == []
    assert kin.check_pose(model, Q_PAPER) == []
    codes = lambda q: {v.code for v in kin.check_pose(model, np.asarray(q, float))}  # noqa: E731
    assert 'STRUT_TOO_LONG' in codes([0, -1.2, 0, 0, -np.pi / 2, 0])
    assert 'STRUT_TOO_SHORT' in codes([0, 1.4, 0, 0, -np.pi / 2, 0])
    assert 'FORMULATION_SINGULARITY' in codes([0, 0.3, 0, 0, 0.0, 0])
    assert 'NON_FINITE' in codes([np.nan, 0.3, 0, 0, -1.5, 0])
    v = kin.check_pose(model, np.array([0, -1.2, 0, 0, -np.pi / 2, 0]))
    assert all(x.message and x.strut in range(1, 7) for x in v if x.code == 'STRUT_TOO_LONG')
    m = kin.pose_margins(model, model.home_pose)
    assert m.cond_J1_inv < 100 and abs(m.sin_theta - 1) < 1e-12
    assert_allclose(m.c_dot_n, 1.0, atol=1e-6)
    with pytest.raises(ValueError):
        kin.check_pose(model, np.zeros(5))


def test_reachable_matches_check_pose(model):
    rng = np.random.default_rng(5)
    Q = model.home_pose + rng.uniform(-1, 1, (200, 6)) * np.array([0.6, 0.6, 0.6, 0.8, 0.8, 0.8])
    r = kin.reachable(model, Q)
    assert 0 < r.sum() < 200
    for q, ok in zip(Q, r):
        assert ok == (kin.check_pose(model, q) == [])


def test_strut_setpoints_agree_with_the_jacobian_formulation():
    """l, l̇, l̈ from the strut vectors differentiated directly equal (8), (15)
    and (23) through J⁻¹ and dJ⁻¹/dt, batched and for one sample, and l̇, l̈
    agree with central differences of l along a smooth motion."""
    from hexapod_control.model import load_model
    m = load_model()
    rng = np.random.default_rng(7)
    q = m.home_pose + rng.uniform(-1, 1, (50, 6)) * [0.1, 0.1, 0.1, 0.2, 0.2, 0.2]
    qd = rng.uniform(-1, 1, (50, 6)) * [0.3, 0.3, 0.3, 0.5, 0.5, 0.5]
    qdd = rng.uniform(-1, 1, (50, 6)) * 3.0
    l, ld, ldd = kin.strut_setpoints(m, q, qd, qdd)
    np.testing.assert_allclose(l, kin.strut_lengths(m, q), rtol=1e-13)
    np.testing.assert_allclose(ld, kin.strut_rates(m, q, qd), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(ldd, kin.strut_accelerations(m, q, qd, qdd), rtol=1e-10, atol=1e-12)
    one = kin.strut_setpoints(m, q[3], qd[3], qdd[3])
    for a, b in zip(one, (l[3], ld[3], ldd[3])):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)
    # along q(t) = q0 + qd t + qdd t²/2: differences of l
    h = 1e-4
    qt = [q[0] + qd[0] * t + 0.5 * qdd[0] * t * t for t in (-h, 0.0, h)]
    lt = [kin.strut_lengths(m, x) for x in qt]
    np.testing.assert_allclose(ld[0], (lt[2] - lt[0]) / (2 * h), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ldd[0], (lt[2] - 2 * lt[1] + lt[0]) / h ** 2, rtol=1e-4, atol=1e-6)
