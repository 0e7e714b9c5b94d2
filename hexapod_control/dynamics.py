"""Inverse and forward-dynamics forms of the Stewart platform (docs/equations.md §6–8), numpy only.

Every function takes leading batch dimensions: ``q: (..., 6)`` gives results
of shape ``(..., 6)``, ``(..., 6, 3)`` or ``(..., 6, 6)``.  Frames: every
vector is in W unless stated otherwise; q = [X, Y, Z, φ, θ, ψ] (m, rad).

Two implementations of the same Newton-Euler solve (51)–(75):

* :func:`newton_euler` works from a :class:`~hexapod_control.kinematics.StrutMotion`
  and follows the paper equation by equation.  It is the reference, and the
  entry point of the friction iteration (``tau_a``, ``tau_b``, (110)).
* :func:`inverse_dynamics` (without friction) uses a fused kinematics +
  dynamics path, written once in component form and run either on Python
  floats (single pose: cheaper than numpy calls on 6-vectors) or on
  structure-of-arrays chunks (batches, in cache).  It uses exact simplifications of
  (51)–(61) that need no strut angular velocity: a₁ = (l − l₁)n̈ + 2l̇ṅ + l̈n,
  Nᵢ = nᵢ × (m₁(l − l₁)(a₁ − G) + m₂l₂(a₂ − G) + Ī_nn n̈) + Ī_aa(ṡn + sṅ),
  with s = ωᵢ·nᵢ the strut spin.  The tests hold it to :func:`newton_euler`.

τ, the generalized ("Cartesian") force, is conjugate to q: τ·q̇ = F·l̇ with
F the actuator forces, so τ = J⁻ᵀF = (J⁻¹)ᵀF (74) — no inverse of J⁻¹ needed.
Its last three entries are torques about the Euler-angle axes (N·m).

The mass matrix :func:`mass_matrix` is assembled directly from the kinetic
energy (derivation in its docstring), :func:`mass_matrix_columns` is the
paper's column-by-column construction from Newton-Euler; they must agree.

Friction (§10): the Newton-Euler solution is affine in the friction torques
(110), (109), so the fixed point of ``friction`` re-evaluates only the
torque-linear part (:class:`FrictionResponse`; per strut on floats for one
pose), starting from the fused frictionless solution; every state of a batch
iterates until it has converged itself.  ``friction_guess=`` starts from the
torques of a previous call (``InverseDynamicsResult.friction_tau_a/_b``).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np

from . import friction as fr
from . import kinematics as kin
from ._linalg import cross as _cross, solve_one_list as _solve_small
from .model import HexapodModel

__all__ = [
    'SINGULAR_TOL', 'Reactions', 'InverseDynamicsResult', 'TERM_KEYS', 'newton_euler',
    'inverse_dynamics', 'mass_matrix', 'mass_matrix_columns', 'bias_forces', 'gravity_forces',
    'joint_space_dynamics', 'drive_joint_space', 'drive_cartesian', 'FrictionResponse',
    'solve_friction',
]

SINGULAR_TOL = 1e-9            # |cᵢ·nᵢ| below this: universal joint singular (60)
TERM_KEYS = ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity', 'friction')
_CHUNK = 2048                  # batch chunk: keeps the (6, chunk) temporaries in cache
_NONE6 = (None,) * 6

def _dot(a, b):
    return np.einsum('...k,...k->...', a, b)


# ---------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Reactions:
    """Newton-Euler solution (51)–(75), (110), (111); batch shape ``...``.  W frame, SI.

    strut_forces : (..., 6) fᵢ (70), axial force of the drive (screw on nut)
        pushing part 1 out along +nᵢ [N].
    cartesian_forces : (..., 6) τ = J⁻ᵀF (74), conjugate to q [N, N, N, N·m, N·m, N·m].
    axial : (..., 6) fᵢᵃ (68), axial force of the platform on strut i [N].
    normal : (..., 6, 3) Fᵢⁿ (61), normal force of the platform on strut i [N].
    universal_moments : (..., 6) mᵢ (60), the universal joint moment is mᵢcᵢ [N·m];
        0 for spherical-spherical struts.
    N : (..., 6, 3) Nᵢ (57) plus the friction moment N_fᵢ (110) when given [N·m].
    a1, a2 : (..., 6, 3) centre-of-mass accelerations of parts 1, 2 (51), (52) [m/s²].
    reaction_a : (..., 6, 3) Fᵢⁿ + fᵢᵃnᵢ, force of the platform on strut i at aᵢ [N].
    reaction_b : (..., 6, 3) (111), force of the base on strut i at bᵢ [N].
    singular : (..., 6) bool, universal joint singular (|cᵢ·nᵢ| < SINGULAR_TOL).
        Where set, mᵢ, Nᵢ, Fᵢⁿ, a₁, a₂ of that strut and every platform-coupled
        result of that pose (f, fᵃ, τ, both reactions) are NaN.  (An exactly
        singular J₁⁻¹, a configuration singularity, also gives NaN, unflagged:
        see ``kinematics.pose_margins``.)
    """
    strut_forces: np.ndarray
    cartesian_forces: np.ndarray
    axial: np.ndarray
    normal: np.ndarray
    universal_moments: np.ndarray
    N: np.ndarray
    a1: np.ndarray
    a2: np.ndarray
    reaction_a: np.ndarray
    reaction_b: np.ndarray
    singular: np.ndarray


_REACTION_FIELDS = tuple(f.name for f in dataclasses.fields(Reactions))


@dataclass(frozen=True)
class InverseDynamicsResult(Reactions):
    """:class:`Reactions` plus the drive side (82) and the term split (78)–(81).

    ld, ldd : (..., 6) strut rates l̇ [m/s] and accelerations l̈ [m/s²].
    motor_torques : (..., 6) τ_m = M_a l̈ + V_a l̇ + K_a F (82) [N·m].
    terms : dict of (..., 6) [N], motor-side joint force contributions
        (motor torque / K_a, "equivalent force at the nut"), keys TERM_KEYS:
        'rigid_inertial' JᵀMJ l̈ = M_j l̈ (78), 'actuator_inertial' M_a l̈ / K_a,
        'coriolis' N_j (80), 'damping' V_a l̇ / K_a, 'gravity' G_j (81),
        'friction' JᵀT_f (107) (zeros without friction).  Their sum is
        motor_torques / K_a.  None when not requested.
    friction_converged : (...) bool (True without friction).
    friction_iterations : (...) int (0 without friction).
    friction_tau_a, friction_tau_b : (..., 6, 3) the converged friction torques
        on strut i at aᵢ and bᵢ [N·m] in W (zero at a universal joint end), None
        without friction.  Pass the result (or the pair) back as
        ``friction_guess=`` at the next, nearby state to start from them.
    """
    ld: np.ndarray = None
    ldd: np.ndarray = None
    motor_torques: np.ndarray = None
    terms: dict | None = None
    friction_converged: np.ndarray = None
    friction_iterations: np.ndarray = None
    friction_tau_a: np.ndarray | None = None
    friction_tau_b: np.ndarray | None = None


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------

def _gravity(model, gravity):
    """gravity argument -> (3,) in W [m/s²]: None/True model's, False zeros, else the vector."""
    if gravity is None or gravity is True:
        return np.asarray(model.gravity, dtype=float)
    if gravity is False:
        return np.zeros(3)
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,):
        raise ValueError(f'gravity must be a bool or have shape (3,), got {g.shape}')
    return g


def _solve(A, b):
    """np.linalg.solve(A, b) (b (..., 6) or (..., 6, k)); an exactly singular
    matrix gives NaN for that element instead of raising."""
    vec = b.ndim == A.ndim - 1
    bb = b[..., None] if vec else b
    try:
        x = np.linalg.solve(A, bb)
    except np.linalg.LinAlgError:
        Af = A.reshape((-1,) + A.shape[-2:])
        bf = np.broadcast_to(bb, A.shape[:-2] + bb.shape[-2:]).reshape((-1,) + bb.shape[-2:])
        x = np.full(bf.shape, np.nan)
        for k in range(Af.shape[0]):
            try:
                x[k] = np.linalg.solve(Af[k], bf[k])
            except np.linalg.LinAlgError:
                pass
        x = x.reshape(A.shape[:-2] + bb.shape[-2:])
    return x[..., 0] if vec else x


def _E_from_R(R):
    """E(φ, θ) (4) from W_R_P on the working branch θ ≤ 0 (used only when
    :func:`newton_euler` is not given q)."""
    e = kin.euler_zxz_from_rotation(R)
    return kin.euler_rate_matrix(e)


@functools.lru_cache(maxsize=64)
def _consts(model: HexapodModel):
    """Per-model constants of the fused path (the model is immutable)."""
    p1, p2 = model.strut.moving_part, model.strut.fixed_part
    u = model.joints.universal_axes
    dr = model.drive
    return dict(
        layout=model.layout, M_a=dr.M_a, V_a=dr.V_a, K_a=dr.K_a,
        m1=p1.mass, l1=p1.com_distance, m2=p2.mass, l2=p2.com_distance,
        Iaa=p1.inertia_axial + p2.inertia_axial, Inn=p1.inertia_normal + p2.inertia_normal,
        mp=model.platform.mass, rP=tuple(model.platform.center_of_mass.tolist()),
        IP=tuple(tuple(r) for r in model.platform.inertia.tolist()),
        Pa=[tuple(r) for r in model.platform_points.tolist()],
        B=[tuple(r) for r in model.base_points.tolist()],
        U=None if u is None else [tuple(r) for r in u.tolist()],
        # (6, 1) columns for the batched path
        Pa_c=tuple(model.platform_points[:, k:k + 1].copy() for k in range(3)),
        B_c=tuple(model.base_points[:, k:k + 1].copy() for k in range(3)),
        U_c=None if u is None else tuple(u[:, k:k + 1].copy() for k in range(3)),
    )


def _guard(rho, tol):
    """(ρ or 1 where singular, singular flag) for a float or an array."""
    if isinstance(rho, float):
        return (rho, False) if rho >= tol else (1.0, True)
    sing = ~(rho >= tol)
    return np.where(sing, 1.0, rho), sing


# ---------------------------------------------------------------------------
# the reference: Newton-Euler from a StrutMotion, equation by equation
# ---------------------------------------------------------------------------

