"""The fused kinematics + Newton-Euler path (51)–(75), (82), written once in
component form and run either on Python floats (one pose: cheaper than numpy
calls on 6-vectors) or on structure-of-arrays chunks (batches, in cache).

It uses exact simplifications of (51)–(61) that need no strut angular
velocity: a₁ = (l − l₁)n̈ + 2l̇ṅ + l̈n,
Nᵢ = nᵢ × (m₁(l − l₁)(a₁ − G) + m₂l₂(a₂ − G) + Ī_nn n̈) + Ī_aa(ṡn + sṅ),
with s = ωᵢ·nᵢ the strut spin.  The tests hold it to ``newton_euler``.

A "platform" tuple holds, per pose: R (9 entries, row-major), ω, α (3 each),
from the Euler angles' cosines and sines.  Per-strut quantities are floats
(single pose, one call per strut) or (6, chunk) arrays (batch, one call for
all struts); vectors are 3-tuples of either.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ._common import guard as _guard, model_constants, SINGULAR_TOL, solve as _solve
from ._friction_solve import friction_single_pose
from ._results import TERM_KEYS
from .._linalg import solve_one_list as _solve_small

__all__ = ['CHUNK', 'StrutKinematics', 'StrutForces', 'platform_motion', 'fused']

CHUNK = 2048                   # batch chunk: keeps the (6, chunk) temporaries in cache
_NONE6 = (None,) * 6
_tuple_new = tuple.__new__     # builds the NamedTuples below without their Python-level __new__


class StrutKinematics(NamedTuple):
    """Kinematics of strut i (6)–(20), (37)–(48), W frame, floats or (6, chunk) arrays.

    Ri : Rᵢ = W_R_P ᴾaᵢ, 3-tuple [m].
    n : nᵢ, unit strut vector from bᵢ to aᵢ (9); l : lᵢ [m] (8); il : 1/lᵢ [1/m].
    ld, ldd : l̇ᵢ (11) [m/s], l̈ᵢ (18) [m/s²].
    nd, ndd : ṅᵢ (20) [1/s], n̈ᵢ [1/s²], 3-tuples.
    s, sd : strut spin sᵢ = ωᵢ·nᵢ [rad/s] and its rate ṡᵢ [rad/s²] (0 for SS).
    c : cᵢ = uᵢ × vᵢ (41), 3-tuple (None for SS).
    mu : μᵢ = uᵢ·nᵢ (None for SS).
    v : vᵢ = (uᵢ × nᵢ)/|uᵢ × nᵢ| (37), 3-tuple (None for SS).
    icn : 1/(cᵢ·nᵢ) (None for SS; −1 where singular, see ``singular``).
    singular : |cᵢ·nᵢ| < SINGULAR_TOL (bool or bool array; False for SS).
    """

    Ri: tuple
    n: tuple
    l: object
    il: object
    ld: object
    nd: tuple
    ldd: object
    ndd: tuple
    s: object
    sd: object
    c: tuple | None
    mu: object
    v: tuple | None
    icn: object
    singular: object


class StrutForces(NamedTuple):
    """Per-strut Newton-Euler (51)–(62), (70), W frame, floats or (6, chunk) arrays.

    f_part : m₁(a₁ − G)·nᵢ, the strut's own part of fᵢ (70) [N]; fᵢ = f_part − fᵃᵢ.
    Fn : Fᵢⁿ (61), normal force of the platform on strut i, 3-tuple [N].
    RF : Rᵢ × Fᵢⁿ, its moment about the platform reference point, 3-tuple [N·m].
    m : mᵢ (60), universal joint moment Mᵢ = mᵢcᵢ [N·m] (0 for SS).
    N : Nᵢ (57), 3-tuple [N·m]; a1, a2 : a₁, a₂ (51), (52), 3-tuples [m/s²]
        (N, a1, a2 None for the rigid-inertial and gravity sets).
    """

    f_part: object
    Fn: tuple
    RF: tuple
    m: object
    N: tuple | None = None
    a1: tuple | None = None
    a2: tuple | None = None


def platform_motion(cf, sf, ct, st, cp, sp, q, qd, qdd):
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

    Returns a :class:`StrutKinematics`.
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
    lay = K.layout
    if lay == 'SS':                                                           # (49), (50): no spin
        return _tuple_new(StrutKinematics, ((Rx, Ry, Rz), n, l, il, ld, nd, ldd, ndd, 0.0, 0.0,
                                            None, None, None, None, False))
    ux, uy, uz = u
    if lay == 'SU':                                                           # u fixed in P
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
    if lay == 'US':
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
    return _tuple_new(StrutKinematics, ((Rx, Ry, Rz), n, l, il, ld, nd, ldd, ndd, s, sd,
                                        (cx, cy, cz), mu, (vx, vy, vz), icn, sing))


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
    if K.layout == 'SS':
        return ldd, ndd, 0.0
    nddv = ndd[0] * v[0] + ndd[1] * v[1] + ndd[2] * v[2]
    rhs = 0.0 if K.layout == 'US' else ax * c[0] + ay * c[1] + az * c[2]
    return ldd, ndd, (rhs - mu * nddv) * icn


def _strut_ne(K, g, k, vel, acc):
    """Per-strut Newton-Euler (51)–(62), (70) from the :class:`StrutKinematics` ``k``:
    a :class:`StrutForces`.

    vel False: zero velocities (ld, nd, s unused); acc False: zero accelerations;
    g None: no gravity.
    """
    m1, m2, l2, Iaa, Inn = K.m1, K.m2, K.l2, K.Iaa, K.Inn
    Ri, n, l, il, ld, nd, ldd, ndd, s, sd, c, _, _, icn, _ = k
    nx, ny, nz = n
    e1 = l - K.l1                                                             # lᵢ − l₁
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
    return _tuple_new(StrutForces, (fpart, (Fx, Fy, Fz), RF, m, (Nx, Ny, Nz), (a1x, a1y, a1z),
                                    (a2x, a2y, a2z)))


def _platform_C(K, g, R, w, al, xdd, sF, sRF, sM, vel, acc):
    """(63)–(69): C (6-tuple) from the sums ΣFⁿ, ΣRᵢ × Fⁿ and ΣMᵢ (or None)."""
    mp = K.mp
    R00, R01, R02, R10, R11, R12, R20, R21, R22 = R
    px, py, pz = K.rP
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
    (I00, I01, I02), (I10, I11, I12), (I20, I21, I22) = K.IP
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
    """Per-strut Newton-Euler with gravity only (q̇ = q̈ = 0): :class:`StrutForces`
    (f_part, Fn, RF; m = 0).

    Nᵢ = nᵢ × Xᵢ with Xᵢ = −(m₁(l − l₁) + m₂l₂)G (57), so Nᵢ·nᵢ = 0, mᵢ = 0 (60) and
    Fⁿ = (Nᵢ × nᵢ)/lᵢ = (Xᵢ − (Xᵢ·nᵢ)nᵢ)/lᵢ (61).
    """
    nx, ny, nz = n
    gx, gy, gz = g
    k = -(K.m1 * (l - K.l1) + K.m2 * K.l2)
    gn = gx * nx + gy * ny + gz * nz
    Fx, Fy, Fz = k * (gx - gn * nx) * il, k * (gy - gn * ny) * il, k * (gz - gn * nz) * il
    Rx, Ry, Rz = Ri
    return StrutForces(-K.m1 * gn, (Fx, Fy, Fz),
                       (Ry * Fz - Rz * Fy, Rz * Fx - Rx * Fz, Rx * Fy - Ry * Fx), 0.0)


def _strut_rigid(K, xdd, al, k):
    """Per-strut kinematics + Newton-Euler at q̇ = 0, G = 0 (the rigid-inertial set).

    With zero velocities n̈ ⟂ n, and (51)–(61) reduce to a₁ = (l − l₁)n̈ + l̈n,
    Nᵢ = k′ nᵢ × n̈ᵢ + Ī_aa ṡ nᵢ with k′ = m₁(l − l₁)² + m₂l₂² + Ī_nn, mᵢ = Ī_aa ṡ/(c·n),
    Fⁿ = (k′ n̈ − mᵢ cᵢ × nᵢ)/lᵢ.  Returns :class:`StrutForces` (f_part = m₁l̈, Fn, RF, m).
    """
    Ri, n, l, il, c, mu, v, icn = k.Ri, k.n, k.l, k.il, k.c, k.mu, k.v, k.icn
    ldd, (ax, ay, az), sd = _strut_acc0(K, xdd, al, Ri, n, il, c, mu, v, icn)
    e1 = l - K.l1
    kk = K.m1 * e1 * e1 + K.m2 * K.l2 * K.l2 + K.Inn
    if c is None:
        m = 0.0
        Fx, Fy, Fz = kk * ax * il, kk * ay * il, kk * az * il
    else:
        m = K.Iaa * sd * icn                                                  # (60)
        mm = m * mu                                                           # cᵢ × nᵢ = μᵢvᵢ
        Fx, Fy, Fz = (kk * ax - mm * v[0]) * il, (kk * ay - mm * v[1]) * il, (kk * az - mm * v[2]) * il
    Rx, Ry, Rz = Ri
    return StrutForces(K.m1 * ldd, (Fx, Fy, Fz),
                       (Ry * Fz - Rz * Fy, Rz * Fx - Rx * Fz, Rx * Fy - Ry * Fx), m)


def _id_single(model, q, qd, qdd, g, terms, fric=None):
    """Fused inverse dynamics for one pose, on Python floats.  Returns a dict.

    The platform sums, J₁⁻¹ and τ = J₂⁻ᵀJ₁⁻ᵀF are accumulated in the per-strut
    loops (no intermediate lists); one 6×6 solve per J₁⁻¹ system, one array
    for all per-strut results, whose columns are the returned views.
    """
    K = model_constants(model)
    q, qd, qdd = q.tolist(), qd.tolist(), qdd.tolist()
    gt = tuple(g.tolist())
    cf, sf = math.cos(q[3]), math.sin(q[3])
    ct, st = math.cos(q[4]), math.sin(q[4])
    cp, sp = math.cos(q[5]), math.sin(q[5])
    R, w, e3, al = platform_motion(cf, sf, ct, st, cp, sp, q, qd, qdd)
    su = K.layout == 'SU'
    U = K.U or _NONE6
    Pa, B = K.Pa, K.B
    ks = [_strut_kin(K, R, q, qd, qdd, w, al, Pa[i], B[i], U[i]) for i in range(6)]
    out = []
    J1 = []                                                                   # J₁⁻¹ rows [nᵢ, Rᵢ × nᵢ] (14)
    s0 = s1 = s2 = s3 = s4 = s5 = m0 = m1_ = m2_ = 0.0
    for k in ks:
        r = _strut_ne(K, gt, k, True, True)
        out.append(r)
        Rx, Ry, Rz = k.Ri
        nx, ny, nz = k.n
        J1.append((nx, ny, nz, Ry * nz - Rz * ny, Rz * nx - Rx * nz, Rx * ny - Ry * nx))
        Fn, RF = r.Fn, r.RF
        s0 += Fn[0]
        s1 += Fn[1]
        s2 += Fn[2]
        s3 += RF[0]
        s4 += RF[1]
        s5 += RF[2]
        if su:
            c, mi = k.c, r.m
            m0 += mi * c[0]
            m1_ += mi * c[1]
            m2_ += mi * c[2]
    C = _platform_C(K, gt, R, w, al, qdd, (s0, s1, s2), (s3, s4, s5),
                    (m0, m1_, m2_) if su else None, True, True)
    J1a = np.array(J1)
    if terms:
        # rigid-body inertial set (q̇ = 0, q̈ = J l̈, G = 0): at q̇ = 0 the twist
        # acceleration (ẍ; α) is J₁ l̈ (13), (23).  Gravity set: q̇ = q̈ = 0.
        tw = _solve_small(J1a, [k.ldd for k in ks])                            # NaN: singular J₁⁻¹
        xl, al_l = tw[:3], tw[3:]
        # per strut, on floats: _strut_rigid (with _strut_acc0) and _strut_grav inlined
        # (the batch path calls them; test_batch_equals_one_by_one holds the two together)
        xx, xy, xz = xl
        ax, ay, az = al_l
        gx, gy, gz = gt
        m1, l1, m2l2, Inn, Iaa = K.m1, K.l1, K.m2 * K.l2, K.Inn, K.Iaa
        kk0 = m2l2 * K.l2 + Inn
        lay = K.layout
        fr_parts, fg_parts = [], []
        s0 = s1 = s2 = s3 = s4 = s5 = m0 = m1_ = m2_ = 0.0
        g0 = g1 = g2 = g3 = g4 = g5 = 0.0
        for (Rx, Ry, Rz), (nx, ny, nz), l, il, _, _, _, _, _, _, c, mu, v, icn, _ in ks:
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
                vx, vy, vz = v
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
    m1, m2 = K.m1, K.m2
    m12 = m1 + m2
    M_a, V_a, K_a = K.M_a, K.V_a, K.K_a
    MK, VK = M_a / K_a, V_a / K_a
    gx, gy, gz = gt
    if terms:
        fa, far_, fag_ = zip(*fa)
    dfr = None
    singular = any(k.singular for k in ks)
    if fric is not None and not singular:
        dfr = friction_single_pose(model, K, ks, out, J1a, fa, w, gt, fric)
    dlt = None if dfr is None else dfr.delta
    rows = []
    t0 = t1 = t2 = t3 = t4 = t5 = 0.0                                         # J₁⁻ᵀF
    for i in range(6):
        k, j = ks[i], J1[i]
        nx, ny, nz = k.n
        ld, ldd = k.ld, k.ldd
        f_part, Fn, _, mi, N, a1, a2 = out[i]                                # a StrutForces
        fai = fa[i]
        f0 = f = f_part - fai                                               # (70)
        if dlt is not None:                                                   # friction (110), (109)
            dN, dm, dFn, dfa = dlt.N[i], dlt.m[i], dlt.Fn[i], dlt.fa[i]
            N = (N[0] + dN[0], N[1] + dN[1], N[2] + dN[2])
            Fn = (Fn[0] + dFn[0], Fn[1] + dFn[1], Fn[2] + dFn[2])
            mi = mi + dm
            fai = fai + dfa
            f = f_part - fai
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
                         ld, ldd, mi, float(k.singular), fai, f,
                         M_a * ldd + V_a * ld + K_a * f,                      # (82)
                         fr, MK * ldd, f0 - fr - fg, VK * ld, fg, f - f0))
        else:
            rows.append((*Fn, *N, *a1, *a2, Rax, Ray, Raz,
                         m1 * a1[0] + m2 * a2[0] - Rax - m12 * gx,
                         m1 * a1[1] + m2 * a2[1] - Ray - m12 * gy,
                         m1 * a1[2] + m2 * a2[2] - Raz - m12 * gz,
                         ld, ldd, mi, float(k.singular), fai, f, M_a * ldd + V_a * ld + K_a * f))
    # (74) τ = J₂⁻ᵀ J₁⁻ᵀ F, (J₂⁻¹)ᵀ from (16): one column of the array below
    tau = (t0, t1, t2, t5, cf * t3 + sf * t4, e3[0] * t3 + e3[1] * t4 + e3[2] * t5)
    for i in range(6):
        rows[i] += (tau[i],)
    A = np.array(rows)                                                        # one array, then views
    res = {'strut_forces': A[:, 23], 'cartesian_forces': A[:, -1],
           'axial': A[:, 22], 'normal': A[:, 0:3], 'N': A[:, 3:6], 'a1': A[:, 6:9], 'a2': A[:, 9:12],
           'reaction_a': A[:, 12:15], 'reaction_b': A[:, 15:18], 'ld': A[:, 18], 'ldd': A[:, 19],
           'universal_moments': A[:, 20], 'singular': A[:, 21] != 0.0, 'motor_torques': A[:, 24]}
    if terms:
        res['_F_rigid'], res['_F_grav'] = A[:, 25], A[:, 29]
        res['terms'] = dict(zip(TERM_KEYS, (A[:, 25], A[:, 26], A[:, 27], A[:, 28], A[:, 29],
                                            A[:, 30])))
    if dfr is not None:
        res['_friction'] = dfr
    if singular:
        _mask_singular(res)
    return res


def _mask_singular(res):
    """Set NaN where a universal joint is singular (see :class:`Reactions`)."""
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
    K = model_constants(model)
    Fa = res['axial'][..., None] * n                                          # (62)
    res['reaction_a'] = res['normal'] + Fa
    res['reaction_b'] = K.m1 * res['a1'] + K.m2 * res['a2'] - res['normal'] - Fa \
        - (K.m1 + K.m2) * g                                                   # (111)
    if F.shape[-1] == 3:
        res['_F_rigid'], res['_F_grav'] = F[..., 1], F[..., 2]
    if np.any(res['singular']):
        _mask_singular(res)


def _id_batch(model, q, qd, qdd, g, terms, geo=False):
    """Fused inverse dynamics for a flat batch (B, 6), chunked structure-of-arrays.
    ``geo``: also return what the friction response needs ('_n', '_l', '_Ri',
    '_c', '_icn' (NaN where singular), strut and platform angular velocities '_ws', '_w').
    """
    K = model_constants(model)
    B = q.shape[0]
    nset = 3 if terms else 1
    o = {'strut_forces': np.empty((B, 6, nset)), 'cartesian_forces': np.empty((B, 6, nset)),
         'axial': np.empty((B, 6)), 'normal': np.empty((B, 6, 3)), 'universal_moments': np.empty((B, 6)),
         'N': np.empty((B, 6, 3)), 'a1': np.empty((B, 6, 3)), 'a2': np.empty((B, 6, 3)),
         'singular': np.zeros((B, 6), bool), 'ld': np.empty((B, 6)), 'ldd': np.empty((B, 6)),
         'n': np.empty((B, 6, 3))}
    if geo:
        o.update(_l=np.empty((B, 6)), _Ri=np.empty((B, 6, 3)), _ws=np.empty((B, 6, 3)),
                 _w=np.empty((B, 3)))
        if K.layout != 'SS':
            o.update(_c=np.empty((B, 6, 3)), _icn=np.empty((B, 6)))
    su = K.layout == 'SU'
    gt = tuple(g.tolist())
    for c0 in range(0, B, CHUNK):
        sl = slice(c0, min(c0 + CHUNK, B))
        Q, QD, QDD = q[sl].T, qd[sl].T, qdd[sl].T                             # (6, b) rows
        cf, sf = np.cos(Q[3]), np.sin(Q[3])
        ct, st = np.cos(Q[4]), np.sin(Q[4])
        cp, sp = np.cos(Q[5]), np.sin(Q[5])
        R, w, e3, al = platform_motion(cf, sf, ct, st, cp, sp, Q, QD, QDD)
        k = _strut_kin(K, R, Q, QD, QDD, w, al, K.Pa_c, K.B_c, K.U_c)
        Ri, n, l, il, ld, nd, ldd = k.Ri, k.n, k.l, k.il, k.ld, k.nd, k.ldd
        s, c, icn, sing = k.s, k.c, k.icn, k.singular
        r = _strut_ne(K, gt, k, True, True)
        b = Q.shape[1]

        def sums(r, c=c):
            sF = [x.sum(0) for x in r.Fn]
            sRF = [x.sum(0) for x in r.RF]
            sM = [(r.m * cj).sum(0) for cj in c] if su else None
            return sF, sRF, sM

        Cs = [_platform_C(K, gt, R, w, al, QDD, *sums(r), True, True)]
        fps = [r.f_part]
        rn = (Ri[1] * n[2] - Ri[2] * n[1], Ri[2] * n[0] - Ri[0] * n[2], Ri[0] * n[1] - Ri[1] * n[0])
        J1T = np.empty((b, 6, 6))
        for j, x in enumerate(n + rn):
            J1T[:, j, :] = x.T
        if terms:                                                             # see _id_single
            tw = _solve(np.swapaxes(J1T, -1, -2), ldd.T).T                    # (ẍ; α) = J₁ l̈
            xl, al_l = tw[:3], tw[3:]
            rr = _strut_rigid(K, xl, al_l, k)
            Cs.append(_platform_C(K, None, R, None, al_l, xl, *sums(rr), False, True))
            fps.append(rr.f_part)
            rg = _strut_grav(K, gt, n, l, il, Ri)
            Cs.append(_platform_C(K, gt, R, None, None, None, [x.sum(0) for x in rg.Fn],
                                  [x.sum(0) for x in rg.RF], None, False, False))
            fps.append(rg.f_part)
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
        o['universal_moments'][sl] = np.broadcast_to(r.m, (6, b)).T
        o['singular'][sl] = np.broadcast_to(sing, (6, b)).T
        o['ld'][sl] = ld.T
        o['ldd'][sl] = ldd.T
        vecs = [('normal', r.Fn), ('N', r.N), ('a1', r.a1), ('a2', r.a2), ('n', n)]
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


def fused(model, q, qd, qdd, g, terms, fric=None):
    """Dispatch the fused path on the batch shape; returns a dict of arrays.
    ``fric`` (a ``FrictionRequest`` or None): one pose, solve the friction fixed
    point on floats too (``'_friction'``: a ``FloatFrictionSolution``); a batch,
    also return the geometry of the friction response (see :func:`_id_batch`).
    """
    shape = q.shape[:-1]
    if shape == ():
        return _id_single(model, q, qd, qdd, g, terms, fric)
    res = _id_batch(model, q.reshape(-1, 6), qd.reshape(-1, 6), qdd.reshape(-1, 6), g, terms,
                    geo=fric is not None)
    return {k: v.reshape(shape + v.shape[1:]) for k, v in res.items()}
