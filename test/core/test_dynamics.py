"""Dynamics (docs/equations.md §6–8) against independent mechanics: potential and
kinetic energy computed body by body from the kinematics alone, power balance
along trajectories, and the equation-by-equation Newton-Euler reference."""
import warnings

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hexapod_control import dynamics as dyn
from hexapod_control import kinematics as kin
from hexapod_control.model import HexapodModel
from _helpers import machine_dict, make_model, random_states

LAYOUTS = ['US', 'SU', 'SS']
REACTION_FIELDS = ('strut_forces', 'cartesian_forces', 'axial', 'normal', 'universal_moments', 'N',
                   'a1', 'a2', 'reaction_a', 'reaction_b')


def _dot(a, b):
    return np.einsum('...k,...k->...', a, b)


def frictionless(layout, axial=None):
    """The shipped machine with friction off; ``axial`` = (Ī_aa1, Ī_aa2) overrides
    the strut parts' axial inertias [kg·m²] (to make the strut spin matter)."""
    over = {'friction': {'coefficient': 0.0}}
    if axial is not None:
        s = machine_dict()['strut']
        s['moving_part']['inertia_axial'], s['fixed_part']['inertia_axial'] = axial
        over['strut'] = s
    return make_model(layout, **over)


@pytest.fixture(scope='module', params=LAYOUTS)
def fmodel(request):
    return frictionless(request.param)


@pytest.fixture(scope='module', params=LAYOUTS)
def spin_model(request):
    """Axial inertias ≈ 15× the shipped ones: spin and gyroscopic terms are not negligible."""
    return frictionless(request.param, axial=(0.4, 0.6))


# ---------------------------------------------------------------------------
# independent mechanics, from the kinematics only
# ---------------------------------------------------------------------------

def potential_energy(m, q, g=None):
    """V(q) = −Σ mₖ G·rₖ over the platform and both parts of every strut [J]."""
    g = m.gravity if g is None else g
    ip = kin.inverse_position(m, q)
    p1, p2 = m.strut.moving_part, m.strut.fixed_part
    r_p = q[..., :3] + ip.R @ m.platform.center_of_mass                        # platform COM
    r_1 = ip.a - p1.com_distance * ip.n                                        # part 1: l₁ from aᵢ towards bᵢ
    r_2 = m.base_points + p2.com_distance * ip.n                               # part 2: l₂ from bᵢ towards aᵢ
    return -(m.platform.mass * (r_p @ g) + p1.mass * (r_1 @ g).sum(-1) + p2.mass * (r_2 @ g).sum(-1))


def kinetic_energy(m, q, qd):
    """T body by body [J]: platform ½m v_g² + ½ωᵀĪ_pω; each strut part
    ½m v_cᵀv_c + ½ω_sᵀĪω_s with Ī = Ī_aa nnᵀ + Ī_nn(I − nnᵀ) (Appendix (d))."""
    sm = kin.strut_motion(m, q, qd, np.zeros_like(q))
    p1, p2 = m.strut.moving_part, m.strut.fixed_part
    rbar = sm.R @ m.platform.center_of_mass
    vg = qd[..., :3] + np.cross(sm.omega, rbar)
    Ip = sm.R @ m.platform.inertia @ np.swapaxes(sm.R, -1, -2)
    T = (0.5 * m.platform.mass * _dot(vg, vg)
         + 0.5 * _dot(sm.omega, np.einsum('...ij,...j->...i', Ip, sm.omega)))
    v1 = sm.ad - p1.com_distance * sm.nd                                       # d/dt (aᵢ − l₁nᵢ)
    v2 = p2.com_distance * sm.nd                                               # d/dt (bᵢ + l₂nᵢ)
    ws_n = _dot(sm.omega_s, sm.n)
    for p, v in ((p1, v1), (p2, v2)):
        rot = p.inertia_axial * ws_n ** 2 + p.inertia_normal * (_dot(sm.omega_s, sm.omega_s) - ws_n ** 2)
        T = T + (0.5 * p.mass * _dot(v, v) + 0.5 * rot).sum(-1)
    return T


def num_grad(f, x, h=1e-6):
    """Central-difference gradient of a scalar f: (..., 6) -> (...): returns (..., 6)."""
    out = []
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        out.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(out, -1)


def test_independent_helpers():
    """The energy helpers themselves, on a machine with (almost) massless struts:
    V grows by m_p g per metre of lift, T of a translation is ½m_p|ẋ|², T of a
    rotation about the COM is ½ωᵀĪ_pω."""
    s = machine_dict()['strut']
    for part in ('moving_part', 'fixed_part'):
        s[part].update(mass=1e-12, inertia_axial=0.0, inertia_normal=1e-12)
    m = make_model('SS', strut=s)
    q = m.home_pose
    mp, g = m.platform.mass, 9.81
    assert_allclose(num_grad(lambda x: potential_energy(m, x), q), [0, mp * g, 0, 0, 0, 0],
                    atol=1e-6, rtol=0)
    assert_allclose(kinetic_energy(m, q, np.array([0.1, -0.2, 0.3, 0, 0, 0])), 0.5 * mp * 0.14, rtol=1e-9)
    # at home the platform z axis is +Y; ψ̇ spins it about that axis through pₒ, and the
    # COM lies on it, so T = ½ Izz ψ̇²
    assert_allclose(kinetic_energy(m, q, np.array([0, 0, 0, 0, 0, 2.0])), 0.5 * 6.75 * 4.0, rtol=1e-9)


