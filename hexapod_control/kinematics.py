"""Kinematics of the Stewart platform (docs/equations.md §1, §3–5), numpy only.

Every function takes leading batch dimensions: ``q: (..., 6)`` gives results of
shape ``(..., 6)``, ``(..., 6, 3)``, ``(..., 6, 6)``.  A whole trajectory is one
call.  Arrays returned are new (never views into the model).

Conventions: q = [X, Y, Z, φ, θ, ψ] with x = pₒ in W [m] and z-x-z Euler angles
[rad]; W_R_P = Rz(φ) Rx(θ) Rz(ψ); ω, α in W; strut i goes from the base joint
bᵢ to the platform joint aᵢ, unit vector nᵢ = (aᵢ − bᵢ)/lᵢ.
"""
from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from ._linalg import cross as _cross, solve_one as _solve_small
from .model import HexapodModel

__all__ = [
    'rotation_zxz', 'euler_zxz_from_rotation', 'euler_rate_matrix', 'euler_rate_matrix_dot',
    'angular_velocity', 'angular_acceleration', 'InversePosition', 'inverse_position',
    'strut_lengths', 'inverse_jacobian_parts', 'inverse_jacobian', 'inverse_jacobian_1',
    'inverse_jacobian_2', 'inverse_jacobian_rate', 'strut_rates', 'strut_accelerations',
    'strut_setpoints',
    'StrutMotion', 'strut_motion', 'universal_axes_world', 'FKResult', 'forward_kinematics',
    'FK_OK', 'FK_DIVERGED', 'FK_ITERATION_LIMIT', 'FK_SINGULAR', 'FK_OUT_OF_RANGE',
    'FK_TRIANGLE', 'FK_INVALID', 'FK_REASONS', 'PoseMargins', 'pose_margins', 'Violation',
    'check_pose', 'reachable', 'skew', 'so3_exp',
]


def _dot(a, b):
    """Dot product over the last axis."""
    if a.size + b.size <= 96:
        return (a * b).sum(-1)
    return np.einsum('...k,...k->...', a, b)


def _mv(A, x):
    """Matrix-vector product over leading dimensions: A (..., m, k), x (..., k) -> (..., m)."""
    return np.matmul(A, x[..., None])[..., 0]


def skew(w):
    """Skew-symmetric matrix: w (..., 3) -> (..., 3, 3) [w]× with [w]× v = w × v."""
    w = np.asarray(w, dtype=float)
    z = np.zeros(w.shape[:-1])
    return np.stack((np.stack((z, -w[..., 2], w[..., 1]), -1),
                     np.stack((w[..., 2], z, -w[..., 0]), -1),
                     np.stack((-w[..., 1], w[..., 0], z), -1)), -2)