def newton_euler(model: HexapodModel, sm: kin.StrutMotion, gravity=None, tau_a=None, tau_b=None,
                 q=None) -> Reactions:
    """Newton-Euler inverse dynamics (51)–(75) from the motion ``sm``.

    Parameters
    ----------
    model : HexapodModel
    sm : StrutMotion from :func:`kinematics.strut_motion` (batch shape ``...``).
    gravity : None (model.gravity), bool, or (3,) in W [m/s²]; zeros give the
        pure inertial forces (used to build M).
    tau_a, tau_b : (..., 6, 3) in W [N·m] or None: friction torques acting ON
        strut i at its platform joint aᵢ and its base joint bᵢ.  They enter
        as N_fᵢ = −τ_bᵢ − τ_aᵢ added to Nᵢ (110); the platform receives −τ_aᵢ,
        so −Σ τ_aᵢ is added to the moment block of C (69), (109).  With
        spherical joints at both ends the axial component of N_fᵢ is balanced
        by nothing (mᵢ = 0): it is dropped, as in the paper (§10 Note).
    q : (..., 6) or None.  Only τ needs it, through E(φ, θ) (74): StrutMotion
        does not carry the Euler angles, and E is not a function of W_R_P.
        None: the angles are recovered from sm.R on the working branch θ ≤ 0.

    Returns
    -------
    Reactions (all in W).
    """
    g = _gravity(model, gravity)
    p1, p2 = model.strut.moving_part, model.strut.fixed_part
    m1, l1, m2, l2 = p1.mass, p1.com_distance, p2.mass, p2.com_distance
    I_aa = p1.inertia_axial + p2.inertia_axial
    I_nn = p1.inertia_normal + p2.inertia_normal
    n, l, ld, ldd = sm.n, sm.l, sm.ld, sm.ldd
    w, al = sm.omega_s, sm.alpha_s
    e1 = (l - l1)[..., None]                                          # lᵢ − l₁
    wn = _cross(w, n)
    wwn = _cross(w, wn)
    an = _cross(al, n)
    a1 = e1 * (wwn + an) + 2.0 * ld[..., None] * wn + ldd[..., None] * n   # (51)
    a2 = l2 * (wwn + an)                                              # (52)
    nG = _cross(n, np.broadcast_to(g, n.shape))
    Ial = I_aa * _dot(al, n)[..., None] * n + I_nn * _cross(n, an)    # (58)
    gyro = -(I_aa - I_nn) * _dot(w, n)[..., None] * _cross(n, w)      # (59)
    N = (-m1 * e1 * nG - m2 * l2 * nG + Ial + gyro
         + m1 * e1 * _cross(n, a1) + m2 * l2 * _cross(n, a2))         # (57)
    if tau_a is not None:
        N = N - tau_a                                                 # (110) N_f = −τ_b − τ_a
    if tau_b is not None:
        N = N - tau_b
    Nxn = _cross(N, n)
    if model.layout == 'SS':
        m = np.zeros(l.shape)                                         # (60) no moment
        singular = np.zeros(l.shape, bool)
        Fn = Nxn / l[..., None]                                       # (61)
        M = None
    else:
        cn = sm.c_dot_n
        singular = ~(np.abs(cn) >= SINGULAR_TOL)
        m = np.where(singular, np.nan, _dot(N, n) / np.where(singular, 1.0, cn))   # (60)
        Fn = (Nxn - m[..., None] * _cross(sm.c, n)) / l[..., None]    # (61)
        M = m[..., None] * sm.c                                       # (54) Mᵢ = mᵢcᵢ
    # platform (63)–(69)
    R, omega, alpha = sm.R, sm.omega, sm.alpha
    mp = model.platform.mass
    rbar = np.einsum('...ij,j->...i', R, model.platform.center_of_mass)            # (66)
    Ip = R @ model.platform.inertia @ np.swapaxes(R, -1, -2)                        # (67)
    xg = sm.xdd + _cross(alpha, rbar) + _cross(omega, _cross(omega, rbar))        # (65)
    Ipa = np.einsum('...ij,...j->...i', Ip, alpha)
    Ipw = np.einsum('...ij,...j->...i', Ip, omega)
    C_f = mp * g - mp * xg - Fn.sum(-2)                                             # (69) force
    C_m = (mp * _cross(rbar, np.broadcast_to(g, rbar.shape)) - mp * _cross(rbar, xg) - Ipa
           - _cross(omega, Ipw) - _cross(sm.Ri, Fn).sum(-2))                        # (69) moment
    if M is not None and model.joints.platform == 'universal':
        C_m = C_m - M.sum(-2)                                         # Mᵢ acts on the platform
    if tau_a is not None:
        C_m = C_m - np.asarray(tau_a).sum(-2)                         # (109) platform gets −τ_a
    C = np.concatenate((C_f, C_m), axis=-1)
    J1_inv = np.concatenate((n, _cross(sm.Ri, n)), axis=-1)          # (14)
    fa = _solve(np.swapaxes(J1_inv, -1, -2), C)                       # (68) (J₁⁻¹)ᵀ fᵃ = C
    gn = _dot(np.broadcast_to(g, n.shape), n)
    f = m1 * _dot(a1, n) - fa - m1 * gn                               # (70)
    E = kin.euler_rate_matrix(np.asarray(q, dtype=float)[..., 3:]) if q is not None else _E_from_R(R)
    t1 = np.einsum('...ik,...i->...k', J1_inv, f)                     # J₁⁻ᵀ F
    tau = np.concatenate((t1[..., :3], np.einsum('...ji,...j->...i', E, t1[..., 3:])), -1)  # (74) J₂⁻ᵀJ₁⁻ᵀF
    Fa = fa[..., None] * n                                            # (62)
    Ra = Fn + Fa
    Rb = m1 * a1 + m2 * a2 - Fn - Fa - (m1 + m2) * g                  # (111)
    if np.any(singular):                                              # report, never divide through
        bad = np.any(singular, -1)
        for arr in (f, fa, tau, Ra, Rb):
            arr[bad] = np.nan
        for arr in (N, a1, a2, Fn):
            arr[singular] = np.nan
    return Reactions(strut_forces=f, cartesian_forces=tau, axial=fa, normal=Fn, universal_moments=m,
                     N=N, a1=a1, a2=a2, reaction_a=Ra, reaction_b=Rb, singular=singular)


# ---------------------------------------------------------------------------
# friction torques: the linear response of the Newton-Euler solution
# ---------------------------------------------------------------------------

class FrictionResponse:
    """The Newton-Euler solution (51)–(75) with friction torques τ_a, τ_b (110),
    (109) as the frictionless one plus a part linear in the torques (numpy, batch):

        ΔNᵢ = −τ_aᵢ − τ_bᵢ,  Δmᵢ = ΔNᵢ·nᵢ/(cᵢ·nᵢ) (0 for SS),
        ΔFⁿᵢ = ((ΔNᵢ − Δmᵢcᵢ) × nᵢ)/lᵢ,
        ΔC = −[ΣΔFⁿᵢ; ΣRᵢ × ΔFⁿᵢ + ΣΔmᵢcᵢ (platform universal) + Στ_aᵢ],
        Δfᵃ = (J₁⁻¹)⁻ᵀΔC,  Δf = −Δfᵃ,  ΔR_a = ΔFⁿ + Δfᵃn = −ΔR_b.

    It is what :func:`newton_euler` computes with ``tau_a``/``tau_b`` (the tests
    hold the two together), without redoing the torque-free part: the friction
    fixed point evaluates only this, on the states that have not converged.
    ``react0`` is the frictionless solution at ``sm``; everything is flattened
    to (B, 6, ...) with B the product of the batch shape.
    """

    def __init__(self, model, shape, n, l, Ri, c, icn, react0, R=None):
        """n, Ri, c (..., 6, 3), l, icn = 1/(cᵢ·nᵢ) (NaN where singular) (..., 6);
        c, icn None for SS; R (..., 3, 3) only for τ without q."""
        self.shape = shape
        B = int(np.prod(shape, dtype=int))
        self.B = B
        flat = lambda a, *t: np.asarray(a, dtype=float).reshape((B,) + t)  # noqa: E731
        self.n, self.l, self.Ri = flat(n, 6, 3), flat(l, 6), flat(Ri, 6, 3)
        self.R = None if R is None else flat(R, 3, 3)
        self.platform_universal = model.joints.platform == 'universal'
        if model.layout != 'SS':
            self.c, self.icn = flat(c, 6, 3), flat(icn, 6)
        else:
            self.c = self.icn = None
        J1T = np.empty((B, 6, 6))
        J1T[:, :3, :] = np.swapaxes(self.n, 1, 2)                      # (J₁⁻¹)ᵀ (14)
        J1T[:, 3:, :] = np.swapaxes(_cross(self.Ri, self.n), 1, 2)
        self.J1T = J1T
        self._J1T_inv = None
        self._cache = {}
        r = react0
        self.F0 = flat(r.strut_forces, 6)
        self.fa0 = flat(r.axial, 6)
        self.Fn0 = flat(r.normal, 6, 3)
        self.m0 = flat(r.universal_moments, 6)
        self.N0 = flat(r.N, 6, 3)
        self.Ra0 = flat(r.reaction_a, 6, 3)
        self.Rb0 = flat(r.reaction_b, 6, 3)
        self.tau0 = flat(r.cartesian_forces, 6)
        self.react0 = r

    @classmethod
    def from_motion(cls, model, sm, react0):
        """From a :class:`~hexapod_control.kinematics.StrutMotion`."""
        c = icn = None
        if model.layout != 'SS':
            cn = np.asarray(sm.c_dot_n, dtype=float)
            sing = ~(np.abs(cn) >= SINGULAR_TOL)
            c, icn = sm.c, np.where(sing, np.nan, 1.0 / np.where(sing, 1.0, cn))
        return cls(model, sm.l.shape[:-1], sm.n, sm.l, sm.Ri, c, icn, react0, R=sm.R)

    def _inv(self):
        if self._J1T_inv is None:                                     # (J₁⁻¹)⁻ᵀ, NaN if singular
            self._J1T_inv = _solve(self.J1T, np.broadcast_to(np.eye(6), self.J1T.shape))
        return self._J1T_inv

    def _comps(self, name, idx):
        """Contiguous (k, 6) components of a stored (B, 6, 3) array at ``idx``."""
        comps = self._cache.get(name)
        if comps is None:
            a = getattr(self, name)
            comps = self._cache[name] = tuple(np.ascontiguousarray(a[..., j]) for j in range(3))
        return comps if isinstance(idx, slice) else tuple(x[idx] for x in comps)

    def delta(self, tau_a, tau_b, idx=slice(None)):
        """(ΔN, Δm, ΔFⁿ, Δfᵃ) of the states ``idx`` for the torques (k, 6, 3) (None: zero),
        in components ((k, 6) arrays: no strided (..., 3) arithmetic)."""
        nx, ny, nz = self._comps('n', idx)
        Rx, Ry, Rz = self._comps('Ri', idx)
        l = self.l[idx]
        t = tau_b if tau_a is None else (tau_a if tau_b is None else tau_a + tau_b)
        dNx, dNy, dNz = -t[..., 0], -t[..., 1], -t[..., 2]                    # (110)
        if self.c is None:
            dm = np.zeros(l.shape)
            Kx, Ky, Kz = dNx, dNy, dNz
        else:
            cx, cy, cz = self._comps('c', idx)
            dm = (dNx * nx + dNy * ny + dNz * nz) * self.icn[idx]             # (60)
            Kx, Ky, Kz = dNx - dm * cx, dNy - dm * cy, dNz - dm * cz
        Fx, Fy, Fz = (Ky * nz - Kz * ny) / l, (Kz * nx - Kx * nz) / l, (Kx * ny - Ky * nx) / l  # (61)
        dC = np.empty(l.shape[:-1] + (6,))
        dC[:, 0], dC[:, 1], dC[:, 2] = -Fx.sum(1), -Fy.sum(1), -Fz.sum(1)    # (69)
        mx, my, mz = Ry * Fz - Rz * Fy, Rz * Fx - Rx * Fz, Rx * Fy - Ry * Fx
        if self.c is not None and self.platform_universal:
            mx, my, mz = mx + dm * cx, my + dm * cy, mz + dm * cz
        if tau_a is not None:                                                 # (109)
            mx, my, mz = mx + tau_a[..., 0], my + tau_a[..., 1], mz + tau_a[..., 2]
        dC[:, 3], dC[:, 4], dC[:, 5] = -mx.sum(1), -my.sum(1), -mz.sum(1)
        dfa = np.einsum('...ij,...j->...i', self._inv()[idx], dC)            # (68)
        dN = np.stack((dNx, dNy, dNz), -1)
        dFn = np.stack((Fx, Fy, Fz), -1)
        return dN, dm, dFn, dfa

    def forces(self, tau_a, tau_b, idx=slice(None)):
        """(f (k, 6), R_a (k, 6, 3), R_b (k, 6, 3)) of the states ``idx`` with the torques."""
        _, _, dFn, dfa = self.delta(tau_a, tau_b, idx)
        dRa = dFn + dfa[..., None] * self.n[idx]                       # (62)
        return self.F0[idx] - dfa, self.Ra0[idx] + dRa, self.Rb0[idx] - dRa   # (70), (111)

    def reactions(self, tau_a, tau_b, q=None):
        """:class:`Reactions` of every state with the torques (B, 6, 3), batch shape restored."""
        dN, dm, dFn, dfa = self.delta(tau_a, tau_b)
        dRa = dFn + dfa[..., None] * self.n
        t1 = np.einsum('bik,bi->bk', np.swapaxes(self.J1T, 1, 2), -dfa)  # J₁⁻ᵀΔf
        if q is not None:
            E = kin.euler_rate_matrix(np.broadcast_to(np.asarray(q, dtype=float),
                                                      self.shape + (6,)).reshape(self.B, 6)[:, 3:])
        else:
            E = _E_from_R(self.R)
        dtau = np.concatenate((t1[:, :3], np.einsum('bji,bj->bi', E, t1[:, 3:])), -1)   # (74)
        sh = self.shape
        r = self.react0
        return Reactions(strut_forces=(self.F0 - dfa).reshape(sh + (6,)),
                         cartesian_forces=(self.tau0 + dtau).reshape(sh + (6,)),
                         axial=(self.fa0 + dfa).reshape(sh + (6,)),
                         normal=(self.Fn0 + dFn).reshape(sh + (6, 3)),
                         universal_moments=(self.m0 + dm).reshape(sh + (6,)),
                         N=(self.N0 + dN).reshape(sh + (6, 3)), a1=r.a1, a2=r.a2,
                         reaction_a=(self.Ra0 + dRa).reshape(sh + (6, 3)),
                         reaction_b=(self.Rb0 - dRa).reshape(sh + (6, 3)), singular=r.singular)