# ---------------------------------------------------------------------------
# the two Newton-Euler implementations
# ---------------------------------------------------------------------------

def test_fused_path_equals_newton_euler_reference(spin_model):
    """inverse_dynamics (fused, batch and single) = newton_euler(strut_motion) field by field."""
    m = spin_model
    q, qd, qdd = random_states(m, 40, seed=31, vmax=0.5, amax=3.0)
    ref = dyn.newton_euler(m, kin.strut_motion(m, q, qd, qdd), q=q)
    res = dyn.inverse_dynamics(m, q, qd, qdd)
    for k in range(0, 40, 13):
        one = dyn.inverse_dynamics(m, q[k], qd[k], qdd[k])
        for f in REACTION_FIELDS:
            a = getattr(ref, f)
            scale = np.abs(a).max() + 1.0
            assert_allclose(getattr(res, f), a, rtol=0, atol=1e-12 * scale, err_msg=f)
            assert_allclose(getattr(one, f), a[k], rtol=0, atol=1e-12 * scale, err_msg=f)
    assert not ref.singular.any() and not res.singular.any()
    if m.layout == 'SS':
        assert np.all(ref.universal_moments == 0) and np.all(res.universal_moments == 0)
    else:
        assert np.abs(ref.universal_moments).max() > 1e-3


def test_paper_forms_of_the_strut_equations(spin_model):
    """(56) holds: lᵢnᵢ × Fᵢⁿ + mᵢcᵢ = Nᵢ; Fⁿ ⟂ n; (63) the platform's Newton
    equation; (70) part 1's axial balance; (111) the whole strut's Newton equation."""
    m = spin_model
    q, qd, qdd = random_states(m, 30, seed=32)
    sm = kin.strut_motion(m, q, qd, qdd)
    r = dyn.newton_euler(m, sm, q=q)
    g = m.gravity
    Mi = 0 if m.layout == 'SS' else r.universal_moments[..., None] * sm.c
    scale = np.abs(r.N).max()
    assert_allclose(sm.l[..., None] * np.cross(sm.n, r.normal) + Mi, r.N, atol=1e-12 * scale)
    assert_allclose(_dot(r.normal, sm.n), 0, atol=1e-12 * np.abs(r.normal).max())
    mp = m.platform.mass
    rbar = sm.R @ m.platform.center_of_mass
    xg = sm.xdd + np.cross(sm.alpha, rbar) + np.cross(sm.omega, np.cross(sm.omega, rbar))
    assert_allclose(-r.reaction_a.sum(-2) + mp * g, mp * xg, atol=1e-10 * mp * 10)
    p1, p2 = m.strut.moving_part, m.strut.fixed_part
    # part 1 along n: platform's axial force + drive force + gravity = m₁ a₁·n
    assert_allclose(r.axial + r.strut_forces + p1.mass * (sm.n @ g), p1.mass * _dot(r.a1, sm.n),
                    atol=1e-10 * np.abs(r.axial).max())
    assert_allclose(r.reaction_a + r.reaction_b + (p1.mass + p2.mass) * g,
                    p1.mass * r.a1 + p2.mass * r.a2, atol=1e-10 * np.abs(r.reaction_b).max())


def test_newton_euler_without_q_uses_working_branch():
    """Without q, E(φ, θ) is taken from W_R_P on the branch θ ≤ 0: the same τ there."""
    m = frictionless('US')
    q, qd, qdd = random_states(m, 10, seed=33)
    assert np.all(q[:, 4] < 0)
    sm = kin.strut_motion(m, q, qd, qdd)
    assert_allclose(dyn.newton_euler(m, sm).cartesian_forces, dyn.newton_euler(m, sm, q=q).cartesian_forces,
                    rtol=1e-11, atol=1e-9)


# ---------------------------------------------------------------------------
# statics against the potential energy
# ---------------------------------------------------------------------------

def test_static_forces_equal_potential_energy_gradient(fmodel):
    """At q̇ = q̈ = 0: τ = G = ∂V/∂q (virtual work), and the strut forces solve
    (J⁻¹)ᵀF = ∂V/∂q, with V from the kinematics alone (central differences)."""
    m = fmodel
    q, _, _ = random_states(m, 25, seed=41)
    z = np.zeros_like(q)
    G_num = num_grad(lambda x: potential_energy(m, x), q)
    F_num = np.linalg.solve(np.swapaxes(kin.inverse_jacobian(m, q), -1, -2), G_num[..., None])[..., 0]
    r = dyn.inverse_dynamics(m, q, z, z)
    assert_allclose(r.cartesian_forces, G_num, rtol=1e-6, atol=1e-6 * np.abs(G_num).max())
    assert_allclose(r.strut_forces, F_num, rtol=1e-6, atol=1e-6 * np.abs(F_num).max())
    assert_allclose(dyn.gravity_forces(m, q), r.cartesian_forces, rtol=1e-12, atol=1e-9)
    # at home the struts hold the hanging platform symmetrically: every drive pulls
    # part 1 up, against +nᵢ (which points down, base to platform)
    z6 = np.zeros(6)
    home = dyn.inverse_dynamics(m, m.home_pose, z6, z6).strut_forces
    assert np.all(home < 0)
    assert_allclose(home, [-425.4, -489.3] * 3, atol=0.05)                 # the docstring example
    # nothing moves: no spin, no universal moment, motor torque is K_a F
    assert_allclose(r.universal_moments, 0, atol=1e-9)
    assert_allclose(r.motor_torques, m.drive.K_a * r.strut_forces, rtol=1e-14)


