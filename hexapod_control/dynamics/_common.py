"""Helpers shared by the modules of :mod:`hexapod_control.dynamics` (numpy only).

Private to the subpackage: the argument checks of the public entry points,
the NaN-instead-of-raise solve, the per-model constants of the fused paths
(:class:`ModelConstants`) and the singular-joint guard.
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from .. import kinematics as kin
from ..model import HexapodModel

__all__ = ['SINGULAR_TOL', 'ModelConstants', 'model_constants', 'gravity_vector', 'solve',
           'E_from_R', 'guard', 'dot', 'states']

SINGULAR_TOL = 1e-9            # |cᵢ·nᵢ| below this: universal joint singular (60)


def dot(a, b):
    """a·b over the last axis, (..., k) · (..., k) -> (...)."""
    return np.einsum('...k,...k->...', a, b)


class ModelConstants(NamedTuple):
    """Per-model constants of the fused paths, as Python floats and tuples
    (single pose) and (6, 1) columns (batches).  SI units.

    layout : 'US', 'SU' or 'SS' (base joint, platform joint).
    M_a, V_a, K_a : the drive's (83) inertia [N·m per m/s²], (84) damping
        [N·m per m/s] and (85) force-to-motor-torque ratio [N·m/N].
    m1, l1 : m₁ [kg], mass of strut part 1 (moving, with the nut), and l₁ [m],
        its centre of mass from the platform joint aᵢ (51).
    m2, l2 : m₂ [kg], l₂ [m], the same for part 2 (fixed), from the base joint bᵢ (52).
    Iaa, Inn : Ī_aa = Ī_aa1 + Ī_aa2, Ī_nn = Ī_nn1 + Ī_nn2, the strut's axial and
        normal moments of inertia [kg·m²] (58).
    mp : m_p, platform mass [kg].
    rP : ᴾr̄, platform centre of mass in P, 3-tuple [m] (66).
    IP : ᴾĪ_p, platform inertia about its centre of mass in P, 3×3 nested tuple [kg·m²] (67).
    Pa : six 3-tuples ᴾaᵢ, platform joints in P [m].
    B : six 3-tuples bᵢ, base joints in W [m].
    U : six 3-tuples uᵢ, the universal joints' fixed axes (in W at the base,
        in P at the platform), or None (spherical at both ends).
    Pa_c, B_c, U_c : Pa, B, U as three (6, 1) column arrays (x, y, z), for the
        batched path (U_c None when U is).
    """

    layout: str
    M_a: float
    V_a: float
    K_a: float
    m1: float
    l1: float
    m2: float
    l2: float
    Iaa: float
    Inn: float
    mp: float
    rP: tuple
    IP: tuple
    Pa: list
    B: list
    U: list | None
    Pa_c: tuple
    B_c: tuple
    U_c: tuple | None


@functools.lru_cache(maxsize=64)
def model_constants(model: HexapodModel) -> ModelConstants:
    """The :class:`ModelConstants` of ``model`` (cached: the model is immutable)."""
    p1, p2 = model.strut.moving_part, model.strut.fixed_part
    u = model.joints.universal_axes
    dr = model.drive
    return ModelConstants(
        layout=model.layout, M_a=dr.M_a, V_a=dr.V_a, K_a=dr.K_a,
        m1=p1.mass, l1=p1.com_distance, m2=p2.mass, l2=p2.com_distance,
        Iaa=p1.inertia_axial + p2.inertia_axial, Inn=p1.inertia_normal + p2.inertia_normal,
        mp=model.platform.mass, rP=tuple(model.platform.center_of_mass.tolist()),
        IP=tuple(tuple(r) for r in model.platform.inertia.tolist()),
        Pa=[tuple(r) for r in model.platform_points.tolist()],
        B=[tuple(r) for r in model.base_points.tolist()],
        U=None if u is None else [tuple(r) for r in u.tolist()],
        Pa_c=tuple(model.platform_points[:, k:k + 1].copy() for k in range(3)),
        B_c=tuple(model.base_points[:, k:k + 1].copy() for k in range(3)),
        U_c=None if u is None else tuple(u[:, k:k + 1].copy() for k in range(3)),
    )


def gravity_vector(model, gravity):
    """The gravity argument -> (3,) in W [m/s²]: None/True model's, False zeros, else the vector."""
    if gravity is None or gravity is True:
        return np.asarray(model.gravity, dtype=float)
    if gravity is False:
        return np.zeros(3)
    g = np.asarray(gravity, dtype=float)
    if g.shape != (3,):
        raise ValueError(f'gravity must be a bool or have shape (3,), got {g.shape}')
    return g


def solve(A, b):
    """The x of A x = b, as numpy.linalg does it (b (..., 6) or (..., 6, k)); an exactly
    singular matrix gives NaN for that element instead of raising.
    """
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


def E_from_R(R):
    """E(φ, θ) (4) from W_R_P on the working branch θ ≤ 0 (used only when
    :func:`newton_euler` is not given q).
    """
    e = kin.euler_zxz_from_rotation(R)
    return kin.euler_rate_matrix(e)


def guard(rho, tol):
    """(ρ or 1 where singular, singular flag) for a float or an array."""
    if isinstance(rho, float):
        return (rho, False) if rho >= tol else (1.0, True)
    sing = ~(rho >= tol)
    return np.where(sing, 1.0, rho), sing


def states(*arrays):
    """The state arguments as float arrays: as given when all are (6,), else
    broadcast together to (..., 6), contiguous.
    """
    out = [np.asarray(a, dtype=float) for a in arrays]
    if all(a.shape == (6,) for a in out):
        return out
    out = np.broadcast_arrays(*out)
    if out[0].shape[-1:] != (6,):
        raise ValueError(f'q, qd, qdd must have shape (..., 6), got {out[0].shape}')
    return [np.ascontiguousarray(a) for a in out]