def solve_friction(model, sm, tol=1e-8, max_iter=50, omega_eps=fr.OMEGA_EPS, gravity=None,
                   reactions=None, tau_guess=None, q=None) -> fr.FrictionResult:
    """Fixed-point iteration of §10: frictionless reactions → torques →
    reactions … until the strut forces change by less than ``tol`` [N]
    (relative to 1 + |f|).  Non-convergence is reported in ``converged``,
    not raised.  sm : kinematics.StrutMotion at (q, q̇, q̈), batch shape ``...``.

    Each state of a batch iterates until it has converged itself (the result
    of a state does not depend on the rest of the batch), and only the
    torque-dependent part of Newton-Euler is re-evaluated
    (:class:`FrictionResponse`); the iteration itself is ``friction.fixed_point``.

    gravity : as for :func:`newton_euler` (only for the frictionless solve).
    reactions : the frictionless :class:`Reactions` at ``sm`` when already
        known (skips that solve).
    tau_guess : None or (tau_a, tau_b), (..., 6, 3) [N·m] in W, broadcastable
        (e.g. the result of the previous servo cycle): the iteration starts from
        the reactions with these torques instead of the frictionless ones, and
        needs fewer updates when they are close.  The fixed point is the same
        within ``tol``.  (Torques at universal joint ends are ignored.)
    q : (..., 6) or None, only for the Cartesian forces (E(φ, θ) (74), as in
        :func:`newton_euler`).
    """
    react0 = newton_euler(model, sm, gravity=gravity, q=q) if reactions is None else reactions
    lin = FrictionResponse.from_motion(model, sm, react0)
    return fr.fixed_point(model, lin, sm.omega_s, sm.omega, tol=tol, max_iter=max_iter,
                       omega_eps=omega_eps, tau_guess=tau_guess, q=q)


# ---------------------------------------------------------------------------
# the fused path, written once in component form for floats and arrays
# ---------------------------------------------------------------------------
# A "platform" tuple P holds, per pose: R (9 entries), x, ẋ, ẍ, ω, α (3 each),
# c/s of φ and θ.  Per-strut quantities are floats (single pose, one call per
# strut) or (6, chunk) arrays (batch, one call for all struts).

def _platform(cf, sf, ct, st, cp, sp, q, qd, qdd):
    """(3)–(5): R, ω, α from the Euler angles' cosines/sines and rates."""
    ctsp, ctcp = ct * sp, ct * cp
    R = (cf * cp - ctsp * sf, -cf * sp - ctcp * sf, sf * st,                  # (3)
         cp * sf + cf * ctsp, cf * ctcp - sf * sp, -cf * st,
         st * sp, cp * st, ct)
    fd, td, pd = qd[3], qd[4], qd[5]
    e3 = (sf * st, -cf * st, ct)                                              # E columns (4)
    w = (cf * td + e3[0] * pd, sf * td + e3[1] * pd, fd + e3[2] * pd)        # (4)
    return R, w, e3, _alpha(cf, sf, ct, st, e3, qd, qdd)


def _alpha(cf, sf, ct, st, e3, qd, qdd):
    """(5) α = E ë + Ė ė."""
    fd, td, pd = qd[3], qd[4], qd[5]
    fdd, tdd, pdd = qdd[3], qdd[4], qdd[5]
    return (cf * tdd + e3[0] * pdd - fd * sf * td + (fd * cf * st + td * sf * ct) * pd,
            sf * tdd + e3[1] * pdd + fd * cf * td + (fd * sf * st - td * cf * ct) * pd,
            fdd + e3[2] * pdd - td * st * pd)


def _strut_kin(K, R, q, qd, qdd, w, al, Pa, b, u):
    """Per-strut kinematics (6)–(20), (37)–(48) in component form.

    Returns (Ri, n, l, il, ld, nd, ldd, ndd, s, sd, c, mu, v, cn_inv, singular)
    with vectors as 3-tuples; s, sd the spin ωᵢ·nᵢ and its rate.
    """
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    px, py, pz = Pa
    Rx = R00 * px + R01 * py + R02 * pz                                       # Rᵢ = W_R_P ᴾaᵢ
    Ry = R10 * px + R11 * py + R12 * pz
    Rz = R20 * px + R21 * py + R22 * pz
    Lx = q[0] + Rx - b[0]                                                     # (6), (7)
    Ly = q[1] + Ry - b[1]
    Lz = q[2] + Rz - b[2]
    l = (Lx * Lx + Ly * Ly + Lz * Lz) ** 0.5                                 # (8)
    il = 1.0 / l
    nx, ny, nz = Lx * il, Ly * il, Lz * il                                    # (9)
    wx, wy, wz = w
    ax, ay, az = al
    wRx, wRy, wRz = wy * Rz - wz * Ry, wz * Rx - wx * Rz, wx * Ry - wy * Rx
    adx, ady, adz = qd[0] + wRx, qd[1] + wRy, qd[2] + wRz                     # (10)
    ld = adx * nx + ady * ny + adz * nz                                       # (11)
    ndx, ndy, ndz = (adx - ld * nx) * il, (ady - ld * ny) * il, (adz - ld * nz) * il   # (20)
    addx = qdd[0] + (ay * Rz - az * Ry) + (wy * wRz - wz * wRy)               # (17)
    addy = qdd[1] + (az * Rx - ax * Rz) + (wz * wRx - wx * wRz)
    addz = qdd[2] + (ax * Ry - ay * Rx) + (wx * wRy - wy * wRx)
    ldd = addx * nx + addy * ny + addz * nz + adx * ndx + ady * ndy + adz * ndz   # (18)
    tl = 2.0 * ld
    nddx = (addx - ldd * nx - tl * ndx) * il                                  # n̈ from L̈ = (l n)¨
    nddy = (addy - ldd * ny - tl * ndy) * il
    nddz = (addz - ldd * nz - tl * ndz) * il
    n, nd, ndd = (nx, ny, nz), (ndx, ndy, ndz), (nddx, nddy, nddz)
    if K['layout'] == 'SS':                                                   # (49), (50): no spin
        return (Rx, Ry, Rz), n, l, il, ld, nd, ldd, ndd, 0.0, 0.0, None, None, None, None, False
    ux, uy, uz = u
    if K['layout'] == 'SU':                                                   # u fixed in P
        ux, uy, uz = (R00 * ux + R01 * uy + R02 * uz, R10 * ux + R11 * uy + R12 * uz,
                      R20 * ux + R21 * uy + R22 * uz)
    vx, vy, vz = uy * nz - uz * ny, uz * nx - ux * nz, ux * ny - uy * nx      # uᵢ × nᵢ
    rho, sing = _guard((vx * vx + vy * vy + vz * vz) ** 0.5, SINGULAR_TOL)     # |uᵢ × nᵢ| = −cᵢ·nᵢ
    ir = 1.0 / rho
    vx, vy, vz = vx * ir, vy * ir, vz * ir                                    # (37)
    mu = ux * nx + uy * ny + uz * nz
    cx, cy, cz = (mu * ux - nx) * ir, (mu * uy - ny) * ir, (mu * uz - nz) * ir  # (41) c = u × v
    icn = -ir                                                                 # 1 / (cᵢ·nᵢ)
    # spin from the joint constraint ωᵢ·cᵢ = κ·cᵢ (κ = 0 at the base (38), ω at the
    # platform (47)); (nᵢ × ṅᵢ)·cᵢ = ṅᵢ·(cᵢ × nᵢ) = μ ṅᵢ·vᵢ
    ndv = ndx * vx + ndy * vy + ndz * vz
    nddv = nddx * vx + nddy * vy + nddz * vz
    ndc = ndx * cx + ndy * cy + ndz * cz
    if K['layout'] == 'US':
        s = -mu * ndv * icn
        mud = ux * ndx + uy * ndy + uz * ndz                                  # μ̇ (u̇ = 0)
        k = mu * mud * ir
        cdx, cdy, cdz = (mud * ux - ndx + k * cx) * ir, (mud * uy - ndy + k * cy) * ir, \
            (mud * uz - ndz + k * cz) * ir                                    # ċ
        rhs = 0.0
        kx = ky = kz = 0.0
    else:
        s = (wx * cx + wy * cy + wz * cz - mu * ndv) * icn
        udx, udy, udz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux   # u̇ = ω × u
        mud = udx * nx + udy * ny + udz * nz + ux * ndx + uy * ndy + uz * ndz
        k = mu * mud * ir
        cdx = (mud * ux + mu * udx - ndx + k * cx) * ir
        cdy = (mud * uy + mu * udy - ndy + k * cy) * ir
        cdz = (mud * uz + mu * udz - ndz + k * cz) * ir
        rhs = ax * cx + ay * cy + az * cz                                     # κ̇·c = α·c
        kx, ky, kz = wx, wy, wz
    wsx = ny * ndz - nz * ndy + s * nx                                        # ωᵢ = nᵢ × ṅᵢ + s nᵢ
    wsy = nz * ndx - nx * ndz + s * ny
    wsz = nx * ndy - ny * ndx + s * nz
    sd = (rhs + (kx - wsx) * cdx + (ky - wsy) * cdy + (kz - wsz) * cdz
          - mu * nddv - s * ndc) * icn                                        # d/dt(ωᵢ·cᵢ = κ·cᵢ)
    return ((Rx, Ry, Rz), n, l, il, ld, nd, ldd, ndd, s, sd, (cx, cy, cz), mu, (vx, vy, vz),
            icn, sing)