def test_gravity_argument(fmodel):
    """gravity=False / zeros: no static force; 2g: twice the static force."""
    m = fmodel
    q, _, _ = random_states(m, 5, seed=42)
    z = np.zeros_like(q)
    assert_allclose(dyn.inverse_dynamics(m, q, z, z, gravity=False).strut_forces, 0, atol=1e-12)
    assert_allclose(dyn.gravity_forces(m, q, gravity=np.zeros(3)), 0, atol=1e-12)
    assert_allclose(dyn.gravity_forces(m, q, gravity=2 * m.gravity), 2 * dyn.gravity_forces(m, q), rtol=1e-13)
    with pytest.raises(ValueError):
        dyn.gravity_forces(m, q, gravity=[0.0, 1.0])


# ---------------------------------------------------------------------------
# mass matrix
# ---------------------------------------------------------------------------

def test_mass_matrix_two_assemblies(spin_model):
    """Energy-based M equals the paper's column-by-column Newton-Euler M (1e-10);
    M is symmetric and positive definite on 60 random poses."""
    m = spin_model
    q, _, _ = random_states(m, 60, seed=51)
    M = dyn.mass_matrix(m, q)
    Mc = dyn.mass_matrix_columns(m, q)
    scale = np.abs(M).max()
    assert_allclose(M, Mc, rtol=0, atol=1e-10 * scale)
    assert_allclose(Mc, np.swapaxes(Mc, -1, -2), rtol=0, atol=1e-10 * scale)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    for k in (0, 7, 59):                                                 # single-pose path
        assert_allclose(dyn.mass_matrix(m, q[k]), M[k], rtol=0, atol=1e-13 * scale)


def test_newton_euler_is_M_qdd_plus_h(spin_model):
    """τ(q, q̇, q̈) = M(q)q̈ + h(q, q̇), h = N + G = τ(q, q̇, 0) (76)."""
    m = spin_model
    q, qd, qdd = random_states(m, 40, seed=52, vmax=0.5, amax=3.0)
    tau = dyn.inverse_dynamics(m, q, qd, qdd).cartesian_forces
    h = dyn.bias_forces(m, q, qd)
    for M in (dyn.mass_matrix(m, q), dyn.mass_matrix_columns(m, q)):
        assert_allclose(tau, np.einsum('...ij,...j->...i', M, qdd) + h, rtol=0,
                        atol=1e-10 * np.abs(tau).max())
    # h is quadratic in q̇ plus G
    G = dyn.gravity_forces(m, q)
    assert_allclose(dyn.bias_forces(m, q, 2 * qd) - G, 4 * (h - G), rtol=0, atol=1e-9 * np.abs(h - G).max())


def test_kinetic_energy_body_by_body(spin_model):
    """½ q̇ᵀMq̇ equals T summed over the platform and the 12 strut parts (incl. spin)."""
    m = spin_model
    q, qd, _ = random_states(m, 50, seed=53, vmax=0.5)
    M = dyn.mass_matrix(m, q)
    T = kinetic_energy(m, q, qd)
    assert_allclose(0.5 * np.einsum('...i,...ij,...j->...', qd, M, qd), T, rtol=1e-12)
    # the spin is part of it for universal joints: without it T would be smaller
    sm = kin.strut_motion(m, q, qd, np.zeros_like(q))
    spin = 0.5 * (m.strut.moving_part.inertia_axial + m.strut.fixed_part.inertia_axial) \
        * (_dot(sm.omega_s, sm.n) ** 2).sum(-1)
    if m.layout == 'SS':
        assert_allclose(spin, 0, atol=1e-20)
    else:
        assert np.all(spin > 1e-9 * T)


# ---------------------------------------------------------------------------
# power balance along trajectories
# ---------------------------------------------------------------------------

def _trajectory(m, seed):
    """q(t) = home + A sin(w t + φ) per coordinate, and its exact derivatives."""
    rng = np.random.default_rng(seed)
    A = np.array([0.08, 0.08, 0.08, 0.15, 0.15, 0.15]) * rng.uniform(0.5, 1.0, 6)
    w = rng.uniform(3.0, 9.0, 6)
    ph = rng.uniform(0, 2 * np.pi, 6)
    q0 = m.home_pose
    return (lambda t: q0 + A * np.sin(w * t + ph), lambda t: A * w * np.cos(w * t + ph),
            lambda t: -A * w * w * np.sin(w * t + ph))


