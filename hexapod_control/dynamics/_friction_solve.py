"""Friction (§10): the Newton-Euler solution is affine in the friction torques
(110), (109), so the fixed point re-evaluates only the torque-linear part:
:class:`FrictionResponse` on numpy batches, :func:`friction_single_pose` on
Python floats for one pose, from the fused frictionless solution.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._common import E_from_R, SINGULAR_TOL, solve as _solve
from ._newton_euler import newton_euler
from ._results import Reactions
from .. import friction as fr
from .. import kinematics as kin
from .._linalg import cross as _cross, solve_one_list as _solve_small

__all__ = ['FrictionResponse', 'solve_friction', 'FrictionRequest', 'FrictionDelta',
           'FloatFrictionSolution', 'friction_single_pose']


class FrictionRequest(NamedTuple):
    """The friction fixed point asked of the single-pose float path.

    options : keywords of ``friction.fixed_point_floats`` (tol, max_iter, omega_eps).
    guess : (tau_a, tau_b), each (6, 3) [N·m] in W, to start from, or None (cold).
    """

    options: dict
    guess: tuple | None


class FrictionDelta(NamedTuple):
    """The torque-linear part of the single-pose solution (see
    :class:`FrictionResponse`), one entry per strut.

    N : six 3-tuples ΔNᵢ = −τ_aᵢ − τ_bᵢ (110) [N·m].
    m : six Δmᵢ (60) [N·m] (0 for SS).
    Fn : six 3-tuples ΔFⁿᵢ (61) [N].
    fa : six Δfᵃᵢ (68) [N].
    """

    N: list
    m: list
    Fn: list
    fa: list


class FloatFrictionSolution(NamedTuple):
    """The single-pose friction fixed point (:func:`friction_single_pose`).

    delta : the :class:`FrictionDelta` at the final torques, or None when the
        frictionless solution was kept (no torque evaluated).
    converged : bool; iterations : int, fixed-point updates used.
    tau_a, tau_b : six 3-tuples each, the torques on strut i at aᵢ and bᵢ [N·m] in W
        (zero at a universal joint end).
    """

    delta: FrictionDelta | None
    converged: bool
    iterations: int
    tau_a: list
    tau_b: list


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
        c, icn None for SS; R (..., 3, 3) only for τ without q.
        """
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
        in components ((k, 6) arrays: no strided (..., 3) arithmetic).
        """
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
            E = E_from_R(self.R)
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


def friction_single_pose(model, K, ks, out, J1a, fa, w, gt, request: FrictionRequest
                         ) -> FloatFrictionSolution:
    """The friction fixed point (§10) for one pose on floats, from the fused
    frictionless solution: :class:`FrictionResponse` written out per strut
    and driven by ``friction.fixed_point_floats``.

    K : the model's ``ModelConstants``; ks, out : the six per-strut
    ``StrutKinematics`` and ``StrutForces`` of the fused path; J1a : (6, 6) J₁⁻¹
    (14); fa : six fᵃᵢ [N]; w : platform ω (3-tuple) [rad/s]; gt : G (3-tuple)
    [m/s²], all in W.
    """
    kw, guess = request.options, request.guess
    m1, m12 = K.m1, K.m1 + K.m2
    gx, gy, gz = gt
    lay = K.layout
    su = lay == 'SU'
    wx, wy, wz = w
    sph_a, sph_b = model.joints.platform == 'spherical', model.joints.base == 'spherical'
    geo, w_a, w_b, f0, Ra0, Rb0 = [], [], [], [], [], []
    for k, r, fai in zip(ks, out, fa):
        n, nd, s = k.n, k.nd, k.s
        nx, ny, nz = n
        wsx = ny * nd[2] - nz * nd[1] + s * nx                                # ωᵢ = nᵢ × ṅᵢ + s nᵢ
        wsy = nz * nd[0] - nx * nd[2] + s * ny
        wsz = nx * nd[1] - ny * nd[0] + s * nz
        w_a.append((wsx - wx, wsy - wy, wsz - wz))                            # ω_r at aᵢ
        w_b.append((wsx, wsy, wsz))                                           # ω_r at bᵢ
        Fn, a1, a2 = r.Fn, r.a1, r.a2
        Ra = (Fn[0] + fai * nx, Fn[1] + fai * ny, Fn[2] + fai * nz)           # (62)
        Ra0.append(Ra)
        Rb0.append((m1 * a1[0] + K.m2 * a2[0] - Ra[0] - m12 * gx,            # (111)
                    m1 * a1[1] + K.m2 * a2[1] - Ra[1] - m12 * gy,
                    m1 * a1[2] + K.m2 * a2[2] - Ra[2] - m12 * gz))
        f0.append(r.f_part - fai)
        geo.append((n, k.il, k.Ri, k.c, k.icn))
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
        return f, Ra, Rb, FrictionDelta([x[0] for x in d], [x[1] for x in d], [x[2] for x in d], dfa)

    if guess is not None:
        guess = (guess[0].tolist() if sph_a else None, guess[1].tolist() if sph_b else None)
    ta, tb, state, conv, it, _, _ = fr.fixed_point_floats(
        forces, w_a if sph_a else None, w_b if sph_b else None, model.friction.coefficient,
        model.friction.ball_radius, guess=guess, **kw)
    return FloatFrictionSolution(state[3], conv, it, ta, tb)