def _strut_acc0(K, xdd, al, Ri, n, il, c, mu, v, icn):
    """Acceleration kinematics at zero velocity (17), (18), (43)/(48): (ldd, ndd, sd)."""
    Rx, Ry, Rz = Ri
    nx, ny, nz = n
    ax, ay, az = al
    addx = xdd[0] + (ay * Rz - az * Ry)
    addy = xdd[1] + (az * Rx - ax * Rz)
    addz = xdd[2] + (ax * Ry - ay * Rx)
    ldd = addx * nx + addy * ny + addz * nz
    ndd = ((addx - ldd * nx) * il, (addy - ldd * ny) * il, (addz - ldd * nz) * il)
    if K['layout'] == 'SS':
        return ldd, ndd, 0.0
    nddv = ndd[0] * v[0] + ndd[1] * v[1] + ndd[2] * v[2]
    rhs = 0.0 if K['layout'] == 'US' else ax * c[0] + ay * c[1] + az * c[2]
    return ldd, ndd, (rhs - mu * nddv) * icn


def _strut_ne(K, g, n, l, il, ld, nd, ldd, ndd, s, sd, c, icn, Ri, vel, acc):
    """Per-strut Newton-Euler (51)–(62), (70): returns
    (f_part m₁(a₁ − G)·n, Fⁿ, Rᵢ × Fⁿ, m, N, a1, a2), vectors as 3-tuples.

    vel False: zero velocities (ld, nd, s unused); acc False: zero accelerations;
    g None: no gravity.
    """
    m1, m2, l2, Iaa, Inn = K['m1'], K['m2'], K['l2'], K['Iaa'], K['Inn']
    nx, ny, nz = n
    e1 = l - K['l1']                                                          # lᵢ − l₁
    if acc:
        nddx, nddy, nddz = ndd
        a1x, a1y, a1z = e1 * nddx + ldd * nx, e1 * nddy + ldd * ny, e1 * nddz + ldd * nz
        if vel:                                                               # (51)
            tl = 2.0 * ld
            a1x, a1y, a1z = a1x + tl * nd[0], a1y + tl * nd[1], a1z + tl * nd[2]
        a2x, a2y, a2z = l2 * nddx, l2 * nddy, l2 * nddz                       # (52)
    else:
        a1x = a1y = a1z = a2x = a2y = a2z = 0.0
    if g is not None:
        gx, gy, gz = g
        b1x, b1y, b1z = a1x - gx, a1y - gy, a1z - gz                          # a₁ − G
        b2x, b2y, b2z = a2x - gx, a2y - gy, a2z - gz
    else:
        b1x, b1y, b1z, b2x, b2y, b2z = a1x, a1y, a1z, a2x, a2y, a2z
    k1, k2 = m1 * e1, m2 * l2
    Xx, Xy, Xz = k1 * b1x + k2 * b2x, k1 * b1y + k2 * b2y, k1 * b1z + k2 * b2z
    if acc:
        Xx, Xy, Xz = Xx + Inn * nddx, Xy + Inn * nddy, Xz + Inn * nddz        # (58) normal part
    Nx, Ny, Nz = ny * Xz - nz * Xy, nz * Xx - nx * Xz, nx * Xy - ny * Xx      # (57) n × (...)
    if c is not None:
        if acc:                                                               # (58), (59) spin
            Nx, Ny, Nz = Nx + Iaa * sd * nx, Ny + Iaa * sd * ny, Nz + Iaa * sd * nz
        if vel:
            Nx, Ny, Nz = Nx + Iaa * s * nd[0], Ny + Iaa * s * nd[1], Nz + Iaa * s * nd[2]
        m = (Nx * nx + Ny * ny + Nz * nz) * icn                               # (60)
        Kx, Ky, Kz = Nx - m * c[0], Ny - m * c[1], Nz - m * c[2]
    else:
        m = 0.0
        Kx, Ky, Kz = Nx, Ny, Nz
    Fx, Fy, Fz = (Ky * nz - Kz * ny) * il, (Kz * nx - Kx * nz) * il, (Kx * ny - Ky * nx) * il  # (61)
    Rx, Ry, Rz = Ri
    RF = (Ry * Fz - Rz * Fy, Rz * Fx - Rx * Fz, Rx * Fy - Ry * Fx)
    fpart = m1 * (b1x * nx + b1y * ny + b1z * nz)                              # (70) m₁(a₁ − G)·n
    return fpart, (Fx, Fy, Fz), RF, m, (Nx, Ny, Nz), (a1x, a1y, a1z), (a2x, a2y, a2z)


def _platform_C(K, g, R, w, al, xdd, sF, sRF, sM, vel, acc):
    """(63)–(69): C (6-tuple) from the sums ΣFⁿ, ΣRᵢ × Fⁿ and ΣMᵢ (or None)."""
    mp = K['mp']
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    px, py, pz = K['rP']
    rx = R00 * px + R01 * py + R02 * pz                                       # (66) r̄
    ry = R10 * px + R11 * py + R12 * pz
    rz = R20 * px + R21 * py + R22 * pz
    if acc:
        ax, ay, az = al
        xgx = xdd[0] + (ay * rz - az * ry)                                    # (65)
        xgy = xdd[1] + (az * rx - ax * rz)
        xgz = xdd[2] + (ax * ry - ay * rx)
    else:
        xgx = xgy = xgz = 0.0
    (I00, I01, I02), (I10, I11, I12), (I20, I21, I22) = K['IP']
    mx = my = mz = 0.0
    if vel:
        wx, wy, wz = w
        wrx, wry, wrz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        xgx, xgy, xgz = (xgx + (wy * wrz - wz * wry), xgy + (wz * wrx - wx * wrz),
                         xgz + (wx * wry - wy * wrx))
        # ω × (Ī_p ω) = R (ω_P × ᴾĪ ω_P), ω_P = Rᵀω (67)
        Wx = R00 * wx + R10 * wy + R20 * wz
        Wy = R01 * wx + R11 * wy + R21 * wz
        Wz = R02 * wx + R12 * wy + R22 * wz
        Hx = I00 * Wx + I01 * Wy + I02 * Wz
        Hy = I10 * Wx + I11 * Wy + I12 * Wz
        Hz = I20 * Wx + I21 * Wy + I22 * Wz
        mx, my, mz = Wy * Hz - Wz * Hy, Wz * Hx - Wx * Hz, Wx * Hy - Wy * Hx
    if acc:                                                                   # Ī_p α = R ᴾĪ Rᵀα (67)
        Ax = R00 * ax + R10 * ay + R20 * az
        Ay = R01 * ax + R11 * ay + R21 * az
        Az = R02 * ax + R12 * ay + R22 * az
        mx = mx + I00 * Ax + I01 * Ay + I02 * Az
        my = my + I10 * Ax + I11 * Ay + I12 * Az
        mz = mz + I20 * Ax + I21 * Ay + I22 * Az
    Ix = R00 * mx + R01 * my + R02 * mz                                       # Ī_pα + ω × (Ī_pω)
    Iy = R10 * mx + R11 * my + R12 * mz
    Iz = R20 * mx + R21 * my + R22 * mz
    if g is not None:
        dx, dy, dz = g[0] - xgx, g[1] - xgy, g[2] - xgz                       # G − ẍ_g
    else:
        dx, dy, dz = -xgx, -xgy, -xgz
    C = [mp * dx - sF[0], mp * dy - sF[1], mp * dz - sF[2],                   # (69)
         mp * (ry * dz - rz * dy) - Ix - sRF[0],
         mp * (rz * dx - rx * dz) - Iy - sRF[1],
         mp * (rx * dy - ry * dx) - Iz - sRF[2]]
    if sM is not None:                                                        # universal joint at P
        C[3], C[4], C[5] = C[3] - sM[0], C[4] - sM[1], C[5] - sM[2]
    return C


def _strut_grav(K, g, n, l, il, Ri):
    """Per-strut Newton-Euler with gravity only (q̇ = q̈ = 0): (f_part, Fⁿ, Rᵢ × Fⁿ).

    Nᵢ = nᵢ × Xᵢ with Xᵢ = −(m₁(l − l₁) + m₂l₂)G (57), so Nᵢ·nᵢ = 0, mᵢ = 0 (60) and
    Fⁿ = (Nᵢ × nᵢ)/lᵢ = (Xᵢ − (Xᵢ·nᵢ)nᵢ)/lᵢ (61).
    """
    nx, ny, nz = n
    gx, gy, gz = g
    k = -(K['m1'] * (l - K['l1']) + K['m2'] * K['l2'])
    gn = gx * nx + gy * ny + gz * nz
    Fx, Fy, Fz = k * (gx - gn * nx) * il, k * (gy - gn * ny) * il, k * (gz - gn * nz) * il
    Rx, Ry, Rz = Ri
    return -K['m1'] * gn, (Fx, Fy, Fz), (Ry * Fz - Rz * Fy, Rz * Fx - Rx * Fz, Rx * Fy - Ry * Fx)


def _strut_rigid(K, xdd, al, k):
    """Per-strut kinematics + Newton-Euler at q̇ = 0, G = 0 (the rigid-inertial set).

    With zero velocities n̈ ⟂ n, and (51)–(61) reduce to a₁ = (l − l₁)n̈ + l̈n,
    Nᵢ = k′ nᵢ × n̈ᵢ + Ī_aa ṡ nᵢ with k′ = m₁(l − l₁)² + m₂l₂² + Ī_nn, mᵢ = Ī_aa ṡ/(c·n),
    Fⁿ = (k′ n̈ − mᵢ cᵢ × nᵢ)/lᵢ.  Returns (f_part = m₁l̈, Fⁿ, Rᵢ × Fⁿ, mᵢ).
    """
    Ri, n, l, il, _, _, _, _, _, _, c, mu, v, icn, _ = k
    ldd, (ax, ay, az), sd = _strut_acc0(K, xdd, al, Ri, n, il, c, mu, v, icn)
    e1 = l - K['l1']
    kk = K['m1'] * e1 * e1 + K['m2'] * K['l2'] * K['l2'] + K['Inn']
    if c is None:
        m = 0.0
        Fx, Fy, Fz = kk * ax * il, kk * ay * il, kk * az * il
    else:
        m = K['Iaa'] * sd * icn                                               # (60)
        mm = m * mu                                                           # cᵢ × nᵢ = μᵢvᵢ
        Fx, Fy, Fz = (kk * ax - mm * v[0]) * il, (kk * ay - mm * v[1]) * il, (kk * az - mm * v[2]) * il
    Rx, Ry, Rz = Ri
    return (K['m1'] * ldd, (Fx, Fy, Fz), (Ry * Fz - Rz * Fy, Rz * Fx - Rx * Fz, Rx * Fy - Ry * Fx), m)