@pytest.mark.parametrize('gravity', [True, False])
def test_power_balance_along_trajectory(spin_model, gravity):
    """d/dt (T + V) = τ·q̇ = F·l̇ along a trajectory (4th-order central difference):
    checks every inertial, gyroscopic and strut-spin term at once.  The universal
    joint moment does no work (ωᵢ·cᵢ = κ·cᵢ), so it holds for all three layouts."""
    m = spin_model
    q, qd, qdd = _trajectory(m, seed=61)
    g = m.gravity if gravity else np.zeros(3)
    t = np.linspace(0.0, 1.0, 41)
    def E(s):
        return kinetic_energy(m, q(s[:, None]), qd(s[:, None])) + potential_energy(m, q(s[:, None]), g)

    h = 1e-4
    dE = (-E(t + 2 * h) + 8 * E(t + h) - 8 * E(t - h) + E(t - 2 * h)) / (12 * h)
    Q, QD, QDD = q(t[:, None]), qd(t[:, None]), qdd(t[:, None])
    r = dyn.inverse_dynamics(m, Q, QD, QDD, gravity=gravity)
    P_tau = _dot(r.cartesian_forces, QD)
    P_F = _dot(r.strut_forces, r.ld)
    scale = np.abs(P_tau).max()
    assert scale > 10.0                                                   # a real test: watts, not μW
    assert_allclose(P_tau, P_F, rtol=0, atol=1e-12 * scale)
    assert_allclose(P_tau, dE, rtol=0, atol=1e-7 * scale)
    assert_allclose(r.ld, kin.strut_rates(m, Q, QD), rtol=1e-13, atol=1e-15)


def lagrange_forces(m, q, qd, qdd, h=1e-5):
    """τ = d/dt(∂T/∂q̇) − ∂T/∂q by finite differences of the body-by-body T alone
    (Lagrange's equations, no gravity).  ∂T/∂q̇ is an exact central difference
    (T is quadratic in q̇); d/dt along q(t) = q + q̇t + ½q̈t²."""
    p = lambda x, v: num_grad(lambda w: kinetic_energy(m, x, w), v, h=0.1)  # noqa: E731
    dp = (p(q + h * qd + 0.5 * h * h * qdd, qd + h * qdd)
          - p(q - h * qd + 0.5 * h * h * qdd, qd - h * qdd)) / (2 * h)
    return dp - num_grad(lambda x: kinetic_energy(m, x, qd), q)


def test_lagrange_equations(spin_model):
    """Newton-Euler = Lagrange: τ(q, q̇, q̈) with G = 0 equals d/dt(∂T/∂q̇) − ∂T/∂q
    of the independent body-by-body T, coordinate by coordinate.  Unlike the
    power balance this also sees the workless terms (gyroscopic ω × Īω, the
    strut-spin term Ī_aa s ṅ, Coriolis): at q̈ = 0 it checks N(q, q̇) alone."""
    m = spin_model
    q, qd, qdd = random_states(m, 12, seed=65, vmax=1.0, amax=3.0)
    for acc in (np.zeros_like(qdd), qdd):
        tau = dyn.inverse_dynamics(m, q, qd, acc, gravity=False).cartesian_forces
        tau_L = lagrange_forces(m, q, qd, acc)
        assert_allclose(tau, tau_L, rtol=0, atol=1e-8 * np.abs(tau).max())
    N = dyn.bias_forces(m, q, qd, gravity=False)
    assert_allclose(N, tau_L - np.einsum('...ij,...j->...i', dyn.mass_matrix(m, q), qdd), rtol=0,
                    atol=1e-8 * np.abs(N).max())


# ---------------------------------------------------------------------------
# joint-space and drive forms (78)–(93)
# ---------------------------------------------------------------------------

def test_joint_space_and_drive_forms(fmodel):
    """M_j l̈ + N_j + G_j = F (78); M̄_j l̈ + N̄_j + Ḡ_j = M_c q̈ + N_c + G_c = τ_m (82), (86), (90)."""
    m = fmodel
    q, qd, qdd = random_states(m, 30, seed=71, vmax=0.5, amax=3.0)
    r = dyn.inverse_dynamics(m, q, qd, qdd)
    mv = lambda A, x: np.einsum('...ij,...j->...i', A, x)  # noqa: E731
    M_j, N_j, G_j = dyn.joint_space_dynamics(m, q, qd)
    scale = np.abs(r.strut_forces).max()
    assert_allclose(mv(M_j, r.ldd) + N_j + G_j, r.strut_forces, rtol=0, atol=1e-10 * scale)
    assert_allclose(M_j, np.swapaxes(M_j, -1, -2), rtol=0, atol=1e-10 * np.abs(M_j).max())
    Mb, Nb, Gb = dyn.drive_joint_space(m, q, qd)
    Mc, Nc, Gc = dyn.drive_cartesian(m, q, qd)
    tm = r.motor_torques
    dr = m.drive
    assert_allclose(tm, dr.M_a * r.ldd + dr.V_a * r.ld + dr.K_a * r.strut_forces, rtol=1e-15)
    tscale = np.abs(tm).max()
    assert_allclose(mv(Mb, r.ldd) + Nb + Gb, tm, rtol=0, atol=1e-10 * tscale)
    assert_allclose(mv(Mc, qdd) + Nc + Gc, tm, rtol=0, atol=1e-10 * tscale)
    assert_allclose(Gb, Gc, rtol=1e-12, atol=1e-12 * tscale)
    assert_allclose(Gb, dr.K_a * r.terms['gravity'], rtol=1e-10, atol=1e-12 * tscale)