def so3_exp(w):
    """Rotation matrix of the rotation vector w (..., 3) [rad] (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    A = np.where(small, 1.0 - th ** 2 / 6.0, np.sin(ths) / ths)
    B = np.where(small, 0.5 - th ** 2 / 24.0, (1.0 - np.cos(ths)) / ths ** 2)
    return np.eye(3) + A * K + B * (K @ K)


# ---------------------------------------------------------------------------
# §1 rotation and Euler rates
# ---------------------------------------------------------------------------

def rotation_zxz(euler):
    """(3) W_R_P = Rz(φ)·Rx(θ)·Rz(ψ).

    euler: (..., 3) [φ, θ, ψ] rad  ->  (..., 3, 3); columns are P's axes in W.
    """
    euler = np.asarray(euler, dtype=float)
    if euler.shape == (3,):
        return _rot_single(*euler.tolist())
    c = np.cos(euler)
    s = np.sin(euler)
    cf, ct, cp = c[..., 0], c[..., 1], c[..., 2]
    sf, st, sp = s[..., 0], s[..., 1], s[..., 2]
    R = np.empty(euler.shape[:-1] + (3, 3))
    R[..., 0, 0] = cf * cp - ct * sf * sp
    R[..., 0, 1] = -cf * sp - ct * cp * sf
    R[..., 0, 2] = sf * st
    R[..., 1, 0] = cp * sf + cf * ct * sp
    R[..., 1, 1] = cf * ct * cp - sf * sp
    R[..., 1, 2] = -cf * st
    R[..., 2, 0] = st * sp
    R[..., 2, 1] = cp * st
    R[..., 2, 2] = ct
    return R


def euler_zxz_from_rotation(R, reference=None):
    """Inverse of :func:`rotation_zxz`: R (..., 3, 3) -> (..., 3) [φ, θ, ψ] rad.

    θ is chosen with the sign of ``reference``'s θ (default: θ ≤ 0, the
    working branch of this machine, horizontal platform at θ = −π/2) and every
    angle is shifted by multiples of 2π to lie nearest ``reference``.  At the
    formulation singularity (sin θ ≈ 0) only φ ± ψ is defined: φ is taken from
    ``reference`` (0 if None).
    """
    R = np.asarray(R, dtype=float)
    ct = np.clip(R[..., 2, 2], -1.0, 1.0)
    st_abs = np.hypot(R[..., 0, 2], R[..., 1, 2])
    ref = None if reference is None else np.broadcast_to(np.asarray(reference, float), R.shape[:-2] + (3,))
    sign = -1.0 if ref is None else np.where(ref[..., 1] > 0, 1.0, -1.0)
    theta = np.arctan2(sign * st_abs, ct)
    st = np.sin(theta)
    sing = st_abs < 1e-9
    sts = np.where(sing, 1.0, st)
    phi = np.arctan2(R[..., 0, 2] / sts, -R[..., 1, 2] / sts)
    psi = np.arctan2(R[..., 2, 0] / sts, R[..., 2, 1] / sts)
    if np.any(sing):
        phi_ref = 0.0 if ref is None else ref[..., 0]
        phi = np.where(sing, phi_ref, phi)
        # R00 = cos(φ+ψ) (θ=0) or cos(φ−ψ) (θ=π); R10 = sin(φ ± ψ)
        ang = np.arctan2(R[..., 1, 0], R[..., 0, 0])
        psi = np.where(sing, np.where(ct > 0, ang - phi, phi - ang), psi)
    e = np.stack((phi, theta, psi), axis=-1)
    if ref is not None:
        e = ref + np.remainder(e - ref + np.pi, 2 * np.pi) - np.pi
    return e


def euler_rate_matrix(euler):
    """(4) E(φ, θ): ω = E·(φ̇, θ̇, ψ̇).  euler: (..., 3) rad -> (..., 3, 3)."""
    euler = np.asarray(euler, dtype=float)
    if euler.shape == (3,):
        f, t = float(euler[0]), float(euler[1])
        cf, sf, ct, st = math.cos(f), math.sin(f), math.cos(t), math.sin(t)
        return np.array(((0.0, cf, sf * st), (0.0, sf, -cf * st), (1.0, 0.0, ct)))
    cf, sf = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    ct, st = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    E = np.zeros(euler.shape[:-1] + (3, 3))
    E[..., 2, 0] = 1.0
    E[..., 0, 1] = cf
    E[..., 1, 1] = sf
    E[..., 0, 2] = sf * st
    E[..., 1, 2] = -cf * st
    E[..., 2, 2] = ct
    return E


def euler_rate_matrix_dot(euler, euler_rate):
    """(5) Ė(φ, θ, φ̇, θ̇).  euler, euler_rate: (..., 3) -> (..., 3, 3)."""
    euler = np.asarray(euler, dtype=float)
    euler_rate = np.asarray(euler_rate, dtype=float)
    if euler.shape == (3,) and euler_rate.shape == (3,):
        f, t = float(euler[0]), float(euler[1])
        fd, td = float(euler_rate[0]), float(euler_rate[1])
        cf, sf, ct, st = math.cos(f), math.sin(f), math.cos(t), math.sin(t)
        return np.array(((0.0, -fd * sf, fd * cf * st + td * sf * ct),
                         (0.0, fd * cf, fd * sf * st - td * cf * ct),
                         (0.0, 0.0, -td * st)))
    cf, sf = np.cos(euler[..., 0]), np.sin(euler[..., 0])
    ct, st = np.cos(euler[..., 1]), np.sin(euler[..., 1])
    fd, td = euler_rate[..., 0], euler_rate[..., 1]
    shape = np.broadcast_shapes(euler.shape, euler_rate.shape)[:-1]
    Ed = np.zeros(shape + (3, 3))
    Ed[..., 0, 1] = -fd * sf
    Ed[..., 1, 1] = fd * cf
    Ed[..., 0, 2] = fd * cf * st + td * sf * ct
    Ed[..., 1, 2] = fd * sf * st - td * cf * ct
    Ed[..., 2, 2] = -td * st
    return Ed


def angular_velocity(euler, euler_rate):
    """(4) ω = E·ė in W [rad/s].  euler, euler_rate: (..., 3) -> (..., 3)."""
    return np.einsum('...ij,...j->...i', euler_rate_matrix(euler), euler_rate)


def angular_acceleration(euler, euler_rate, euler_acc):
    """(5) α = E·ë + Ė·ė in W [rad/s²].  All (..., 3) -> (..., 3)."""
    return (np.einsum('...ij,...j->...i', euler_rate_matrix(euler), euler_acc)
            + np.einsum('...ij,...j->...i', euler_rate_matrix_dot(euler, euler_rate), euler_rate))


# ---------------------------------------------------------------------------
# §3 inverse kinematics
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class InversePosition:
    """(6)–(9) at a pose (leading batch shape ``...``).

    R: (..., 3, 3) W_R_P; Ri: (..., 6, 3) platform points relative to pₒ in W
    [m]; a: (..., 6, 3) platform joints in W [m]; L: (..., 6, 3) strut vectors
    aᵢ − bᵢ [m]; l: (..., 6) lengths [m]; n: (..., 6, 3) unit strut vectors.
    """

    R: np.ndarray
    Ri: np.ndarray
    a: np.ndarray
    L: np.ndarray
    l: np.ndarray
    n: np.ndarray


def _rotate_points(R, P):
    """R (..., 3, 3) applied to the rows of P (6, 3): (..., 6, 3).  Uses a
    BLAS contraction for batches (much faster than a plain einsum there).
    """
    if R.ndim == 2:
        return P @ R.T
    return np.einsum('...jk,ik->...ij', R, P, optimize=True)


def _ip_from_R(model, x, R) -> InversePosition:
    Ri = _rotate_points(R, model.platform_points)                     # Rᵢ = W_R_P ᴾaᵢ
    a = x[..., None, :] + Ri                                          # (6)
    L = a - model.base_points                                         # (7)
    l = np.sqrt(np.einsum('...k,...k->...', L, L))                    # (8)
    n = L / l[..., None]                                              # (9)
    return InversePosition(R, Ri, a, L, l, n)


def inverse_position(model: HexapodModel, q) -> InversePosition:
    """Full inverse position kinematics (6)–(9).  q: (..., 6) [X, Y, Z, φ, θ, ψ] in W, m / rad."""
    q = np.asarray(q, dtype=float)
    return _ip_from_R(model, q[..., :3], rotation_zxz(q[..., 3:]))


def _rot_single(phi, theta, psi):
    """(3) for one pose from Python floats: (3, 3)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array(((cf * cp - ct * sf * sp, -cf * sp - ct * cp * sf, sf * st),
                     (cp * sf + cf * ct * sp, cf * ct * cp - sf * sp, -cf * st),
                     (st * sp, cp * st, ct)))