def _id_single(model, q, qd, qdd, g, terms, fric=None):
    """Fused inverse dynamics for one pose, on Python floats.  Returns a dict.

    The platform sums, J₁⁻¹ and τ = J₂⁻ᵀJ₁⁻ᵀF are accumulated in the per-strut
    loops (no intermediate lists); one 6×6 solve per J₁⁻¹ system, one array
    for all per-strut results, whose columns are the returned views.
    """
    K = _consts(model)
    q, qd, qdd = q.tolist(), qd.tolist(), qdd.tolist()
    gt = tuple(g.tolist())
    cf, sf = math.cos(q[3]), math.sin(q[3])
    ct, st = math.cos(q[4]), math.sin(q[4])
    cp, sp = math.cos(q[5]), math.sin(q[5])
    R, w, e3, al = _platform(cf, sf, ct, st, cp, sp, q, qd, qdd)
    su = K['layout'] == 'SU'
    U = K['U'] or _NONE6
    Pa, B = K['Pa'], K['B']
    ks = [_strut_kin(K, R, q, qd, qdd, w, al, Pa[i], B[i], U[i]) for i in range(6)]
    out = []
    J1 = []                                                                   # J₁⁻¹ rows [nᵢ, Rᵢ × nᵢ] (14)
    s0 = s1 = s2 = s3 = s4 = s5 = m0 = m1_ = m2_ = 0.0
    for k in ks:
        (Rx, Ry, Rz), n = k[0], k[1]
        r = _strut_ne(K, gt, n, k[2], k[3], k[4], k[5], k[6], k[7], k[8], k[9], k[10], k[13],
                      k[0], True, True)
        out.append(r)
        nx, ny, nz = n
        J1.append((nx, ny, nz, Ry * nz - Rz * ny, Rz * nx - Rx * nz, Rx * ny - Ry * nx))
        Fn, RF = r[1], r[2]
        s0 += Fn[0]
        s1 += Fn[1]
        s2 += Fn[2]
        s3 += RF[0]
        s4 += RF[1]
        s5 += RF[2]
        if su:
            c, mi = k[10], r[3]
            m0 += mi * c[0]
            m1_ += mi * c[1]
            m2_ += mi * c[2]
    C = _platform_C(K, gt, R, w, al, qdd, (s0, s1, s2), (s3, s4, s5),
                    (m0, m1_, m2_) if su else None, True, True)
    J1a = np.array(J1)
    if terms:
        # rigid-body inertial set (q̇ = 0, q̈ = J l̈, G = 0): at q̇ = 0 the twist
        # acceleration (ẍ; α) is J₁ l̈ (13), (23).  Gravity set: q̇ = q̈ = 0.
        tw = _solve_small(J1a, [k[6] for k in ks])                            # NaN: singular J₁⁻¹
        xl, al_l = tw[:3], tw[3:]
        # per strut, on floats: _strut_rigid (with _strut_acc0) and _strut_grav inlined
        # (the batch path calls them; test_batch_equals_one_by_one holds the two together)
        xx, xy, xz = xl
        ax, ay, az = al_l
        gx, gy, gz = gt
        m1, l1, m2l2, Inn, Iaa = K['m1'], K['l1'], K['m2'] * K['l2'], K['Inn'], K['Iaa']
        kk0 = m2l2 * K['l2'] + Inn
        lay = K['layout']
        fr_parts, fg_parts = [], []
        s0 = s1 = s2 = s3 = s4 = s5 = m0 = m1_ = m2_ = 0.0
        g0 = g1 = g2 = g3 = g4 = g5 = 0.0
        for k in ks:
            (Rx, Ry, Rz), (nx, ny, nz), l, il = k[0], k[1], k[2], k[3]
            addx = xx + (ay * Rz - az * Ry)                                   # (17) at q̇ = 0
            addy = xy + (az * Rx - ax * Rz)
            addz = xz + (ax * Ry - ay * Rx)
            ldd = addx * nx + addy * ny + addz * nz                           # (18)
            nax, nay, naz = (addx - ldd * nx) * il, (addy - ldd * ny) * il, (addz - ldd * nz) * il
            e1 = l - l1
            kk = m1 * e1 * e1 + kk0
            if lay == 'SS':
                Fx, Fy, Fz = kk * nax * il, kk * nay * il, kk * naz * il
            else:
                c, mu, (vx, vy, vz), icn = k[10], k[11], k[12], k[13]
                sd = -mu * (nax * vx + nay * vy + naz * vz)                   # (43)/(48)
                if lay == 'SU':
                    sd += ax * c[0] + ay * c[1] + az * c[2]
                mi = Iaa * sd * icn * icn                                     # (60)
                mm = mi * mu                                                  # cᵢ × nᵢ = μᵢvᵢ
                Fx, Fy, Fz = (kk * nax - mm * vx) * il, (kk * nay - mm * vy) * il, (kk * naz - mm * vz) * il
                if lay == 'SU':
                    m0 += mi * c[0]
                    m1_ += mi * c[1]
                    m2_ += mi * c[2]
            fr_parts.append(m1 * ldd)
            s0 += Fx
            s1 += Fy
            s2 += Fz
            s3 += Ry * Fz - Rz * Fy
            s4 += Rz * Fx - Rx * Fz
            s5 += Rx * Fy - Ry * Fx
            # gravity set: Xᵢ = −(m₁(l − l₁) + m₂l₂)G, Fⁿ = (Xᵢ − (Xᵢ·nᵢ)nᵢ)/lᵢ (57)–(61)
            kg = -(m1 * e1 + m2l2) * il
            gn = gx * nx + gy * ny + gz * nz
            Fx, Fy, Fz = kg * (gx - gn * nx), kg * (gy - gn * ny), kg * (gz - gn * nz)
            fg_parts.append(-m1 * gn)
            g0 += Fx
            g1 += Fy
            g2 += Fz
            g3 += Ry * Fz - Rz * Fy
            g4 += Rz * Fx - Rx * Fz
            g5 += Rx * Fy - Ry * Fx
        Cr = _platform_C(K, None, R, None, al_l, xl, (s0, s1, s2), (s3, s4, s5),
                         (m0, m1_, m2_) if su else None, False, True)
        Cg = _platform_C(K, gt, R, None, None, None, (g0, g1, g2), (g3, g4, g5), None, False, False)
        rhs = list(zip(C, Cr, Cg))                                            # one column per set
    else:
        rhs = C
    fa = _solve_small(J1a.T, rhs)                                             # (68)
    m1, m2 = K['m1'], K['m2']
    m12 = m1 + m2
    M_a, V_a, K_a = K['M_a'], K['V_a'], K['K_a']
    MK, VK = M_a / K_a, V_a / K_a
    gx, gy, gz = gt
    if terms:
        fa, far_, fag_ = zip(*fa)
    dfr = None
    if fric is not None and not any(k[14] for k in ks):
        dfr = _friction_single(model, K, ks, out, J1a, fa, w, gt, fric)   # (Δ…, conv, iters, τ_a, τ_b)
    rows = []
    t0 = t1 = t2 = t3 = t4 = t5 = 0.0                                         # J₁⁻ᵀF
    for i in range(6):
        k, r, j = ks[i], out[i], J1[i]
        nx, ny, nz = k[1]
        ld, ldd = k[4], k[6]
        Fn, N, a1, a2, mi = r[1], r[4], r[5], r[6], r[3]
        fai = fa[i]
        f0 = f = r[0] - fai                                                   # (70)
        if dfr is not None and dfr[0] is not None:                            # friction (110), (109)
            dN, dm, dFn, dfa = dfr[0][0][i], dfr[0][1][i], dfr[0][2][i], dfr[0][3][i]
            N = (N[0] + dN[0], N[1] + dN[1], N[2] + dN[2])
            Fn = (Fn[0] + dFn[0], Fn[1] + dFn[1], Fn[2] + dFn[2])
            mi = mi + dm
            fai = fai + dfa
            f = r[0] - fai
        t0 += j[0] * f
        t1 += j[1] * f
        t2 += j[2] * f
        t3 += j[3] * f
        t4 += j[4] * f
        t5 += j[5] * f
        Rax, Ray, Raz = Fn[0] + fai * nx, Fn[1] + fai * ny, Fn[2] + fai * nz  # Fⁿ + fᵃn (62)
        if terms:
            fr, fg = fr_parts[i] - far_[i], fg_parts[i] - fag_[i]
            rows.append((*Fn, *N, *a1, *a2, Rax, Ray, Raz,                    # (111)
                         m1 * a1[0] + m2 * a2[0] - Rax - m12 * gx,
                         m1 * a1[1] + m2 * a2[1] - Ray - m12 * gy,
                         m1 * a1[2] + m2 * a2[2] - Raz - m12 * gz,
                         ld, ldd, mi, float(k[14]), fai, f,
                         M_a * ldd + V_a * ld + K_a * f,                      # (82)
                         fr, MK * ldd, f0 - fr - fg, VK * ld, fg, f - f0))
        else:
            rows.append((*Fn, *N, *a1, *a2, Rax, Ray, Raz,
                         m1 * a1[0] + m2 * a2[0] - Rax - m12 * gx,
                         m1 * a1[1] + m2 * a2[1] - Ray - m12 * gy,
                         m1 * a1[2] + m2 * a2[2] - Raz - m12 * gz,
                         ld, ldd, mi, float(k[14]), fai, f, M_a * ldd + V_a * ld + K_a * f))
    # (74) τ = J₂⁻ᵀ J₁⁻ᵀ F, (J₂⁻¹)ᵀ from (16): one column of the array below
    tau = (t0, t1, t2, t5, cf * t3 + sf * t4, e3[0] * t3 + e3[1] * t4 + e3[2] * t5)
    for i in range(6):
        rows[i] += (tau[i],)
    A = np.array(rows)                                                        # one array, then views
    res = dict(strut_forces=A[:, 23], cartesian_forces=A[:, -1],
               axial=A[:, 22], normal=A[:, 0:3], N=A[:, 3:6], a1=A[:, 6:9], a2=A[:, 9:12],
               reaction_a=A[:, 12:15], reaction_b=A[:, 15:18], ld=A[:, 18], ldd=A[:, 19],
               universal_moments=A[:, 20], singular=A[:, 21] != 0.0, motor_torques=A[:, 24])
    if terms:
        res['_F_rigid'], res['_F_grav'] = A[:, 25], A[:, 29]
        res['terms'] = dict(zip(TERM_KEYS, (A[:, 25], A[:, 26], A[:, 27], A[:, 28], A[:, 29],
                                            A[:, 30])))
    if dfr is not None:
        res['_friction'] = dfr[1:]
    if any(k[14] for k in ks):
        _mask_singular(res)
    return res