def test_terms_split(fmodel):
    """The paper's §9 term split: sums to τ_m/K_a; rigid = M_j l̈, coriolis = N_j,
    gravity = G_j = the static forces; coriolis vanishes at q̇ = 0; the inertial
    terms vanish at q̇ = q̈ = 0; friction term zero with friction off."""
    m = fmodel
    dr = m.drive
    q, qd, qdd = random_states(m, 30, seed=72, vmax=0.5, amax=3.0)
    r = dyn.inverse_dynamics(m, q, qd, qdd)
    assert set(r.terms) == set(dyn.TERM_KEYS)
    total = sum(r.terms.values())
    assert_allclose(dr.K_a * total, r.motor_torques, rtol=0, atol=1e-12 * np.abs(r.motor_torques).max())
    M_j, N_j, G_j = dyn.joint_space_dynamics(m, q, qd)
    fs = np.abs(r.strut_forces).max()
    assert_allclose(r.terms['rigid_inertial'], np.einsum('...ij,...j->...i', M_j, r.ldd), rtol=0,
                    atol=1e-10 * fs)
    assert_allclose(r.terms['coriolis'], N_j, rtol=0, atol=1e-10 * fs)
    assert_allclose(r.terms['gravity'], G_j, rtol=0, atol=1e-10 * fs)
    z = np.zeros_like(q)
    static = dyn.inverse_dynamics(m, q, z, z)
    assert_allclose(r.terms['gravity'], static.strut_forces, rtol=1e-12, atol=1e-10)
    assert_allclose(r.terms['actuator_inertial'], dr.M_a * r.ldd / dr.K_a, rtol=1e-14)
    assert_allclose(r.terms['damping'], dr.V_a * r.ld / dr.K_a, rtol=1e-14)
    assert np.all(r.terms['friction'] == 0)
    assert np.abs(r.terms['coriolis']).max() > 1e-3                       # not trivially zero
    at_rest = dyn.inverse_dynamics(m, q, z, qdd)
    assert_allclose(at_rest.terms['coriolis'], 0, atol=1e-10 * fs)
    assert_allclose(at_rest.terms['damping'], 0, atol=0)
    for key in ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping'):
        assert_allclose(static.terms[key], 0, atol=1e-10 * fs, err_msg=key)
    assert dyn.inverse_dynamics(m, q, qd, qdd, terms=False).terms is None


# ---------------------------------------------------------------------------
# layouts: where they differ and where they must not
# ---------------------------------------------------------------------------

def test_layouts_differ_only_through_strut_spin():
    """With Ī_aa1 = Ī_aa2 = 0 the spin carries no inertia: Nᵢ·nᵢ = 0, so mᵢ = 0
    (60) and Fⁿ (61) does not depend on the joint type — all three layouts give
    the same forces (1e-9).  With Ī_aa > 0 a universal joint makes the strut
    spin and transmits mᵢcᵢ: the forces differ, by an amount linear in Ī_aa
    (F is affine in the inertia parameters).  At rest they agree again."""
    q, qd, qdd = random_states(frictionless('US'), 20, seed=81, vmax=0.5, amax=3.0)
    F0 = {lay: dyn.inverse_dynamics(frictionless(lay, axial=(0.0, 0.0)), q, qd, qdd) for lay in LAYOUTS}
    scale = np.abs(F0['SS'].strut_forces).max()
    for lay in ('US', 'SU'):
        assert_allclose(F0[lay].strut_forces, F0['SS'].strut_forces, rtol=0, atol=1e-9 * scale)
        assert_allclose(F0[lay].cartesian_forces, F0['SS'].cartesian_forces, rtol=0, atol=1e-9 * scale)
        assert_allclose(F0[lay].universal_moments, 0, atol=1e-9)
    for lay in ('US', 'SU'):
        d1 = (dyn.inverse_dynamics(frictionless(lay, axial=(0.2, 0.3)), q, qd, qdd).strut_forces
              - dyn.inverse_dynamics(frictionless('SS', axial=(0.2, 0.3)), q, qd, qdd).strut_forces)
        d2 = (dyn.inverse_dynamics(frictionless(lay, axial=(0.4, 0.6)), q, qd, qdd).strut_forces
              - dyn.inverse_dynamics(frictionless('SS', axial=(0.4, 0.6)), q, qd, qdd).strut_forces)
        assert np.abs(d1).max() > 1e-3                                    # N, 10⁶ × the tolerance below
        assert_allclose(d2, 2 * d1, rtol=0, atol=1e-9 * scale)
    z = np.zeros_like(q)
    st = [dyn.inverse_dynamics(frictionless(lay, axial=(0.4, 0.6)), q, z, z).strut_forces for lay in LAYOUTS]
    assert_allclose(st[0], st[2], rtol=1e-12)
    assert_allclose(st[1], st[2], rtol=1e-12)


# ---------------------------------------------------------------------------
# universal joint singularity
# ---------------------------------------------------------------------------

def _singular_case():
    """A US machine whose strut-1 pin u₁ is 12° from the strut at home (the model
    accepts it), and a pose where strut 1 lies exactly along u₁: c₁·n₁ = 0."""
    d = machine_dict()
    d['friction']['coefficient'] = 0.0
    base = HexapodModel.from_dict(d)
    ip = kin.inverse_position(base, base.home_pose)
    u_old = base.joints.universal_axes[0]
    ang = np.radians(12.0)
    u1 = np.cos(ang) * ip.n[0] + np.sin(ang) * u_old
    u1 /= np.linalg.norm(u1)
    d['joints']['universal_axes'][0] = u1.tolist()
    m = HexapodModel.from_dict(d)
    q = m.home_pose.copy()
    q[:3] += base.base_points[0] + ip.l[0] * u1 - ip.a[0]                # a₁ = b₁ + l₁u₁
    return m, q


