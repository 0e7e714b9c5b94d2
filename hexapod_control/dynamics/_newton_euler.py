"""The reference Newton-Euler solve (51)–(75) from a StrutMotion, equation by equation."""
from __future__ import annotations

import numpy as np

from ._common import dot as _dot, E_from_R, gravity_vector, SINGULAR_TOL, solve as _solve
from ._results import Reactions
from .. import kinematics as kin
from .._linalg import cross as _cross
from ..model import HexapodModel

__all__ = ['newton_euler']


def newton_euler(model: HexapodModel, sm: kin.StrutMotion, gravity=None, tau_a=None, tau_b=None,
                 q=None) -> Reactions:
    """Newton-Euler inverse dynamics (51)–(75) from the motion ``sm``.

    Parameters
    ----------
    model
        HexapodModel
    sm
        StrutMotion from :func:`kinematics.strut_motion` (batch shape ``...``).
    gravity
        None (model.gravity), bool, or (3,) in W [m/s²]; zeros give the
        pure inertial forces (used to build M).
    tau_a, tau_b
        (..., 6, 3) in W [N·m] or None: friction torques acting ON
        strut i at its platform joint aᵢ and its base joint bᵢ.  They enter
        as N_fᵢ = −τ_bᵢ − τ_aᵢ added to Nᵢ (110); the platform receives −τ_aᵢ,
        so −Σ τ_aᵢ is added to the moment block of C (69), (109).  With
        spherical joints at both ends the axial component of N_fᵢ is balanced
        by nothing (mᵢ = 0): it is dropped, as in the paper (§10 Note).
    q
        (..., 6) or None.  Only τ needs it, through E(φ, θ) (74): StrutMotion
        does not carry the Euler angles, and E is not a function of W_R_P.
        None: the angles are recovered from sm.R on the working branch θ ≤ 0.

    Returns
    -------
    Reactions (all in W).

    """
    g = gravity_vector(model, gravity)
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
    E = kin.euler_rate_matrix(np.asarray(q, dtype=float)[..., 3:]) if q is not None else E_from_R(R)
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