def _friction_single(model, K, ks, out, J1a, fa, w, gt, fric):
    """The friction fixed point (§10) for one pose on floats, from the fused
    frictionless solution: :class:`FrictionResponse` written out per strut
    and driven by ``friction.fixed_point_floats``.  ``fric`` holds the keywords
    (tol, max_iter, omega_eps) and the guess (tau_a, tau_b) or None.
    Returns ((ΔN, Δm, ΔFⁿ, Δfᵃ) per strut or None, converged, iterations, τ_a, τ_b)."""
    kw, guess = fric
    m1, m12 = K['m1'], K['m1'] + K['m2']
    gx, gy, gz = gt
    lay = K['layout']
    su = lay == 'SU'
    wx, wy, wz = w
    sph_a, sph_b = model.joints.platform == 'spherical', model.joints.base == 'spherical'
    geo, w_a, w_b, f0, Ra0, Rb0 = [], [], [], [], [], []
    for k, r, fai in zip(ks, out, fa):
        n, nd, s = k[1], k[5], k[8]
        nx, ny, nz = n
        wsx = ny * nd[2] - nz * nd[1] + s * nx                                # ωᵢ = nᵢ × ṅᵢ + s nᵢ
        wsy = nz * nd[0] - nx * nd[2] + s * ny
        wsz = nx * nd[1] - ny * nd[0] + s * nz
        w_a.append((wsx - wx, wsy - wy, wsz - wz))                            # ω_r at aᵢ
        w_b.append((wsx, wsy, wsz))                                           # ω_r at bᵢ
        Fn, a1, a2 = r[1], r[5], r[6]
        Ra = (Fn[0] + fai * nx, Fn[1] + fai * ny, Fn[2] + fai * nz)           # (62)
        Ra0.append(Ra)
        Rb0.append((m1 * a1[0] + K['m2'] * a2[0] - Ra[0] - m12 * gx,         # (111)
                    m1 * a1[1] + K['m2'] * a2[1] - Ra[1] - m12 * gy,
                    m1 * a1[2] + K['m2'] * a2[2] - Ra[2] - m12 * gz))
        f0.append(r[0] - fai)
        geo.append((n, k[3], k[0], k[10], k[13]))
    J1T = J1a.T

    def forces(tau_a, tau_b):
        if tau_a is None and tau_b is None:
            return f0, Ra0, Rb0, None
        d = []
        c0 = c1 = c2 = c3 = c4 = c5 = 0.0
        for i in range(6):
            (nx, ny, nz), il, (Rx, Ry, Rz), c, icn = geo[i]
            ta = tau_a[i] if tau_a is not None else (0.0, 0.0, 0.0)
            tb = tau_b[i] if tau_b is not None else (0.0, 0.0, 0.0)
            dNx, dNy, dNz = -ta[0] - tb[0], -ta[1] - tb[1], -ta[2] - tb[2]    # (110)
            if c is None:
                dm = 0.0
                Kx, Ky, Kz = dNx, dNy, dNz
            else:
                dm = (dNx * nx + dNy * ny + dNz * nz) * icn                   # (60)
                Kx, Ky, Kz = dNx - dm * c[0], dNy - dm * c[1], dNz - dm * c[2]
                if su:
                    c3 -= dm * c[0]
                    c4 -= dm * c[1]
                    c5 -= dm * c[2]
            Fx, Fy, Fz = (Ky * nz - Kz * ny) * il, (Kz * nx - Kx * nz) * il, (Kx * ny - Ky * nx) * il  # (61)
            c0 -= Fx
            c1 -= Fy
            c2 -= Fz
            c3 -= Ry * Fz - Rz * Fy + ta[0]                                   # (69), (109)
            c4 -= Rz * Fx - Rx * Fz + ta[1]
            c5 -= Rx * Fy - Ry * Fx + ta[2]
            d.append(((dNx, dNy, dNz), dm, (Fx, Fy, Fz)))
        dfa = _solve_small(J1T, (c0, c1, c2, c3, c4, c5))                     # (68)
        f, Ra, Rb = [], [], []
        for i in range(6):
            nx, ny, nz = geo[i][0]
            dF, x = d[i][2], dfa[i]
            dx, dy, dz = dF[0] + x * nx, dF[1] + x * ny, dF[2] + x * nz       # ΔR_a = −ΔR_b
            a, b = Ra0[i], Rb0[i]
            f.append(f0[i] - x)                                               # (70)
            Ra.append((a[0] + dx, a[1] + dy, a[2] + dz))
            Rb.append((b[0] - dx, b[1] - dy, b[2] - dz))
        return f, Ra, Rb, ([x[0] for x in d], [x[1] for x in d], [x[2] for x in d], dfa)

    if guess is not None:
        guess = (guess[0].tolist() if sph_a else None, guess[1].tolist() if sph_b else None)
    ta, tb, state, conv, it, _, _ = fr.fixed_point_floats(
        forces, w_a if sph_a else None, w_b if sph_b else None, model.friction.coefficient,
        model.friction.ball_radius, guess=guess, **kw)
    return state[3], conv, it, ta, tb


def _mask_singular(res):
    """NaN where a universal joint is singular (see :class:`Reactions`)."""
    sing = res['singular']
    bad = np.any(sing, -1)
    res['universal_moments'] = np.where(sing, np.nan, res['universal_moments'])
    for key in ('normal', 'N', 'a1', 'a2'):
        res[key] = np.where(sing[..., None], np.nan, res[key])
    for key in ('strut_forces', 'cartesian_forces', 'axial', 'reaction_a', 'reaction_b',
                '_F_rigid', '_F_grav', 'motor_torques'):
        if key in res:
            a = np.array(res[key], dtype=float)
            a[bad] = np.nan
            res[key] = a
    if 'terms' in res:
        res['terms'] = {k: np.where(bad[..., None], np.nan, v) for k, v in res['terms'].items()}


def _finish(model, res, n, g, F):
    """Batch path: reactions at the joints (62), (111), the set split, the singular mask."""
    K = _consts(model)
    Fa = res['axial'][..., None] * n                                          # (62)
    res['reaction_a'] = res['normal'] + Fa
    res['reaction_b'] = K['m1'] * res['a1'] + K['m2'] * res['a2'] - res['normal'] - Fa \
        - (K['m1'] + K['m2']) * g                                             # (111)
    if F.shape[-1] == 3:
        res['_F_rigid'], res['_F_grav'] = F[..., 1], F[..., 2]
    if np.any(res['singular']):
        _mask_singular(res)


def _id_batch(model, q, qd, qdd, g, terms, geo=False):
    """Fused inverse dynamics for a flat batch (B, 6), chunked structure-of-arrays.
    ``geo``: also return what the friction response needs ('_n', '_l', '_Ri',
    '_c', '_icn' (NaN where singular), strut and platform angular velocities '_ws', '_w')."""
    K = _consts(model)
    B = q.shape[0]
    nset = 3 if terms else 1
    o = dict(strut_forces=np.empty((B, 6, nset)), cartesian_forces=np.empty((B, 6, nset)),
             axial=np.empty((B, 6)), normal=np.empty((B, 6, 3)), universal_moments=np.empty((B, 6)),
             N=np.empty((B, 6, 3)), a1=np.empty((B, 6, 3)), a2=np.empty((B, 6, 3)),
             singular=np.zeros((B, 6), bool), ld=np.empty((B, 6)), ldd=np.empty((B, 6)),
             n=np.empty((B, 6, 3)))
    if geo:
        o.update(_l=np.empty((B, 6)), _Ri=np.empty((B, 6, 3)), _ws=np.empty((B, 6, 3)),
                 _w=np.empty((B, 3)))
        if K['layout'] != 'SS':
            o.update(_c=np.empty((B, 6, 3)), _icn=np.empty((B, 6)))
    su = K['layout'] == 'SU'
    gt = tuple(g.tolist())
    for c0 in range(0, B, _CHUNK):
        sl = slice(c0, min(c0 + _CHUNK, B))
        Q, QD, QDD = q[sl].T, qd[sl].T, qdd[sl].T                             # (6, b) rows
        cf, sf = np.cos(Q[3]), np.sin(Q[3])
        ct, st = np.cos(Q[4]), np.sin(Q[4])
        cp, sp = np.cos(Q[5]), np.sin(Q[5])
        R, w, e3, al = _platform(cf, sf, ct, st, cp, sp, Q, QD, QDD)
        k = _strut_kin(K, R, Q, QD, QDD, w, al, K['Pa_c'], K['B_c'], K['U_c'])
        Ri, n, l, il, ld, nd, ldd, ndd, s, sd, c, mu, v, icn, sing = k
        r = _strut_ne(K, gt, n, l, il, ld, nd, ldd, ndd, s, sd, c, icn, Ri, True, True)
        b = Q.shape[1]

        def sums(r, c=c):
            sF = [x.sum(0) for x in r[1]]
            sRF = [x.sum(0) for x in r[2]]
            sM = [(r[3] * cj).sum(0) for cj in c] if su else None
            return sF, sRF, sM

        Cs = [_platform_C(K, gt, R, w, al, QDD, *sums(r), True, True)]
        fps = [r[0]]
        rn = (Ri[1] * n[2] - Ri[2] * n[1], Ri[2] * n[0] - Ri[0] * n[2], Ri[0] * n[1] - Ri[1] * n[0])
        J1T = np.empty((b, 6, 6))
        for j, x in enumerate(n + rn):
            J1T[:, j, :] = x.T
        if terms:                                                             # see _id_single
            tw = _solve(np.swapaxes(J1T, -1, -2), ldd.T).T                    # (ẍ; α) = J₁ l̈
            xl, al_l = tw[:3], tw[3:]
            rr = _strut_rigid(K, xl, al_l, k)
            Cs.append(_platform_C(K, None, R, None, al_l, xl, *sums(rr), False, True))
            fps.append(rr[0])
            rg = _strut_grav(K, gt, n, l, il, Ri)
            Cs.append(_platform_C(K, gt, R, None, None, None, [x.sum(0) for x in rg[1]],
                                  [x.sum(0) for x in rg[2]], None, False, False))
            fps.append(rg[0])
        C = np.stack([np.stack(Ck, -1) for Ck in Cs], -1)                     # (b, 6, nset)
        fa = _solve(J1T, C)                                                   # (68)
        F = np.stack([fp.T for fp in fps], -1) - fa                           # (70)
        t1 = J1T @ F                                                          # J₁⁻ᵀF
        tau = np.empty_like(t1)
        tau[:, :3] = t1[:, :3]
        tau[:, 3] = t1[:, 5]                                                  # (74)
        tau[:, 4] = cf[:, None] * t1[:, 3] + sf[:, None] * t1[:, 4]
        tau[:, 5] = e3[0][:, None] * t1[:, 3] + e3[1][:, None] * t1[:, 4] + e3[2][:, None] * t1[:, 5]
        o['strut_forces'][sl] = F
        o['cartesian_forces'][sl] = tau
        o['axial'][sl] = fa[..., 0]
        o['universal_moments'][sl] = np.broadcast_to(r[3], (6, b)).T
        o['singular'][sl] = np.broadcast_to(sing, (6, b)).T
        o['ld'][sl] = ld.T
        o['ldd'][sl] = ldd.T
        vecs = [('normal', r[1]), ('N', r[4]), ('a1', r[5]), ('a2', r[6]), ('n', n)]
        if geo:
            ws = (n[1] * nd[2] - n[2] * nd[1] + s * n[0], n[2] * nd[0] - n[0] * nd[2] + s * n[1],
                  n[0] * nd[1] - n[1] * nd[0] + s * n[2])                    # ωᵢ = nᵢ × ṅᵢ + s nᵢ
            vecs += [('_Ri', Ri), ('_ws', ws)]
            o['_l'][sl] = l.T
            for j in range(3):
                o['_w'][sl, j] = w[j]
            if c is not None:
                vecs.append(('_c', c))
                o['_icn'][sl] = np.where(sing, np.nan, icn).T
        for key, vec in vecs:
            for j in range(3):
                o[key][sl, :, j] = vec[j].T
    n = o.pop('n')
    if geo:
        o['_n'] = n
    F, tau = o['strut_forces'], o['cartesian_forces']
    o['strut_forces'], o['cartesian_forces'] = F[..., 0], tau[..., 0]
    _finish(model, o, n, g, F)
    return o


def _fused(model, q, qd, qdd, g, terms, fric=None):
    """Dispatch the fused path on the batch shape; returns a dict of arrays.
    ``fric``: one pose, solve the friction fixed point on floats too; a batch,
    also return the geometry of the friction response (see :func:`_id_batch`)."""
    shape = q.shape[:-1]
    if shape == ():
        return _id_single(model, q, qd, qdd, g, terms, fric)
    res = _id_batch(model, q.reshape(-1, 6), qd.reshape(-1, 6), qdd.reshape(-1, 6), g, terms,
                    geo=fric is not None)
    return {k: v.reshape(shape + v.shape[1:]) for k, v in res.items()}


# ---------------------------------------------------------------------------
# public entry points
# ---------------------------------------------------------------------------