def test_universal_joint_singularity_is_reported():
    """At c·n = 0: flagged, no exception and no warning from dynamics, the
    undefined results NaN (never silent garbage); other poses of the batch intact."""
    m, q_s = _singular_case()
    assert_allclose(kin.inverse_position(m, q_s).n[0], m.joints.universal_axes[0], atol=1e-14)
    q, qd, qdd = random_states(m, 3, seed=91)
    Q = np.concatenate((q, q_s[None]))
    QD = np.concatenate((qd, qd[:1]))
    QDD = np.concatenate((qdd, qdd[:1]))
    with np.errstate(all='ignore'):                                       # kinematics' own 0/0 there
        sm = kin.strut_motion(m, Q, QD, QDD)
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        ref = dyn.newton_euler(m, sm, q=Q)
        fast = dyn.inverse_dynamics(m, Q, QD, QDD)
        one = dyn.inverse_dynamics(m, Q[-1], QD[-1], QDD[-1])
    for r in (ref, fast):
        assert r.singular[-1, 0] and not r.singular[-1, 1:].any() and not r.singular[:-1].any()
        assert np.isnan(r.universal_moments[-1, 0]) and np.all(np.isfinite(r.universal_moments[-1, 1:]))
        assert np.all(np.isnan(r.normal[-1, 0])) and np.all(np.isfinite(r.normal[-1, 1:]))
        for f in ('strut_forces', 'cartesian_forces', 'axial', 'reaction_a', 'reaction_b'):
            assert np.all(np.isnan(getattr(r, f)[-1])), f
            assert np.all(np.isfinite(getattr(r, f)[:-1])), f
    assert np.all(np.isnan(fast.motor_torques[-1])) and np.all(np.isfinite(fast.motor_torques[:-1]))
    assert one.singular[0] and np.all(np.isnan(one.strut_forces))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        Ms = dyn.mass_matrix(m, Q)
        M1 = dyn.mass_matrix(m, Q[-1])
    assert np.all(np.isnan(Ms[-1])) and np.all(np.isnan(M1)) and np.all(np.isfinite(Ms[:-1]))
    assert_allclose(fast.strut_forces[:-1], ref.strut_forces[:-1], rtol=1e-11)
    assert_allclose(fast.universal_moments[-1, 1:], ref.universal_moments[-1, 1:], rtol=1e-8, atol=1e-10)


# ---------------------------------------------------------------------------
# batches
# ---------------------------------------------------------------------------

def test_batch_equals_one_by_one(fmodel):
    """(N, 6) and (2, 3, 6) batches equal single-pose calls (every field, every term);
    the batch is split into chunks internally, so use more states than one chunk."""
    m = fmodel
    n = dyn._CHUNK + 7
    q, qd, qdd = random_states(m, n, seed=101)
    r = dyn.inverse_dynamics(m, q, qd, qdd)
    for k in (0, 1, dyn._CHUNK - 1, dyn._CHUNK, n - 1):
        one = dyn.inverse_dynamics(m, q[k], qd[k], qdd[k])
        for f in REACTION_FIELDS + ('ld', 'ldd', 'motor_torques'):
            a = getattr(one, f)
            assert getattr(r, f)[k].shape == a.shape
            assert_allclose(getattr(r, f)[k], a, rtol=1e-12, atol=1e-12 * (np.abs(a).max() + 1), err_msg=f)
        for key in dyn.TERM_KEYS:
            a = one.terms[key]
            assert_allclose(r.terms[key][k], a, rtol=1e-11, atol=1e-11 * (np.abs(r.strut_forces[k]).max()))
        assert bool(one.friction_converged) and one.friction_iterations == 0
    r6 = dyn.inverse_dynamics(m, q[:6].reshape(2, 3, 6), qd[:6].reshape(2, 3, 6), qdd[:6].reshape(2, 3, 6))
    assert r6.normal.shape == (2, 3, 6, 3) and r6.friction_converged.shape == (2, 3)
    assert_allclose(r6.strut_forces.reshape(6, 6), r.strut_forces[:6], rtol=1e-14)
    assert_allclose(dyn.mass_matrix(m, q[:6].reshape(2, 3, 6)).reshape(6, 6, 6), dyn.mass_matrix(m, q[:6]),
                    rtol=1e-14)
    # broadcasting: one pose, many accelerations
    rb = dyn.inverse_dynamics(m, q[0], qd[0], qdd[:4])
    assert rb.strut_forces.shape == (4, 6)
    with pytest.raises(ValueError):
        dyn.inverse_dynamics(m, q[:, :5], qd[:, :5], qdd[:, :5])


# ---------------------------------------------------------------------------
# the friction hook and the friction module
# ---------------------------------------------------------------------------

