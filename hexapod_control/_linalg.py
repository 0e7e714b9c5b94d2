"""Small dense linear algebra shared by the core's fast paths (numpy only).

Internal to the package: the core modules (kinematics, dynamics, plant) and
the nodes' gain design use these instead of each other's private helpers.

* :func:`cross` — the cross product over the last axis, (..., 3) × (..., 3).
* :func:`solve_one` / :func:`solve_one_list` — x = A⁻¹b for one small system
  through the LAPACK gufunc behind ``np.linalg.solve`` without its Python
  checks (numpy's private ``_umath_linalg``, the only place that names it);
  an exactly singular A gives non-finite x, never an exception.
* :func:`solve_batch` — the same gufunc over a batch, A (..., n, n), b (..., n, k).
* :func:`expm` — e^Z of a small square matrix.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['cross', 'solve_one', 'solve_one_list', 'solve_batch', 'expm']

_P1 = np.array([1, 2, 0])
_P2 = np.array([2, 0, 1])


def cross(a, b):
    """Cross product over the last axis of a, b: (..., 3) (broadcast), with
    fewer numpy calls than np.cross.
    """
    if a.size + b.size <= 96:                       # a few vectors: fewest numpy calls
        return a[..., _P1] * b[..., _P2] - a[..., _P2] * b[..., _P1]
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


try:  # the LAPACK gufuncs behind np.linalg.solve, without its Python checks
    from numpy.linalg import _umath_linalg as _ul
    _gesv1, _gesv = _ul.solve1, _ul.solve
except (ImportError, AttributeError):  # pragma: no cover - other numpy builds
    _gesv1 = _gesv = None


def solve_one(A, b):
    """Solve one system, x = A⁻¹b: A (n, n), b (n,) → (n,); non-finite x when A
    is singular.
    """
    if _gesv1 is not None:
        with np.errstate(all='ignore'):
            return _gesv1(A, b)
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.full(np.shape(b), np.nan)


def solve_one_list(A, b):
    """:func:`solve_one` for b (n,) or (n, k) (array or nested lists), as a
    list; an exactly singular A gives NaN, never an exception or a warning.
    """
    if _gesv is not None:
        with np.errstate(all='ignore'):                               # singular: NaN, no warning
            x = (_gesv1 if len(b) and not hasattr(b[0], '__len__') else _gesv)(A, b)
        return x.tolist()
    try:
        return np.linalg.solve(A, b).tolist()
    except np.linalg.LinAlgError:
        return np.full(np.shape(b), np.nan).tolist()


# x = A⁻¹b over a batch: A (..., n, n), b (..., n, k) → (..., n, k) (numpy's
# solve rules; LinAlgError on a singular A only where the gufunc is unavailable)
solve_batch = np.linalg.solve if _gesv is None else _gesv


_TAYLOR8 = np.array((1 / 24, 1 / 120, 1 / 720, 1 / 5040, 1 / 40320))
_TAYLOR8_THETA = 0.25     # Σₖ₌₉ θᵏ/k! ≈ 1e-11: the relative truncation of e^X per step


def expm(Z):
    """e^Z of a small square matrix Z (n, n), e.g. hF of a step: Taylor of
    degree 8 by Paterson-Stockmeyer (4 products) on Z/2^s, then s squarings.

    s is chosen with the bound of Al-Mohy & Higham (2009, Thm 4.2):
    ‖Σₖ₌₉ Xᵏ/k!‖ ≤ Σₖ₌₉ αᵏ/k! with α = max(‖X³‖^{1/3}, ‖X⁴‖^{1/4}) (1-norms),
    which follows the spectral radius rather than ‖X‖ for the non-normal
    electromechanical blocks; s makes α ≤ 0.25, a truncation ≤ 1e-11 relative.
    """
    n = Z.shape[0]
    Z2 = Z @ Z
    Z3 = Z2 @ Z
    Z4 = Z2 @ Z2
    alpha = max(float(np.abs(Z3).sum(0).max()) ** (1 / 3), float(np.abs(Z4).sum(0).max()) ** 0.25)
    s = max(0, int(math.ceil(math.log2(alpha / _TAYLOR8_THETA)))) if alpha > _TAYLOR8_THETA else 0
    if s:
        f = 0.5 ** s
        X, X2, X3, X4 = Z * f, Z2 * (f * f), Z3 * f ** 3, Z4 * f ** 4
    else:
        X, X2, X3, X4 = Z, Z2, Z3, Z4
    inner = X4 * _TAYLOR8[4] + X3 * _TAYLOR8[3] + X2 * _TAYLOR8[2] + X * _TAYLOR8[1]
    inner.flat[::n + 1] += _TAYLOR8[0]
    E = X4 @ inner + X3 * (1 / 6) + X2 * 0.5 + X                    # Σₖ₌₁⁸ Xᵏ/k!
    E.flat[::n + 1] += 1.0
    for _ in range(s):
        E = E @ E
    return E
