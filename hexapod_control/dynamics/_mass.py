"""The mass matrix M(q) (76) two ways: assembled from the kinetic energy
(:func:`mass_matrix`, the fast path) and column by column from Newton-Euler
(:func:`mass_matrix_columns`, the paper's §7); the tests hold them together.
"""
from __future__ import annotations

import math

import numpy as np

from ._common import dot as _dot, model_constants, SINGULAR_TOL, states
from ._fast import platform_motion
from ._newton_euler import newton_euler
from .. import kinematics as kin
from .._linalg import cross as _cross
from ..model import HexapodModel

__all__ = ['mass_matrix', 'mass_matrix_columns']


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
    q, = states(q)
    if q.shape == (6,):
        return _mass_matrix_single(model, q)
    K = model_constants(model)
    ip = kin.inverse_position(model, q)
    E = kin.euler_rate_matrix(q[..., 3:])
    R, Ri, n, l = ip.R, ip.Ri, ip.n, ip.l
    mp = K.mp
    k = (K.m1 * (l - K.l1) ** 2 + K.m2 * K.l2 ** 2 + K.Inn) / (l * l)                  # (..., 6)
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
    wj = (K.m1 - k)[..., None] * j
    M += np.swapaxes(j, -1, -2) @ wj                                                  # Σ (m₁ − kᵢ) jᵢᵀjᵢ
    if K.layout != 'SS' and K.Iaa != 0.0:
        u = kin.universal_axes_world(model, R)
        v = _cross(u, n)
        rho = np.sqrt(_dot(v, v))
        sing = ~(rho >= SINGULAR_TOL)                                                 # spin undefined there
        rho = np.where(sing, np.nan, rho)
        v = v / rho[..., None]                                                        # (37)
        mu = _dot(u, n)
        cn = -rho                                                                     # cᵢ·nᵢ
        sig = np.concatenate((v, _cross(Ri, v) @ E), axis=-1) * (-(mu / l) / cn)[..., None]
        if K.layout == 'SU':
            c = (mu[..., None] * u - n) / rho[..., None]                              # (41)
            sig[..., 3:] += (c @ E) / cn[..., None]
        M += K.Iaa * (np.swapaxes(sig, -1, -2) @ sig)
    return M


def _mass_matrix_single(model, q):
    """:func:`mass_matrix` for one pose: the per-strut rows on Python floats."""
    K = model_constants(model)
    X, Y, Z, phi, theta, psi = q.tolist()
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R, _, e3, _ = platform_motion(cf, sf, ct, st, cp, sp, q, (0.0,) * 6, (0.0,) * 6)
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    m1, l1, m2, l2, Inn, mp = K.m1, K.l1, K.m2, K.l2, K.Inn, K.mp
    lay = K.layout
    spin = lay != 'SS' and K.Iaa != 0.0
    U = K.U or [None] * 6
    px, py, pz = K.rP
    rx, ry, rz = (R00 * px + R01 * py + R02 * pz, R10 * px + R11 * py + R12 * pz,
                  R20 * px + R21 * py + R22 * pz)
    ksum = mp
    S1 = [mp * rx, mp * ry, mp * rz]                                          # m_p r̄ + Σ kᵢRᵢ
    rr = rx * rx + ry * ry + rz * rz
    S2 = [mp * (rr - rx * rx), -mp * rx * ry, -mp * rx * rz,                  # m_p(|r̄|²I − r̄r̄ᵀ) + Σ …
          mp * (rr - ry * ry), -mp * ry * rz, mp * (rr - rz * rz)]
    jrows, w, srows = [], [], []
    for (ax, ay, az), b, u in zip(K.Pa, K.B, U):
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
        M += K.Iaa * (S.T @ S)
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
    (q, q̇ = 0, q̈ = e_j) with G = 0, one call per column.  (..., 6, 6).
    """
    q, = states(q)
    z = np.zeros_like(q)
    cols = []
    for jcol in range(6):
        e = np.zeros_like(q)
        e[..., jcol] = 1.0
        sm = kin.strut_motion(model, q, z, e)
        cols.append(newton_euler(model, sm, gravity=np.zeros(3), q=q).cartesian_forces)
    return np.stack(cols, axis=-1)