def test_friction_hook_power_and_paper_form(spin_model):
    """tau_a, tau_b act ON the struts (the platform gets −τ_a), so the drives must
    supply the friction power:  ΔF·l̇ = Δτ·q̇ = −Σ[τ_aᵢ·(ωᵢ − ω) + τ_bᵢ·ωᵢ]
    (the universal moment stays workless; with SS the dropped axial part meets
    ωᵢ ⟂ nᵢ).  For SS also the paper's (107)–(109): Δτ = −J₂⁻ᵀC_f."""
    m = spin_model
    q, qd, qdd = random_states(m, 30, seed=111, vmax=0.5, amax=3.0)
    rng = np.random.default_rng(112)
    tau_a = rng.normal(scale=5.0, size=q.shape[:-1] + (6, 3))
    tau_b = rng.normal(scale=5.0, size=q.shape[:-1] + (6, 3))
    sm = kin.strut_motion(m, q, qd, qdd)
    r0 = dyn.newton_euler(m, sm, q=q)
    r1 = dyn.newton_euler(m, sm, tau_a=tau_a, tau_b=tau_b, q=q)
    dF = r1.strut_forces - r0.strut_forces
    dtau = r1.cartesian_forces - r0.cartesian_forces
    P_fric = (_dot(tau_a, sm.omega_s - sm.omega[..., None, :]) + _dot(tau_b, sm.omega_s)).sum(-1)
    assert np.abs(P_fric).max() > 1.0
    assert_allclose(_dot(dF, sm.ld), -P_fric, rtol=0, atol=1e-10 * np.abs(P_fric).max())
    assert_allclose(_dot(dtau, qd), -P_fric, rtol=0, atol=1e-10 * np.abs(P_fric).max())
    assert_allclose(r1.N - r0.N, -tau_a - tau_b, atol=1e-12)                   # (110)
    if m.layout == 'SS':
        Nf = -tau_b - tau_a                                                     # (110)
        t = np.cross(Nf, sm.n) / sm.l[..., None]
        C_f = np.concatenate((-t.sum(-2), np.cross(t, sm.Ri).sum(-2) - tau_a.sum(-2)), -1)   # (109)
        J2_inv = kin.inverse_jacobian_2(q)
        T_f = -np.einsum('...ji,...j->...i', J2_inv, C_f)                       # (108)
        assert_allclose(dtau, T_f, rtol=0, atol=1e-10 * np.abs(T_f).max())


def test_inverse_dynamics_with_friction():
    """With the shipped μ = 0.1 (friction on by default): converged, the term split
    still sums to τ_m/K_a, the friction term is F − F(friction off) and non-zero."""
    m = make_model('US')
    q, qd, qdd = random_states(m, 8, seed=121, vmax=0.5, amax=2.0)
    r = dyn.inverse_dynamics(m, q, qd, qdd)
    r0 = dyn.inverse_dynamics(m, q, qd, qdd, friction=False)
    assert np.all(r.friction_converged) and np.all(r.friction_iterations >= 1)
    assert_allclose(m.drive.K_a * sum(r.terms.values()), r.motor_torques, rtol=0,
                    atol=1e-12 * np.abs(r.motor_torques).max())
    assert_allclose(r.terms['friction'], r.strut_forces - r0.strut_forces, rtol=0, atol=1e-9)
    assert np.abs(r.terms['friction']).max() > 1e-3
    for key in ('rigid_inertial', 'coriolis', 'gravity'):
        assert_allclose(r.terms[key], r0.terms[key], rtol=1e-14, err_msg=key)
    J_inv = kin.inverse_jacobian(m, q)
    assert_allclose(r.cartesian_forces, np.einsum('...ij,...i->...j', J_inv, r.strut_forces),
                    rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize('layout', LAYOUTS)
def test_friction_one_pose_on_floats_equals_numpy(layout):
    """One pose: the float fixed point equals dynamics.solve_friction on numpy
    (same iteration count, every field, the term split), and a batch equals its
    poses one by one (each state converges on its own)."""
    fr = pytest.importorskip('hexapod_control.friction')
    m = make_model(layout)
    q, qd, qdd = random_states(m, 12, seed=141, vmax=0.5, amax=3.0)
    batch = dyn.inverse_dynamics(m, q, qd, qdd)
    assert batch.friction_tau_a.shape == (12, 6, 3) and batch.friction_tau_b.shape == (12, 6, 3)
    for k in range(12):
        one = dyn.inverse_dynamics(m, q[k], qd[k], qdd[k])
        ref = dyn.solve_friction(m, kin.strut_motion(m, q[k], qd[k], qdd[k]), q=q[k])
        assert bool(one.friction_converged) and one.friction_iterations == ref.iterations
        assert one.friction_iterations == batch.friction_iterations[k]
        for f in REACTION_FIELDS:
            a = getattr(ref.reactions, f)
            assert_allclose(getattr(one, f), a, rtol=0, atol=1e-11 * (1 + np.abs(a).max()), err_msg=f)
            assert_allclose(getattr(batch, f)[k], a, rtol=0, atol=1e-11 * (1 + np.abs(a).max()), err_msg=f)
        assert_allclose(one.friction_tau_a, ref.tau_a, rtol=0, atol=1e-12)
        assert_allclose(one.friction_tau_b, ref.tau_b, rtol=0, atol=1e-12)
        for key in dyn.TERM_KEYS:
            assert_allclose(one.terms[key], batch.terms[key][k], rtol=0, atol=1e-9, err_msg=key)
        assert_allclose(m.drive.K_a * sum(one.terms.values()), one.motor_torques, rtol=0,
                        atol=1e-12 * np.abs(one.motor_torques).max())
    off = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0], friction=False)
    assert off.friction_tau_a is None and off.friction_tau_b is None
    # other friction_kw go the numpy way, same answer
    alt = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0], reactions=None)
    assert_allclose(alt.strut_forces, dyn.inverse_dynamics(m, q[0], qd[0], qdd[0]).strut_forces,
                    rtol=0, atol=1e-9)