def _states(*arrays):
    out = [np.asarray(a, dtype=float) for a in arrays]
    if all(a.shape == (6,) for a in out):
        return out
    out = np.broadcast_arrays(*out)
    if out[0].shape[-1:] != (6,):
        raise ValueError(f'q, qd, qdd must have shape (..., 6), got {out[0].shape}')
    return [np.ascontiguousarray(a) for a in out]


def inverse_dynamics(model: HexapodModel, q, qd, qdd, friction=None, terms=True, gravity=None,
                     friction_guess=None, **friction_kw) -> InverseDynamicsResult:
    """Actuator forces and motor torques for the motion (q, q̇, q̈), §6 and (82).

    Parameters
    ----------
    model : HexapodModel
    q, qd, qdd : (..., 6) pose [X, Y, Z, φ, θ, ψ] in W [m, rad] and its first
        and second time derivatives.
    friction : None (on iff model.friction.coefficient > 0), True or False.
        On: the Coulomb joint friction of §10, the fixed point of
        ``friction.solve_friction(model, sm, **friction_kw)`` (tol, max_iter,
        omega_eps, …; a non-default ``gravity`` is passed on as ``gravity=``),
        started from the fused frictionless solution.  One pose: iterated on
        Python floats (``friction.fixed_point_floats``; other ``friction_kw``
        than tol, max_iter, omega_eps take the numpy route).  Off: the fast
        fused path only (no StrutMotion is built).
    terms : also return the split of the joint force into the terms (78)–(82)
        (two more Newton-Euler sets and one more 6×6 solve;
        control loops that need only the torques pass terms=False).
    gravity : None/True (model.gravity), False (none), or (3,) in W [m/s²].
    friction_guess : None, or the friction torques to start the fixed point
        from: a previous :class:`InverseDynamicsResult` (its friction_tau_a,
        friction_tau_b) or a pair (tau_a, tau_b) of (..., 6, 3) [N·m] in W,
        broadcast to the batch.  A servo loop passes back the result of the
        previous cycle: the same fixed point (within tol), fewer iterations.
        Ignored with friction off; a result without torques starts cold.

    Returns
    -------
    InverseDynamicsResult (see :class:`Reactions` and its own fields), arrays of
    the broadcast batch shape of (q, qd, qdd).  A singular universal joint is
    flagged in ``singular`` and gives NaN (never an exception).

    Examples
    --------
    The shipped machine at rest at home: every drive pulls part 1 up (f < 0)

    >>> r = inverse_dynamics(model, model.home_pose, np.zeros(6), np.zeros(6), friction=False)
    >>> r.strut_forces.round(1)
    array([-425.4, -489.3, -425.4, -489.3, -425.4, -489.3])
    """
    q, qd, qdd = _states(q, qd, qdd)
    g = _gravity(model, gravity)
    use_fr = model.friction.enabled if friction is None else bool(friction)
    fric = None
    if use_fr:
        guess = _friction_guess(friction_guess)
        if _FLOAT_FRICTION_KW.issuperset(friction_kw):                        # else: solve_friction
            fric = (friction_kw, None if guess is None or q.ndim > 1 else
                    tuple(np.broadcast_to(np.asarray(t, dtype=float), (6, 3)) for t in guess))
    res = _fused(model, q, qd, qdd, g, terms, fric)
    fr_conv = np.ones(q.shape[:-1], bool) if q.ndim > 1 else np.True_
    fr_iter = np.zeros(q.shape[:-1], int) if q.ndim > 1 else 0
    tau_a = tau_b = None
    F_nofr = res['strut_forces']
    tm = res.get('motor_torques')
    if use_fr and '_friction' in res:                                         # one pose, on floats
        conv, it, ta, tb = res['_friction']
        fr_conv, fr_iter = np.bool_(conv), it
        tau_a, tau_b = np.array(ta, dtype=float), np.array(tb, dtype=float)
    elif use_fr:
        if '_n' in res:
            # a batch: the friction response from the fused solution and its geometry
            lin = FrictionResponse(model, q.shape[:-1], res['_n'], res['_l'], res['_Ri'],
                                    res.get('_c'), res.get('_icn'),
                                    Reactions(**{k: res[k] for k in _REACTION_FIELDS}))
            fres = fr.fixed_point(model, lin, res['_ws'], res['_w'], tau_guess=guess, q=q,
                                  **friction_kw)
        else:                                                                 # the reference route
            sm = kin.strut_motion(model, q, qd, qdd)
            if not np.array_equal(g, model.gravity):
                friction_kw = dict(friction_kw, gravity=g)
            friction_kw.setdefault('reactions', Reactions(**{k: res[k] for k in _REACTION_FIELDS}))
            fres = solve_friction(model, sm, tau_guess=guess, q=q, **friction_kw)
        rx = fres.reactions
        for key in _REACTION_FIELDS:
            res[key] = np.asarray(getattr(rx, key))
        fr_conv = np.asarray(fres.converged)
        fr_iter = np.asarray(fres.iterations)
        tau_a, tau_b = fres.tau_a, fres.tau_b
        tm = None
    F, ld, ldd = res['strut_forces'], res['ld'], res['ldd']
    K = _consts(model)
    M_a, V_a, K_a = K['M_a'], K['V_a'], K['K_a']
    if tm is None:
        tm = M_a * ldd + V_a * ld + K_a * F                                   # (82)
    tt = None
    if terms:
        # by linearity of (76) in (q̈, G) at fixed (q, q̇):  F = M_j l̈ + N_j + G_j with
        # M_j l̈ = F(q, 0, J l̈, G = 0), G_j = F(q, 0, 0, G), so N_j is the rest
        tt = res.get('terms')
        if tt is None:
            Fr, Fg = res['_F_rigid'], res['_F_grav']
            tt = {'rigid_inertial': Fr,                                       # M_j l̈ (78), (79)
                  'actuator_inertial': (M_a / K_a) * ldd,
                  'coriolis': F_nofr - Fr - Fg,                                # N_j (80)
                  'damping': (V_a / K_a) * ld,
                  'gravity': Fg,                                               # G_j (81)
                  'friction': np.zeros_like(F)}
        if use_fr and '_friction' not in res:
            tt['friction'] = F - F_nofr                                        # Jᵀ T_f (107)
    out = {k: res[k] for k in _REACTION_FIELDS}
    out.update(ld=res['ld'], ldd=res['ldd'], motor_torques=tm, terms=tt, friction_converged=fr_conv,
               friction_iterations=fr_iter, friction_tau_a=tau_a, friction_tau_b=tau_b)
    return _result(out)


_RESULT_FIELDS = frozenset(f.name for f in dataclasses.fields(InverseDynamicsResult))


def _result(fields):
    """InverseDynamicsResult(**fields) without the frozen dataclass's 19
    object.__setattr__ calls (on the single-pose hot path); every field given."""
    r = object.__new__(InverseDynamicsResult)
    r.__dict__.update(fields)
    return r


_FLOAT_FRICTION_KW = frozenset(('tol', 'max_iter', 'omega_eps'))


def _friction_guess(guess):
    """friction_guess argument -> None or (tau_a, tau_b)."""
    if guess is None:
        return None
    if isinstance(guess, InverseDynamicsResult):
        guess = (guess.friction_tau_a, guess.friction_tau_b)
    ta, tb = guess
    if ta is None or tb is None:
        return None
    return ta, tb


def bias_forces(model: HexapodModel, q, qd, gravity=None):
    """h = N + G (76): τ at q̈ = 0 without friction, (..., 6) [N, N·m], conjugate to q."""
    q, qd = _states(q, qd)
    return _fused(model, q, qd, np.zeros_like(q), _gravity(model, gravity), False)['cartesian_forces']


def gravity_forces(model: HexapodModel, q, gravity=None):
    """G (76): τ at q̇ = q̈ = 0, (..., 6) [N, N·m], conjugate to q."""
    q, = _states(q)
    z = np.zeros_like(q)
    return _fused(model, q, z, z, _gravity(model, gravity), False)['cartesian_forces']


def mass_matrix(model: HexapodModel, q):
    """M(q) (76), (..., 6, 6), symmetric positive definite, conjugate to q [kg, kg·m, kg·m²].

    Assembled directly from the kinetic energy T = ½ q̇ᵀMq̇ (the fast path; the
    paper's column-by-column construction is :func:`mass_matrix_columns`).
    With ȧᵢ = Aᵢq̇, Aᵢ = [I₃, −[Rᵢ]×E] (10), l̇ᵢ = jᵢq̇ (jᵢ row i of J⁻¹),
    ṅᵢ = (I − nᵢnᵢᵀ)ȧᵢ/lᵢ (20) and spin sᵢ = σᵢq̇, the two parts of strut i give
        ½ m₁ l̇ᵢ² + ½ kᵢ |ṅᵢ|²lᵢ² + ½ Ī_aa sᵢ²,
        kᵢ = (m₁(lᵢ − l₁)² + m₂l₂² + Ī_nn1 + Ī_nn2) / lᵢ²,
    so Mᵢ = kᵢ(AᵢᵀAᵢ − jᵢᵀjᵢ) + m₁jᵢᵀjᵢ + Ī_aa σᵢᵀσᵢ, and the platform (v_g = ẋ + ω × r̄)
    gives M_p = m_p BᵀB + [0, E]ᵀĪ_p[0, E], B = [I₃, −[r̄]×E].  The spin row
    from ωᵢ·cᵢ = κ·cᵢ (κ = 0 / ω for a base / platform universal joint):
    σᵢ = ([0, cᵢᵀE]·[SU] − (μᵢ/lᵢ)[vᵢᵀ, (Rᵢ × vᵢ)ᵀE]) / (cᵢ·nᵢ), μᵢ = uᵢ·nᵢ;
    σᵢ = 0 with spherical joints at both ends.  At a singular universal joint
    (|cᵢ·nᵢ| < SINGULAR_TOL, with Ī_aa > 0) the spin, hence M, is undefined: NaN.
    """
    q, = _states(q)
    if q.shape == (6,):
        return _mass_matrix_single(model, q)
    K = _consts(model)
    ip = kin.inverse_position(model, q)
    E = kin.euler_rate_matrix(q[..., 3:])
    R, Ri, n, l = ip.R, ip.Ri, ip.n, ip.l
    mp = K['mp']
    k = (K['m1'] * (l - K['l1']) ** 2 + K['m2'] * K['l2'] ** 2 + K['Inn']) / (l * l)   # (..., 6)
    rbar = np.einsum('...ij,j->...i', R, model.platform.center_of_mass)               # (66)
    Ip = R @ model.platform.inertia @ np.swapaxes(R, -1, -2)                           # (67)
    S1 = mp * rbar + np.einsum('...i,...ik->...k', k, Ri)                             # m_p r̄ + Σ kᵢRᵢ
    I3 = np.eye(3)
    S2 = (mp * (_dot(rbar, rbar)[..., None, None] * I3 - rbar[..., :, None] * rbar[..., None, :])
          + (k * _dot(Ri, Ri)).sum(-1)[..., None, None] * I3
          - np.einsum('...i,...ia,...ib->...ab', k, Ri, Ri, optimize=True) + Ip)
    M = np.zeros(q.shape[:-1] + (6, 6))
    M[..., :3, :3] = (mp + k.sum(-1))[..., None, None] * I3
    top = -kin.skew(S1) @ E
    M[..., :3, 3:] = top
    M[..., 3:, :3] = np.swapaxes(top, -1, -2)
    M[..., 3:, 3:] = np.swapaxes(E, -1, -2) @ S2 @ E
    rn = _cross(Ri, n)
    j = np.concatenate((n, rn @ E), axis=-1)                                          # J⁻¹ (15)
    wj = (K['m1'] - k)[..., None] * j
    M += np.swapaxes(j, -1, -2) @ wj                                                  # Σ (m₁ − kᵢ) jᵢᵀjᵢ
    if K['layout'] != 'SS' and K['Iaa'] != 0.0:
        u = kin.universal_axes_world(model, R)
        v = _cross(u, n)
        rho = np.sqrt(_dot(v, v))
        sing = ~(rho >= SINGULAR_TOL)                                                 # spin undefined there
        rho = np.where(sing, np.nan, rho)
        v = v / rho[..., None]                                                        # (37)
        mu = _dot(u, n)
        cn = -rho                                                                     # cᵢ·nᵢ
        sig = np.concatenate((v, _cross(Ri, v) @ E), axis=-1) * (-(mu / l) / cn)[..., None]
        if K['layout'] == 'SU':
            c = (mu[..., None] * u - n) / rho[..., None]                              # (41)
            sig[..., 3:] += (c @ E) / cn[..., None]
        M += K['Iaa'] * (np.swapaxes(sig, -1, -2) @ sig)
    return M