_ONES3 = np.ones(3)


@functools.lru_cache(maxsize=64)
def _platform_cross(model):
    """S (6, 3, 3) with S[i] @ w = ᴾaᵢ × w (constant in P)."""
    S = np.array([[[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]
                  for a in model.platform_points])
    S.setflags(write=False)
    return S


def _single_lengths(model, q, x):
    """Single-pose (6)–(8) in P: (l (6,), ᴾL (6, 3), R (3, 3)); q a list of
    six floats, x = q[:3] as an array.

    With dᵢ = x − bᵢ, ᴾLᵢ = ᴾaᵢ + Rᵀdᵢ and lᵢ = |ᴾLᵢ|: the platform points
    stay constant, which saves work (a fast path).
    """
    R = _rot_single(q[3], q[4], q[5])
    LP = (x - model.base_points) @ R + model.platform_points
    return np.sqrt((LP * LP) @ _ONES3), LP, R


def _single_jacobian(model, l, LP, R, theta, psi):
    """Single-pose J⁻¹ (6, 6) from :func:`_single_lengths`: the angular part of
    row i is (Rᵢ × nᵢ)ᵀE = (ᴾaᵢ × ᴾnᵢ)ᵀ(RᵀE), with RᵀE the z-x-z rate matrix in P.
    """
    nP = LP / l[:, None]                                                  # (9) in P
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    EP = np.array(((st * sp, cp, 0.0), (st * cp, -sp, 0.0), (ct, 0.0, 1.0)))   # RᵀE
    J = np.empty((6, 6))
    J[:, :3] = nP @ R.T                                                   # nᵢ in W
    J[:, 3:] = np.matmul(_platform_cross(model), nP[:, :, None])[:, :, 0] @ EP   # (14)–(16)
    return J


def _lengths_jacobian_single(model, q, want_j=True):
    """Single-pose fast path: (l (6,), J⁻¹ (6, 6) or None); the batched code
    costs several times more for one pose.
    """
    ql = q.tolist()
    l, LP, R = _single_lengths(model, ql, q[:3])
    return l, (_single_jacobian(model, l, LP, R, ql[4], ql[5]) if want_j else None)


def strut_lengths(model: HexapodModel, q):
    """(8) strut lengths l: (..., 6) [m] from q: (..., 6) [X, Y, Z, φ, θ, ψ] in W, m / rad.

    >>> strut_lengths(model, [0.2, 0.3, -0.4, 0.1, -1.4, 0.1]).round(4)   # (31)
    array([3.0508, 3.2323, 3.2997, 3.456 , 3.5797, 3.6935])
    """
    q = np.asarray(q, dtype=float)
    if q.shape == (6,):                   # single pose: skip the batched bookkeeping
        return _lengths_jacobian_single(model, q, want_j=False)[0]
    return _strut_lengths_columns(model, q)


def _strut_lengths_columns(model, q):
    """Batched (8) in structure-of-arrays form: every operation is on one
    coordinate of every pose at once (1-D, contiguous), and no (..., 6, 3)
    temporaries are made; much faster than ``inverse_position(...).l``.
    """
    shape = q.shape[:-1]
    qf = q.reshape(-1, 6).T
    X, Y, Z = qf[0], qf[1], qf[2]
    cf, sf = np.cos(qf[3]), np.sin(qf[3])
    ct, st = np.cos(qf[4]), np.sin(qf[4])
    cp, sp = np.cos(qf[5]), np.sin(qf[5])
    ctsp, ctcp = ct * sp, ct * cp
    R = ((cf * cp - ctsp * sf, -cf * sp - ctcp * sf, sf * st),           # (3)
         (cp * sf + cf * ctsp, cf * ctcp - sf * sp, -cf * st),
         (st * sp, cp * st, ct))
    out = np.empty((6, qf.shape[1]))
    for i, ((px, py, pz), b) in enumerate(zip(model.platform_points.tolist(),
                                              model.base_points.tolist())):
        s = 0.0
        for k, xk in enumerate((X, Y, Z)):
            Lk = R[k][0] * px + R[k][1] * py + R[k][2] * pz + (xk - b[k])   # (6), (7)
            s = s + Lk * Lk
        np.sqrt(s, out=out[i])                                                  # (8)
    return out.T.reshape(shape + (6,))


def _j1_inv(ip: InversePosition):
    """(14) rows [nᵢᵀ, (Rᵢ × nᵢ)ᵀ]: (..., 6, 6)."""
    return np.concatenate((ip.n, _cross(ip.Ri, ip.n)), axis=-1)


def inverse_jacobian_1(model: HexapodModel, q):
    """(14) J₁⁻¹: l̇ = J₁⁻¹ (ẋ; ω).  q: (..., 6) -> (..., 6, 6); ω in W."""
    return _j1_inv(inverse_position(model, q))


def inverse_jacobian_2(q):
    """(16) J₂⁻¹ = blockdiag(I₃, E): (ẋ; ω) = J₂⁻¹ q̇.  q: (..., 6) -> (..., 6, 6)."""
    q = np.asarray(q, dtype=float)
    J2 = np.zeros(q.shape[:-1] + (6, 6))
    J2[..., 0, 0] = J2[..., 1, 1] = J2[..., 2, 2] = 1.0
    J2[..., 3:, 3:] = euler_rate_matrix(q[..., 3:])
    return J2


def inverse_jacobian_parts(model: HexapodModel, q):
    """(J₁⁻¹, J₂⁻¹) at q: (..., 6); each (..., 6, 6)."""
    return inverse_jacobian_1(model, q), inverse_jacobian_2(q)


def _j_inv(ip: InversePosition, E):
    """(15) J⁻¹ = J₁⁻¹J₂⁻¹ = [nᵢᵀ, (Rᵢ × nᵢ)ᵀ E] without forming J₂⁻¹."""
    return np.concatenate((ip.n, _cross(ip.Ri, ip.n) @ E), axis=-1)


def inverse_jacobian(model: HexapodModel, q):
    """(15) the machine's inverse Jacobian J⁻¹ = J₁⁻¹J₂⁻¹: l̇ = J⁻¹ q̇.

    q: (..., 6) [X, Y, Z, φ, θ, ψ] in W, m / rad  ->  (..., 6, 6);
    row i = ∂lᵢ/∂q.
    """
    q = np.asarray(q, dtype=float)
    if q.shape == (6,):
        return _lengths_jacobian_single(model, q)[1]
    return _j_inv(inverse_position(model, q), euler_rate_matrix(q[..., 3:]))


def _twist(q, qd):
    """(ẋ, ω) in W from q, q̇: (..., 6)."""
    return qd[..., :3], angular_velocity(q[..., 3:], qd[..., 3:])


def inverse_jacobian_rate(model: HexapodModel, q, qd):
    """(24)–(26) dJ⁻¹/dt = (dJ₁⁻¹/dt)J₂⁻¹ + J₁⁻¹(dJ₂⁻¹/dt).

    q, qd: (..., 6) pose [m, rad] and its rate [m/s, rad/s] -> (..., 6, 6).
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    ip = inverse_position(model, q)
    E = euler_rate_matrix(q[..., 3:])
    Ed = euler_rate_matrix_dot(q[..., 3:], qd[..., 3:])
    xd, w = _twist(q, qd)
    wR = _cross(w[..., None, :], ip.Ri)                   # ω × Rᵢ
    ad = xd[..., None, :] + wR                            # (10)
    ld = _dot(ad, ip.n)                                   # (11)
    nd = (ad - ld[..., None] * ip.n) / ip.l[..., None]    # (20)
    top = nd                                              # (25) linear part
    rot = _cross(wR, ip.n) + _cross(ip.Ri, nd)            # (25) angular part
    RxN = _cross(ip.Ri, ip.n)
    return np.concatenate((top, rot @ E + RxN @ Ed), axis=-1)


def strut_rates(model: HexapodModel, q, qd):
    """(15) l̇ = J⁻¹ q̇: (..., 6) [m/s].  q, qd: (..., 6)."""
    return np.einsum('...ij,...j->...i', inverse_jacobian(model, q), qd)


def strut_accelerations(model: HexapodModel, q, qd, qdd):
    """(23) l̈ = J⁻¹ q̈ + (dJ⁻¹/dt) q̇: (..., 6) [m/s²].  q, qd, qdd: (..., 6)."""
    return (np.einsum('...ij,...j->...i', inverse_jacobian(model, q), qdd)
            + np.einsum('...ij,...j->...i', inverse_jacobian_rate(model, q, qd), qd))


def strut_setpoints(model: HexapodModel, q, qd, qdd):
    """(l, l̇, l̈) of the struts, each (..., 6) [m, m/s, m/s²], from the pose q and
    its rates q̇, q̈ (..., 6) [X, Y, Z, φ, θ, ψ] in W: the strut vectors
    differentiated directly — Lᵢ = pₒ + Rᵢ − bᵢ, L̇ᵢ = ṗₒ + ω × Rᵢ,
    L̈ᵢ = p̈ₒ + α × Rᵢ + ω × (ω × Rᵢ) with ω (4), α (5); l̇ = nᵢ·L̇ᵢ and
    l̈ = nᵢ·L̈ᵢ + (|L̇ᵢ|² − l̇²)/l — the same values as (8), (15) and (23)
    through the Jacobian, at a fraction of the cost for one sample (the
    servo tick's path).
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = np.asarray(qdd, dtype=float)
    ip = inverse_position(model, q)
    e, ed, edd = q[..., 3:], qd[..., 3:], qdd[..., 3:]
    E = euler_rate_matrix(e)
    Ed = euler_rate_matrix_dot(e, ed)
    w = _mv(E, ed)[..., None, :]                                       # (4)
    al = (_mv(E, edd) + _mv(Ed, ed))[..., None, :]                     # (5)
    Ri = ip.Ri
    wR = _cross(w, Ri)
    Ld = qd[..., None, :3] + wR
    Ldd = qdd[..., None, :3] + _cross(al, Ri) + _cross(w, wR)
    ld = _dot(ip.n, Ld)
    ldd = _dot(ip.n, Ldd) + (_dot(Ld, Ld) - ld * ld) / ip.l
    return ip.l, ld, ldd


# ---------------------------------------------------------------------------
# §5 strut angular motion
# ---------------------------------------------------------------------------

def universal_axes_world(model: HexapodModel, R):
    """uᵢ in W: (..., 6, 3).  Fixed axes (base universal joints) are returned
    as they are; platform-fixed axes are rotated by R = W_R_P (..., 3, 3).
    """
    u = model.joints.universal_axes
    if u is None:
        raise ValueError('the model has no universal joints')
    if model.joints.base == 'universal':                  # read-only, no copy
        return u if np.ndim(R) == 2 else np.broadcast_to(u, np.shape(R)[:-2] + (6, 3))
    return _rotate_points(np.asarray(R), u)


@dataclass(frozen=True)
class StrutMotion:
    """Platform and strut motion at (q, q̇, q̈); leading batch shape ``...``.

    Platform: R (..., 3, 3); omega, alpha (..., 3) [rad/s, rad/s²] in W; xdd (..., 3).
    Platform joints: Ri, a, ad, add (..., 6, 3) [m, m/s, m/s²] in W.
    Struts: l, ld, ldd (..., 6); n, nd (..., 6, 3); omega_s, alpha_s (..., 6, 3)
    strut angular velocity/acceleration in W.
    Universal joints (None for spherical-spherical): u, v, c (..., 6, 3) unit
    axes in W (c = u × v); c_dot_n (..., 6) = cᵢ·nᵢ (→ 0: singular joint);
    omega_u, omega_v, alpha_u, alpha_v (..., 6) the components of (38)/(43)/(47).
    """

    R: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray
    xdd: np.ndarray
    Ri: np.ndarray
    a: np.ndarray
    ad: np.ndarray
    add: np.ndarray
    l: np.ndarray
    ld: np.ndarray
    ldd: np.ndarray
    n: np.ndarray
    nd: np.ndarray
    omega_s: np.ndarray
    alpha_s: np.ndarray
    u: np.ndarray | None = None
    v: np.ndarray | None = None
    c: np.ndarray | None = None
    c_dot_n: np.ndarray | None = None
    omega_u: np.ndarray | None = None
    omega_v: np.ndarray | None = None
    alpha_u: np.ndarray | None = None
    alpha_v: np.ndarray | None = None


def strut_motion(model: HexapodModel, q, qd, qdd) -> StrutMotion:
    """Strut lengths, rates, accelerations and angular motion, (10)–(50).

    q, qd, qdd: (..., 6) [X, Y, Z, φ, θ, ψ] in W and their rates (m, rad, s).

    Every layout is solved the same exact way: ṅ = ωᵢ × nᵢ fixes the part of
    ωᵢ normal to the strut, ωᵢ = nᵢ × ṅᵢ + sᵢnᵢ, and the joint fixes the spin
    sᵢ = ωᵢ·nᵢ: spherical-spherical sᵢ = 0 (49); a universal joint forbids
    rotation about cᵢ = uᵢ × vᵢ relative to the body holding uᵢ, so ωᵢ·cᵢ = 0
    at a base joint (38) and ωᵢ·cᵢ = ω·cᵢ at a platform joint (47).  αᵢ is the
    exact time derivative (vᵢ fixed in the strut, uᵢ in its body).  This equals
    the paper's (39)–(48) (with the Note's correction for the platform joint).
    A universal joint with cᵢ·nᵢ = 0 is singular: the result is non-finite
    there, and ``c_dot_n`` says so.
    """
    q = np.asarray(q, dtype=float)
    qd = np.asarray(qd, dtype=float)
    qdd = np.asarray(qdd, dtype=float)
    e, ed, edd = q[..., 3:], qd[..., 3:], qdd[..., 3:]
    ip = inverse_position(model, q)
    n, l, Ri = ip.n, ip.l, ip.Ri
    E = euler_rate_matrix(e)
    Ed = euler_rate_matrix_dot(e, ed)
    w = _mv(E, ed)                                                             # (4)
    al = _mv(E, edd) + _mv(Ed, ed)                                             # (5)
    xd, xdd = qd[..., :3], qdd[..., :3]
    W = w[..., None, :]
    A = al[..., None, :]
    wR = _cross(W, Ri)
    ad = xd[..., None, :] + wR                                                 # (10)
    add = xdd[..., None, :] + _cross(A, Ri) + _cross(W, wR)                    # (17)
    ld = _dot(ad, n)                                                           # (11)
    nd = (ad - ld[..., None] * n) / l[..., None]                               # (20)
    ldd = _dot(add, n) + _dot(ad, nd)                                          # (18)
    ndd = (add - ldd[..., None] * n - 2.0 * ld[..., None] * nd) / l[..., None]  # from L̈ = (l n)¨
    w_perp = _cross(n, nd)                                                     # ωᵢ − (ωᵢ·nᵢ)nᵢ
    a_perp = _cross(n, ndd)
    extra = {}
    if model.layout == 'SS':                                                   # (49), (50)
        omega_s, alpha_s = w_perp, a_perp
    else:
        u = universal_axes_world(model, ip.R)
        v = _cross(u, n)
        v = v / np.sqrt(_dot(v, v))[..., None]                                 # (37)
        c = _cross(u, v)                                                       # (41)
        cn = _dot(c, n)
        base_u = model.joints.base == 'universal'
        # spin from ωᵢ·cᵢ = w_c: 0 for u fixed in W (38), ω·cᵢ for u fixed in P (47)
        wc = 0.0 if base_u else _dot(W, c)
        s = (wc - _dot(w_perp, c)) / cn                                        # spin ωᵢ·nᵢ
        omega_s = w_perp + s[..., None] * n                                    # (38) / (47)
        vd = _cross(omega_s, v)                                                # v fixed in the strut
        cd = _cross(u, vd)                                                     # ċ = u̇ × v + u × v̇
        if not base_u:
            cd = cd + _cross(_cross(W, u), v)                                  # u̇ = ω × u
        wcd = 0.0 if base_u else _dot(A, c) + _dot(W, cd)
        sd = (wcd - _dot(omega_s, cd) - _dot(a_perp, c) - s * _dot(nd, c)) / cn
        alpha_s = a_perp + sd[..., None] * n + s[..., None] * nd               # (43) / (48)
        extra = {'u': u, 'v': v, 'c': c, 'c_dot_n': cn,
                 'omega_u': _dot(omega_s, u), 'omega_v': _dot(omega_s, v),
                 'alpha_u': _dot(alpha_s, u), 'alpha_v': _dot(alpha_s, v)}
    return StrutMotion(R=ip.R, omega=w, alpha=al, xdd=xdd, Ri=Ri, a=ip.a, ad=ad, add=add,
                       l=l, ld=ld, ldd=ldd, n=n, nd=nd, omega_s=omega_s, alpha_s=alpha_s, **extra)


# ---------------------------------------------------------------------------
# §4 forward kinematics (Newton-Raphson)
# ---------------------------------------------------------------------------

FK_OK = 'ok'
FK_DIVERGED = 'diverged'
FK_ITERATION_LIMIT = 'iteration_limit'
FK_SINGULAR = 'singular_jacobian'
FK_OUT_OF_RANGE = 'lengths_out_of_range'
FK_TRIANGLE = 'triangle_inequality'
FK_INVALID = 'invalid_input'
FK_REASONS = (FK_OK, FK_DIVERGED, FK_ITERATION_LIMIT, FK_SINGULAR, FK_OUT_OF_RANGE,
              FK_TRIANGLE, FK_INVALID)


@dataclass(frozen=True)
class FKResult:
    """Result of :func:`forward_kinematics` (batch shape ``...`` of the input).

    q: (..., 6) the solution [m, rad] (the last iterate where not converged:
    never use it unless ``converged``); converged: (...) bool;
    iterations: (...) int updates taken; residual: (...) max |l(q) − l_given| [m];
    reason: (...) str, one of FK_REASONS ('ok' when converged);
    history: (k+1, 6) every iterate, q0 first (single pose only, else None).
    """

    q: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    reason: np.ndarray
    history: np.ndarray | None = None

    def __bool__(self):
        return bool(np.all(self.converged))


@functools.lru_cache(maxsize=64)
def _pair_geometry(model):
    """Pairs (i, j) of struts and the distances |ᴾaᵢ − ᴾaⱼ|, |bᵢ − bⱼ| (15,)."""
    Pa, B = model.platform_points, model.base_points
    i, j = np.triu_indices(6, 1)
    d_a = np.linalg.norm(Pa[i] - Pa[j], axis=-1)
    d_b = np.linalg.norm(B[i] - B[j], axis=-1)
    return i, j, d_a, d_b


def forward_kinematics(model: HexapodModel, lengths, q0, tol: float = 1e-6, max_iter: int = 50,
                       max_step: float = 1.0, min_sin_theta: float = 1e-3,
                       check_range: bool = True) -> FKResult:
    """Forward kinematics by Newton-Raphson (27)–(29).

    lengths: (..., 6) measured strut lengths [m]; q0: (..., 6) initial guess
    [X, Y, Z, φ, θ, ψ] in W (m, rad) — the last estimate in a servo loop.
    Converged when max |l(q) − l_given| < tol [m]; each element of a batch
    iterates on its own.  Update (29): q ← q − J(q)(l(q) − l_given), by a
    linear solve with J⁻¹.  Where |sin θ| < ``min_sin_theta`` (Euler
    formulation singularity) the element switches to an update of the rotation
    matrix with J₁⁻¹ (singularity-free) and its z-x-z angles are extracted at
    the end.  Failure is reported, never raised: ``reason`` says why —
    invalid input (non-finite), lengths out of the strut range (if
    ``check_range``), triangle inequality violated (no assembly can exist),
    singular Jacobian, diverged (non-finite, or farther than ``max_step`` m /
    rad from q0 in any coordinate, or residual growing tenfold), iteration limit.
    """
    lengths = np.asarray(lengths, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    if lengths.shape[-1:] != (6,) or q0.shape[-1:] != (6,):
        raise ValueError(f'lengths and q0 must have shape (..., 6); got {lengths.shape}, {q0.shape}')
    if lengths.shape == (6,) and q0.shape == (6,):
        out = _fk_single(model, lengths, q0, tol, max_iter, max_step, min_sin_theta, check_range)
        if out is not None:
            return out
    shape = np.broadcast_shapes(lengths.shape, q0.shape)[:-1]
    single = shape == ()
    lg = np.broadcast_to(lengths, shape + (6,)).reshape(-1, 6)
    q = np.broadcast_to(q0, shape + (6,)).reshape(-1, 6).copy()
    qs = q.copy()
    nb = q.shape[0]
    reason = np.full(nb, FK_OK, dtype=object)
    converged = np.zeros(nb, bool)
    done = np.zeros(nb, bool)
    iters = np.zeros(nb, int)
    resid = np.full(nb, np.inf)

    bad = ~np.all(np.isfinite(lg), -1) | ~np.all(np.isfinite(q), -1)
    reason[bad] = FK_INVALID
    done |= bad
    if check_range:
        lo, hi = model.strut.length_range
        oor = ~done & np.any((lg < lo) | (lg > hi), -1)
        reason[oor] = FK_OUT_OF_RANGE
        done |= oor
    i, j, d_a, d_b = _pair_geometry(model)
    with np.errstate(invalid='ignore'):
        tri = ~done & (np.any(np.abs(lg[:, i] - lg[:, j]) > d_a + d_b + 1e-12, -1)
                       | np.any(lg <= 0, -1))
    reason[tri] = FK_TRIANGLE
    done |= tri

    R = rotation_zxz(q[:, 3:])
    rmode = np.zeros(nb, bool)               # rotation-matrix update (near sin θ = 0)
    history = [q[0].copy()] if single else None
    r0 = None
    for k in range(max_iter + 1):
        act = np.flatnonzero(~done)
        if act.size == 0:
            break
        qa = q[act]
        Ra = R[act]
        ip = _ip_from_R(model, qa[:, :3], Ra)
        r = ip.l - lg[act]                                               # (27)
        ra = np.max(np.abs(r), -1)
        resid[act] = ra
        if r0 is None:
            r0 = np.full(nb, np.inf)
            r0[act] = np.maximum(ra, tol)
        ok = ra < tol
        converged[act[ok]] = True
        done[act[ok]] = True
        if k == max_iter:
            lim = act[~ok]
            reason[lim] = FK_ITERATION_LIMIT
            done[lim] = True
            break
        grow = ~ok & (ra > 10.0 * r0[act])
        reason[act[grow]] = FK_DIVERGED
        done[act[grow]] = True
        keep = ~ok & ~grow
        act, qa, Ra, r, ip = act[keep], qa[keep], Ra[keep], r[keep], _take(ip, keep)
        if act.size == 0:
            break
        rm = rmode[act] | (np.abs(np.sin(qa[:, 4])) < min_sin_theta)
        rmode[act] = rm
        J1 = _j1_inv(ip)
        Jq = _j_inv(ip, euler_rate_matrix(qa[:, 3:]))
        Jm = np.where(rm[:, None, None], J1, Jq)
        det = np.linalg.det(Jm)
        sing = ~np.isfinite(det) | (np.abs(det) < 1e-12)
        if np.any(sing):
            reason[act[sing]] = FK_SINGULAR
            done[act[sing]] = True
            Jm = np.where(sing[:, None, None], np.eye(6), Jm)
        dq = -np.linalg.solve(Jm, r[..., None])[..., 0]                  # (29)
        qn = qa + dq                                                      # q-update
        Rn = np.where(rm[:, None, None], so3_exp(dq[:, 3:]) @ Ra, rotation_zxz(qn[:, 3:]))
        if np.any(rm):
            qn[rm, 3:] = euler_zxz_from_rotation(Rn[rm], reference=qa[rm, 3:])
        live = ~sing
        q[act[live]] = qn[live]
        R[act[live]] = Rn[live]
        iters[act[live]] += 1
        far = live & (~np.all(np.isfinite(qn), -1) | np.any(np.abs(qn - qs[act]) > max_step, -1))
        reason[act[far]] = FK_DIVERGED
        done[act[far]] = True
        if single and live[0]:
            history.append(q[0].copy())
    reason[converged] = FK_OK
    out = FKResult(q=q.reshape(shape + (6,)), converged=converged.reshape(shape),
                   iterations=iters.reshape(shape), residual=resid.reshape(shape),
                   reason=reason.reshape(shape),
                   history=np.array(history) if single else None)
    if single:
        out = FKResult(q=out.q, converged=np.bool_(converged[0]), iterations=int(iters[0]),
                       residual=float(resid[0]), reason=str(reason[0]), history=out.history)
    return out


def _fk_single(model, lg, q0, tol, max_iter, max_step, min_sin_theta, check_range):
    """Fast path of :func:`forward_kinematics` for one pose with the paper's
    q-update (29).  Returns None to hand over to the general code when
    anything unusual happens (bad input, |sin θ| small, singular J⁻¹, no
    convergence), which then also diagnoses the failure.
    """
    if not math.isfinite(float(lg.sum()) + float(q0.sum())):
        return None
    if check_range:
        lo, hi = model.strut.length_range
        if lg.min() < lo or lg.max() > hi:
            return None
    # no triangle pre-check: a converged solve proves the lengths consistent
    q = q0
    q_list = q0.tolist()
    q0_list = q_list
    history = [q0]
    r0 = None
    for k in range(max_iter + 1):
        if abs(math.sin(q_list[4])) < min_sin_theta:
            return None
        l, LP, R = _single_lengths(model, q_list, q[:3])
        r = l - lg                                                        # (27)
        ra = max(map(abs, r.tolist()))
        if r0 is None:
            r0 = max(ra, tol)
        if ra < tol:
            return FKResult(q=q.copy() if k == 0 else q, converged=np.bool_(True), iterations=k,
                            residual=ra, reason=FK_OK, history=np.array(history))
        if k == max_iter or ra > 10.0 * r0:
            return None
        dq = _solve_small(_single_jacobian(model, l, LP, R, q_list[4], q_list[5]), r)   # (29)
        q = q - dq
        q_list = q.tolist()
        if not all(abs(a - b) <= max_step for a, b in zip(q_list, q0_list)):   # also NaN
            return None
        history.append(q)
    return None


def _take(ip: InversePosition, m) -> InversePosition:
    return InversePosition(ip.R[m], ip.Ri[m], ip.a[m], ip.L[m], ip.l[m], ip.n[m])


# ---------------------------------------------------------------------------
# singularity and reachability
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseMargins:
    """Reachability measures at q (batch shape ``...``).

    l: (..., 6) lengths [m]; det_J_inv, cond_J1_inv: (...) determinant of J⁻¹ and
    2-norm condition number of J₁⁻¹ (configuration singularity when large);
    sin_theta: (...) |sin θ| (formulation singularity at 0);
    c_dot_n: (..., 6) |cᵢ·nᵢ| of universal joints (None for SS);
    base_angle, platform_angle: (..., 6) angle of each strut from its home
    direction at the base (in W) and at the platform (in P) [rad].
    """

    l: np.ndarray
    det_J_inv: np.ndarray
    cond_J1_inv: np.ndarray
    sin_theta: np.ndarray
    c_dot_n: np.ndarray | None
    base_angle: np.ndarray
    platform_angle: np.ndarray


def pose_margins(model: HexapodModel, q) -> PoseMargins:
    """Singularity and range measures, vectorised.  q: (..., 6) in W, m / rad."""
    q = np.asarray(q, dtype=float)
    ip = inverse_position(model, q)
    E = euler_rate_matrix(q[..., 3:])
    J1 = _j1_inv(ip)
    cond = np.linalg.cond(J1)
    det = np.linalg.det(_j_inv(ip, E))
    cn = None
    if model.layout != 'SS':
        u = universal_axes_world(model, ip.R)
        v = _cross(u, ip.n)
        v = v / np.linalg.norm(v, axis=-1, keepdims=True)
        cn = np.abs(_dot(_cross(u, v), ip.n))
    home = inverse_position(model, model.home_pose)
    base_angle = np.arccos(np.clip(_dot(ip.n, home.n), -1, 1))
    n_p = np.einsum('...ji,...kj->...ki', ip.R, ip.n)                  # nᵢ in P
    n_p_home = home.n @ home.R
    platform_angle = np.arccos(np.clip(_dot(n_p, n_p_home), -1, 1))
    return PoseMargins(l=ip.l, det_J_inv=det, cond_J1_inv=cond, sin_theta=np.abs(np.sin(q[..., 4])),
                       c_dot_n=cn, base_angle=base_angle, platform_angle=platform_angle)


@dataclass(frozen=True)
class Violation:
    """One violated limit: ``code`` (stable, machine-readable), ``strut`` (1-6
    or None), the offending ``value`` and its ``limit``, and a message.
    """

    code: str
    strut: int | None
    value: float
    limit: float
    message: str


POSE_NON_FINITE = 'NON_FINITE'
POSE_STRUT_TOO_SHORT = 'STRUT_TOO_SHORT'
POSE_STRUT_TOO_LONG = 'STRUT_TOO_LONG'
POSE_FORMULATION_SINGULARITY = 'FORMULATION_SINGULARITY'
POSE_CONFIGURATION_SINGULARITY = 'CONFIGURATION_SINGULARITY'
POSE_UNIVERSAL_SINGULARITY = 'UNIVERSAL_JOINT_SINGULARITY'
POSE_BASE_JOINT_ANGLE = 'BASE_JOINT_ANGLE'
POSE_PLATFORM_JOINT_ANGLE = 'PLATFORM_JOINT_ANGLE'


def check_pose(model: HexapodModel, q) -> list[Violation]:
    """Every violated limit at a single pose q: (6,) in W, m / rad.  [] = reachable.

    Checks the strut length range, |sin θ| ≥ limits.min_sin_theta,
    cond(J₁⁻¹) ≤ limits.max_condition, |cᵢ·nᵢ| ≥ limits.min_universal_margin
    and, when set, the joint angle limits.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise ValueError(f'q must have shape (6,), got {q.shape}')
    if not np.all(np.isfinite(q)):
        return [Violation(POSE_NON_FINITE, None, float('nan'), float('nan'), 'pose is not finite')]
    m = pose_margins(model, q)
    lim = model.limits
    lo, hi = model.strut.length_range
    out = []
    for i in range(6):
        if m.l[i] < lo:
            out.append(Violation(POSE_STRUT_TOO_SHORT, i + 1, float(m.l[i]), float(lo),
                                 f'strut {i + 1} length {m.l[i]:.4f} m < min {lo} m'))
        if m.l[i] > hi:
            out.append(Violation(POSE_STRUT_TOO_LONG, i + 1, float(m.l[i]), float(hi),
                                 f'strut {i + 1} length {m.l[i]:.4f} m > max {hi} m'))
    if m.sin_theta < lim.min_sin_theta:
        out.append(Violation(POSE_FORMULATION_SINGULARITY, None, float(m.sin_theta), lim.min_sin_theta,
                             f'|sin θ| = {m.sin_theta:.4f} < {lim.min_sin_theta} (z-x-z singularity)'))
    if not m.cond_J1_inv <= lim.max_condition:
        out.append(Violation(POSE_CONFIGURATION_SINGULARITY, None, float(m.cond_J1_inv), lim.max_condition,
                             f'cond(J1_inv) = {m.cond_J1_inv:.3g} > {lim.max_condition:g}'))
    if m.c_dot_n is not None:
        for i in np.flatnonzero(~(m.c_dot_n >= lim.min_universal_margin)):
            out.append(Violation(POSE_UNIVERSAL_SINGULARITY, int(i) + 1, float(m.c_dot_n[i]),
                                 lim.min_universal_margin,
                                 f'universal joint {i + 1}: |c·n| = {m.c_dot_n[i]:.4f} < '
                                 f'{lim.min_universal_margin}'))
    for code, ang, amax, where in ((POSE_BASE_JOINT_ANGLE, m.base_angle, lim.base_joint_angle_max, 'base'),
                                   (POSE_PLATFORM_JOINT_ANGLE, m.platform_angle,
                                    lim.platform_joint_angle_max, 'platform')):
        if amax is None:
            continue
        for i in np.flatnonzero(ang > amax):
            out.append(Violation(code, int(i) + 1, float(ang[i]), amax,
                                 f'strut {i + 1} {where} joint angle {ang[i]:.3f} rad > {amax} rad'))
    return out


def reachable(model: HexapodModel, q):
    """Vectorised ``check_pose(model, q) == []``: q (..., 6) -> (...) bool."""
    q = np.asarray(q, dtype=float)
    m = pose_margins(model, q)
    lim = model.limits
    lo, hi = model.strut.length_range
    ok = np.all((m.l >= lo) & (m.l <= hi), -1) & (m.sin_theta >= lim.min_sin_theta)
    ok &= m.cond_J1_inv <= lim.max_condition
    if m.c_dot_n is not None:
        ok &= np.all(m.c_dot_n >= lim.min_universal_margin, -1)
    if lim.base_joint_angle_max is not None:
        ok &= np.all(m.base_angle <= lim.base_joint_angle_max, -1)
    if lim.platform_joint_angle_max is not None:
        ok &= np.all(m.platform_angle <= lim.platform_joint_angle_max, -1)
    return ok & np.all(np.isfinite(q), -1)