@pytest.mark.parametrize('layout', LAYOUTS)
def test_friction_guess_warm_start(layout):
    """A servo loop passing the previous cycle's result back as friction_guess:
    the same forces as a cold solve within the fixed point's tolerance, fewer
    iterations — one pose (float path) and batches; a pair works too, and a
    result without torques (friction off) starts cold."""
    pytest.importorskip('hexapod_control.friction')
    m = make_model(layout)
    q, qd, qdd = random_states(m, 20, seed=151, vmax=0.5, amax=3.0)
    dt = 1e-3
    q0, qd0 = q - dt * qd, qd - dt * qdd                             # one 1 kHz cycle earlier
    its_cold = its_warm = 0
    for k in range(20):
        prev = dyn.inverse_dynamics(m, q0[k], qd0[k], qdd[k])
        cold = dyn.inverse_dynamics(m, q[k], qd[k], qdd[k])
        warm = dyn.inverse_dynamics(m, q[k], qd[k], qdd[k], friction_guess=prev)
        assert bool(warm.friction_converged)
        assert warm.friction_iterations <= cold.friction_iterations
        its_cold += cold.friction_iterations
        its_warm += warm.friction_iterations
        F = cold.strut_forces
        atol = 1e-7 * (1 + np.abs(F).max())
        assert_allclose(warm.strut_forces, F, rtol=0, atol=atol)
        assert_allclose(warm.motor_torques, cold.motor_torques, rtol=0, atol=m.drive.K_a * atol)
        assert_allclose(warm.terms['friction'], cold.terms['friction'], rtol=0, atol=atol)
        pair = dyn.inverse_dynamics(m, q[k], qd[k], qdd[k],
                                    friction_guess=(prev.friction_tau_a, prev.friction_tau_b))
        assert_allclose(pair.strut_forces, warm.strut_forces, rtol=0, atol=1e-12 * (1 + np.abs(F).max()))
        assert pair.friction_iterations == warm.friction_iterations
    assert its_warm < its_cold
    off = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0], friction=False)
    c0 = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0])
    w0 = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0], friction_guess=off)
    assert w0.friction_iterations == c0.friction_iterations
    assert np.array_equal(w0.strut_forces, c0.strut_forces)
    prev = dyn.inverse_dynamics(m, q0, qd0, qdd)
    cold = dyn.inverse_dynamics(m, q, qd, qdd)
    warm = dyn.inverse_dynamics(m, q, qd, qdd, friction_guess=prev)
    assert warm.friction_converged.all()
    assert np.all(warm.friction_iterations <= cold.friction_iterations)
    assert warm.friction_iterations.sum() < cold.friction_iterations.sum()
    assert_allclose(warm.strut_forces, cold.strut_forces, rtol=0,
                    atol=1e-7 * (1 + np.abs(cold.strut_forces).max()))


def test_single_pose_internals(monkeypatch):
    """The result of the single-pose path has every dataclass field (it is built
    without the frozen __init__), equals one built by it, and refuses attribute
    assignment; the 6×6 solve gives np.linalg.solve's answer, and NaN without
    exception or warning when the matrix is exactly singular."""
    import dataclasses
    m = frictionless('US')
    q, qd, qdd = random_states(m, 1, seed=161)
    r = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0])
    names = {f.name for f in dataclasses.fields(dyn.InverseDynamicsResult)}
    assert set(vars(r)) == names
    again = dyn.InverseDynamicsResult(**{k: getattr(r, k) for k in names})
    assert all(getattr(again, k) is getattr(r, k) for k in names)
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.strut_forces = None
    assert dataclasses.replace(r, terms=None).terms is None
    rng = np.random.default_rng(162)
    A = rng.normal(size=(6, 6)) + 4 * np.eye(6)
    b, B = rng.normal(size=6), rng.normal(size=(6, 3))
    assert np.array_equal(dyn._solve_small(A, b.tolist()), np.linalg.solve(A, b))
    assert np.array_equal(dyn._solve_small(A.T, B.tolist()), np.linalg.solve(A.T, B))
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        assert np.all(np.isnan(dyn._solve_small(np.zeros((6, 6)), b.tolist())))
        assert np.array(dyn._solve_small(np.zeros((6, 6)), B.tolist())).shape == (6, 3)
    # without numpy's LAPACK gufuncs (another numpy layout): np.linalg.solve, same answers
    from hexapod_control import _linalg
    monkeypatch.setattr(_linalg, '_gesv', None)
    monkeypatch.setattr(_linalg, '_gesv1', None)
    assert np.array_equal(dyn._solve_small(A, b.tolist()), np.linalg.solve(A, b))
    assert np.all(np.isnan(dyn._solve_small(np.zeros((6, 6)), B.tolist())))
    one = dyn.inverse_dynamics(m, q[0], qd[0], qdd[0])
    assert_allclose(one.strut_forces, r.strut_forces, rtol=1e-13)