def _mass_matrix_single(model, q):
    """:func:`mass_matrix` for one pose: the per-strut rows on Python floats."""
    K = _consts(model)
    X, Y, Z, phi, theta, psi = q.tolist()
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R, _, e3, _ = _platform(cf, sf, ct, st, cp, sp, q, (0.0,) * 6, (0.0,) * 6)
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    m1, l1, m2, l2, Inn, mp = K['m1'], K['l1'], K['m2'], K['l2'], K['Inn'], K['mp']
    lay = K['layout']
    spin = lay != 'SS' and K['Iaa'] != 0.0
    U = K['U'] or [None] * 6
    px, py, pz = K['rP']
    rx, ry, rz = (R00 * px + R01 * py + R02 * pz, R10 * px + R11 * py + R12 * pz,
                  R20 * px + R21 * py + R22 * pz)
    ksum = mp
    S1 = [mp * rx, mp * ry, mp * rz]                                          # m_p r̄ + Σ kᵢRᵢ
    rr = rx * rx + ry * ry + rz * rz
    S2 = [mp * (rr - rx * rx), -mp * rx * ry, -mp * rx * rz,                  # m_p(|r̄|²I − r̄r̄ᵀ) + Σ …
          mp * (rr - ry * ry), -mp * ry * rz, mp * (rr - rz * rz)]
    jrows, w, srows = [], [], []
    for (ax, ay, az), b, u in zip(K['Pa'], K['B'], U):
        Rx, Ry, Rz = (R00 * ax + R01 * ay + R02 * az, R10 * ax + R11 * ay + R12 * az,
                      R20 * ax + R21 * ay + R22 * az)
        Lx, Ly, Lz = X + Rx - b[0], Y + Ry - b[1], Z + Rz - b[2]
        l = (Lx * Lx + Ly * Ly + Lz * Lz) ** 0.5
        nx, ny, nz = Lx / l, Ly / l, Lz / l
        e1 = l - l1
        k = (m1 * e1 * e1 + m2 * l2 * l2 + Inn) / (l * l)
        ksum += k
        S1[0] += k * Rx
        S1[1] += k * Ry
        S1[2] += k * Rz
        RR = Rx * Rx + Ry * Ry + Rz * Rz
        S2[0] += k * (RR - Rx * Rx)
        S2[1] -= k * Rx * Ry
        S2[2] -= k * Rx * Rz
        S2[3] += k * (RR - Ry * Ry)
        S2[4] -= k * Ry * Rz
        S2[5] += k * (RR - Rz * Rz)
        a, bb, c = Ry * nz - Rz * ny, Rz * nx - Rx * nz, Rx * ny - Ry * nx    # Rᵢ × nᵢ
        jrows.append((nx, ny, nz, c, a * cf + bb * sf, a * e3[0] + bb * e3[1] + c * e3[2]))   # J⁻¹ (15)
        w.append(m1 - k)
        if spin:
            ux, uy, uz = u
            if lay == 'SU':
                ux, uy, uz = (R00 * ux + R01 * uy + R02 * uz, R10 * ux + R11 * uy + R12 * uz,
                              R20 * ux + R21 * uy + R22 * uz)
            vx, vy, vz = uy * nz - uz * ny, uz * nx - ux * nz, ux * ny - uy * nx
            rho = (vx * vx + vy * vy + vz * vz) ** 0.5
            if not rho >= SINGULAR_TOL:                                         # singular: no spin
                srows.append([math.nan] * 6)
                continue
            vx, vy, vz = vx / rho, vy / rho, vz / rho                           # (37)
            mu = ux * nx + uy * ny + uz * nz
            f = (mu / l) / rho                                                  # −(μ/l)/(c·n)
            a, bb, c = Ry * vz - Rz * vy, Rz * vx - Rx * vz, Rx * vy - Ry * vx  # Rᵢ × vᵢ
            row = [f * vx, f * vy, f * vz, f * c, f * (a * cf + bb * sf),
                   f * (a * e3[0] + bb * e3[1] + c * e3[2])]
            if lay == 'SU':                                                     # + cᵢᵀE / (c·n)
                cx, cy, cz = (mu * ux - nx) / rho, (mu * uy - ny) / rho, (mu * uz - nz) / rho   # (41)
                row[3] -= cz / rho
                row[4] -= (cx * cf + cy * sf) / rho
                row[5] -= (cx * e3[0] + cy * e3[1] + cz * e3[2]) / rho
            srows.append(row)
    J = np.array(jrows)
    M = (J.T * np.array(w)) @ J                                               # Σ (m₁ − kᵢ) jᵢᵀjᵢ
    if spin:
        S = np.array(srows)
        M += K['Iaa'] * (S.T @ S)
    Rm = np.array(R).reshape(3, 3)
    E = np.array(((0.0, cf, e3[0]), (0.0, sf, e3[1]), (1.0, 0.0, e3[2])))    # (4)
    s0, s1, s2 = S1
    top = -np.array(((0.0, -s2, s1), (s2, 0.0, -s0), (-s1, s0, 0.0))) @ E    # −[S1]× E
    S2m = np.array(((S2[0], S2[1], S2[2]), (S2[1], S2[3], S2[4]), (S2[2], S2[4], S2[5])))
    S2m += Rm @ model.platform.inertia @ Rm.T                                 # Ī_p (67)
    M[0, 0] += ksum
    M[1, 1] += ksum
    M[2, 2] += ksum
    M[:3, 3:] += top
    M[3:, :3] += top.T
    M[3:, 3:] += E.T @ S2m @ E
    return M


def mass_matrix_columns(model: HexapodModel, q):
    """M(q) the paper's way (§7): column j = τ of :func:`newton_euler` at
    (q, q̇ = 0, q̈ = e_j) with G = 0, one call per column.  (..., 6, 6)."""
    q, = _states(q)
    z = np.zeros_like(q)
    cols = []
    for jcol in range(6):
        e = np.zeros_like(q)
        e[..., jcol] = 1.0
        sm = kin.strut_motion(model, q, z, e)
        cols.append(newton_euler(model, sm, gravity=np.zeros(3), q=q).cartesian_forces)
    return np.stack(cols, axis=-1)


def _jacobians(model, q, qd):
    """J⁻¹, J (= solve(J⁻¹, I)), dJ⁻¹/dt q̇: (..., 6, 6), (..., 6, 6), (..., 6)."""
    J_inv = kin.inverse_jacobian(model, q)
    J = _solve(J_inv, np.broadcast_to(np.eye(6), J_inv.shape))
    Jd_qd = np.einsum('...ij,...j->...i', kin.inverse_jacobian_rate(model, q, qd), qd)
    return J_inv, J, Jd_qd


def joint_space_dynamics(model: HexapodModel, q, qd, gravity=None):
    """(78)–(81): M_j l̈ + N_j + G_j = F (actuator forces, no friction).

    q, qd : (..., 6) [m, rad], [m/s, rad/s].
    Returns M_j (..., 6, 6) = JᵀMJ [kg], N_j (..., 6) = JᵀN − M_j (dJ⁻¹/dt)q̇ [N],
    G_j (..., 6) = JᵀG [N].
    """
    q, qd = _states(q, qd)
    M = mass_matrix(model, q)
    h = bias_forces(model, q, qd, gravity)
    G = gravity_forces(model, q, gravity)
    _, J, Jd_qd = _jacobians(model, q, qd)
    JT = np.swapaxes(J, -1, -2)
    M_j = JT @ M @ J                                                                  # (79)
    N_j = np.einsum('...ij,...j->...i', JT, h - G) - np.einsum('...ij,...j->...i', M_j, Jd_qd)  # (80)
    G_j = np.einsum('...ij,...j->...i', JT, G)                                        # (81)
    return M_j, N_j, G_j


def drive_joint_space(model: HexapodModel, q, qd, gravity=None):
    """(86)–(89): M̄_j l̈ + N̄_j + Ḡ_j = τ_m (motor torques, identical drives).

    Returns M̄_j (..., 6, 6) = K_a JᵀMJ + M_a [N·m per m/s²],
    N̄_j (..., 6) = K_a JᵀN + (V_a − K_a JᵀMJ (dJ⁻¹/dt) J) J⁻¹q̇ [N·m],
    Ḡ_j (..., 6) = K_a JᵀG [N·m].
    """
    q, qd = _states(q, qd)
    dr = model.drive
    M_j, N_j, G_j = joint_space_dynamics(model, q, qd, gravity)
    ld = kin.strut_rates(model, q, qd)                                                # J⁻¹q̇
    Mbar_j = dr.K_a * M_j + dr.M_a * np.eye(6)                                        # (87)
    # (88): K_a JᵀN − K_a JᵀMJ (dJ⁻¹/dt) J J⁻¹q̇ + V_a J⁻¹q̇ = K_a N_j + V_a l̇
    Nbar_j = dr.K_a * N_j + dr.V_a * ld
    Gbar_j = dr.K_a * G_j                                                             # (89)
    return Mbar_j, Nbar_j, Gbar_j


def drive_cartesian(model: HexapodModel, q, qd, gravity=None):
    """(90)–(93): M_c q̈ + N_c + G_c = τ_m, no forward kinematics needed.

    Returns M_c (..., 6, 6) = K_a JᵀM + M_a J⁻¹, N_c (..., 6) = K_a JᵀN +
    (V_a J⁻¹ + M_a dJ⁻¹/dt) q̇, G_c (..., 6) = K_a JᵀG [N·m; q-conjugate units].
    """
    q, qd = _states(q, qd)
    dr = model.drive
    M = mass_matrix(model, q)
    h = bias_forces(model, q, qd, gravity)
    G = gravity_forces(model, q, gravity)
    J_inv, _, Jd_qd = _jacobians(model, q, qd)
    J_invT = np.swapaxes(J_inv, -1, -2)
    JT_M = _solve(J_invT, M)                                                          # Jᵀ M
    JT_NG = _solve(J_invT, np.stack((h - G, G), -1))                                  # Jᵀ N, Jᵀ G
    M_c = dr.K_a * JT_M + dr.M_a * J_inv                                              # (91)
    N_c = dr.K_a * JT_NG[..., 0] + dr.V_a * np.einsum('...ij,...j->...i', J_inv, qd) + dr.M_a * Jd_qd  # (92)
    G_c = dr.K_a * JT_NG[..., 1]                                                      # (93)
    return M_c, N_c, G_c
