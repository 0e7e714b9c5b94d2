"""Coulomb friction in the spherical joints (docs/equations.md §10, (97)–(111)), numpy only.

The ball of a spherical joint is fixed to the strut, the socket to the
platform (joint aᵢ) or the base (joint bᵢ).  The reaction R on the ball splits
into a normal part N and a friction part F with |F| = μ|N| (99)–(101); F is
normal to the instantaneous screw axis s of the relative rotation ω_r (97) and
normal to N, and the friction torque is τ_f = −(r/|N|) R × F (102), of
magnitude r|F|, opposing ω_r.

Two independent constructions of F are implemented and tested against each
other:

* :func:`coulomb_torque` (used): no auxiliary frame.  With R⊥ = R − (R·s)s,
  ρ = |R⊥|, ê₁ = R⊥/ρ, ê₂ = s × ê₁ and cos γ = |F|/ρ, the root of (105)
  whose torque opposes ω_r is F = |F|(cos γ ê₁ + sin γ ê₂).
* :func:`coulomb_torque_paper`: the paper's frame S = (u, v, s) of (103) and
  the half-angle formula (106), both roots, keeping the one with τ_f·ω_r < 0.
  It switches its reference axis from W's Z to W's X when s is within 0.1 rad
  of Z (the paper's k × s vanishes there).

Special cases (the paper is silent on both):

* |ω_r| → 0: the Coulomb torque is multiplied by |ω_r| / √(|ω_r|² + ω_ε²)
  (``omega_eps``, default 1e-3 rad/s), a smooth regularisation: exactly zero
  torque at rest, full Coulomb torque once the joint slides faster than a few
  ω_ε.  (Stiction is not modelled: inverse dynamics prescribes the motion.)
* |F| > ρ, i.e. R within atan μ of the screw axis (a platform spinning about
  a strut): (106) has no real root.  Reported in ``no_solution``; the torque
  then used is the pivoting-friction limit −r|F|s (dissipative, same
  magnitude), never the square root of a negative number.

With spherical joints at both ends the axial component n·(τ_aᵢ + τ_bᵢ) of the
friction torques is balanced by nothing in this model (a real strut would
start to spin): it is dropped, as in the paper.  Universal joints are
frictionless here.

The fixed point (reactions → torques → reactions): ``dynamics.solve_friction``
from a StrutMotion, :func:`fixed_point` on a given Newton-Euler response
(batches, per state: a state stops when it has converged), and
:func:`fixed_point_floats` for one state on Python floats (what
``dynamics.inverse_dynamics`` uses for a single pose).  All three accept a
starting guess of the torques (warm start).  A state whose reaction sits at
the edge of the friction cone (R ≈ atan μ from the screw axis) can cycle
between the regular root and the pivoting limit: it is reported unconverged.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from ._linalg import cross as _cross

__all__ = ['coulomb_torque', 'coulomb_torque_paper', 'joint_friction_torques',
           'FrictionResult', 'fixed_point', 'fixed_point_floats']

OMEGA_EPS = 1e-3          # rad/s, regularisation of the direction reversal


def _dot(a, b):
    return np.einsum('...k,...k->...', a, b)


def _split(mu, R):
    """(99)–(101): |F| and |N| from |R|.  R (..., 3) -> two (...) arrays [N]."""
    Rn = np.sqrt(_dot(R, R))
    k = 1.0 / np.sqrt(1.0 + mu * mu)
    return mu * k * Rn, k * Rn


def coulomb_torque(R, w_r, mu, radius, omega_eps=OMEGA_EPS):
    """Friction torque on the ball of a spherical joint, (97)–(102).

    R : (..., 3) reaction force on the ball [N], in W.
    w_r : (..., 3) angular velocity of the ball relative to the socket [rad/s], in W.
    mu : friction coefficient [-]; radius : ball radius r [m].
    Returns (tau (..., 3) [N·m] in W, no_solution (...) bool).
    """
    R = np.asarray(R, dtype=float)
    w_r = np.asarray(w_r, dtype=float)
    Rx, Ry, Rz = R[..., 0], R[..., 1], R[..., 2]                       # components: no
    wx, wy, wz = w_r[..., 0], w_r[..., 1], w_r[..., 2]                 # (..., 3) temporaries
    speed = np.sqrt(wx * wx + wy * wy + wz * wz)
    moving = speed > 0.0
    sp = np.where(moving, speed, 1.0)
    sx, sy, sz = wx / sp, wy / sp, wz / sp                             # (97)
    k = 1.0 / np.sqrt(1.0 + mu * mu)
    Rn = np.sqrt(Rx * Rx + Ry * Ry + Rz * Rz)
    F_mag, N_mag = mu * k * Rn, k * Rn                                 # (99)–(101)
    Rs = Rx * sx + Ry * sy + Rz * sz
    px, py, pz = Rx - Rs * sx, Ry - Rs * sy, Rz - Rs * sz              # R⊥
    rho = np.sqrt(px * px + py * py + pz * pz)
    no_sol = moving & (F_mag > rho * (1.0 + 1e-12)) & (F_mag > 0)
    ok = moving & ~no_sol & (rho > 0)
    rho_s = np.where(ok, rho, 1.0)
    e1x, e1y, e1z = px / rho_s, py / rho_s, pz / rho_s
    e2x, e2y, e2z = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x   # s × ê₁
    cg = np.where(ok, F_mag / rho_s, 0.0)
    sg = np.sqrt(np.clip(1.0 - cg * cg, 0.0, None))
    Fx = F_mag * (cg * e1x + sg * e2x)                                 # root of (105) opposing ω_r
    Fy = F_mag * (cg * e1y + sg * e2y)
    Fz = F_mag * (cg * e1z + sg * e2z)
    a = -(radius / np.where(N_mag > 0, N_mag, 1.0))
    reg = speed / np.sqrt(speed * speed + omega_eps * omega_eps)
    piv = -(radius * F_mag)                                            # pivoting-friction limit
    tau = np.empty(np.broadcast_shapes(R.shape, w_r.shape))
    for j, t, sj in ((0, a * (Ry * Fz - Rz * Fy), sx), (1, a * (Rz * Fx - Rx * Fz), sy),
                     (2, a * (Rx * Fy - Ry * Fx), sz)):                # (102)
        t = np.where(no_sol, piv * sj, t)
        tau[..., j] = reg * np.where(moving, t, 0.0)
    return tau, no_sol


def coulomb_torque_paper(R, w_r, mu, radius, omega_eps=OMEGA_EPS):
    """The same torque by the paper's construction (103)–(106); same arguments
    and returns as :func:`coulomb_torque`.  Kept as an independent check.
    """
    R = np.asarray(R, dtype=float)
    w_r = np.asarray(w_r, dtype=float)
    speed = np.sqrt(_dot(w_r, w_r))
    moving = speed > 0.0
    s = w_r / np.where(moving, speed, 1.0)[..., None]                  # (97)
    k = np.broadcast_to(np.array([0.0, 0.0, 1.0]), s.shape)
    near = np.abs(s[..., 2]) > np.cos(0.1)                            # k ∥ s: use W's X instead
    k = np.where(near[..., None], np.array([1.0, 0.0, 0.0]), k)
    u = _cross(k, s)
    u = u / np.sqrt(_dot(u, u))[..., None]                            # (103)
    v = _cross(s, u)
    F_mag, N_mag = _split(mu, R)
    Ru, Rv = _dot(R, u), _dot(R, v)
    disc = Ru * Ru + Rv * Rv - F_mag * F_mag
    no_sol = moving & (disc < -1e-12 * (Ru * Ru + Rv * Rv)) & (F_mag > 0)
    root = np.sqrt(np.clip(disc, 0.0, None))
    N_s = np.where(N_mag > 0, N_mag, 1.0)
    best = None
    for sign in (1.0, -1.0):
        den = Ru + F_mag
        den = np.where(np.abs(den) < 1e-300, 1e-300, den)
        phi = 2.0 * np.arctan((Rv + sign * root) / den)               # (106)
        F = F_mag[..., None] * (np.cos(phi)[..., None] * u + np.sin(phi)[..., None] * v)   # (104)
        tau = -(radius / N_s)[..., None] * _cross(R, F)               # (102)
        if best is None:
            best = tau
        else:                                                          # keep τ·ω_r < 0
            best = np.where((_dot(best, w_r) <= _dot(tau, w_r))[..., None], best, tau)
    best = np.where(no_sol[..., None], -(radius * F_mag)[..., None] * s, best)
    best = np.where(moving[..., None], best, 0.0)
    reg = speed / np.sqrt(speed * speed + omega_eps * omega_eps)
    return reg[..., None] * best, no_sol


def joint_friction_torques(model, sm, reaction_a, reaction_b, omega_eps=OMEGA_EPS):
    """Friction torques on each strut at its spherical joints.

    sm : kinematics.StrutMotion; reaction_a / reaction_b : (..., 6, 3) forces
    on strut i at aᵢ (from the platform) and at bᵢ (from the base) [N] in W.
    Returns (tau_a, tau_b (..., 6, 3) [N·m] in W, no_solution (..., 6, 2) bool
    for the [a, b] joints).  A universal joint end gets zero torque.
    """
    mu, r = model.friction.coefficient, model.friction.ball_radius
    zeros = np.zeros_like(sm.omega_s)
    nos = np.zeros(sm.l.shape + (2,), bool)
    tau_a = tau_b = zeros
    if model.joints.platform == 'spherical':                          # ω_r = ωᵢ − ω at aᵢ
        tau_a, nos[..., 0] = coulomb_torque(reaction_a, sm.omega_s - sm.omega[..., None, :],
                                            mu, r, omega_eps)
    if model.joints.base == 'spherical':                              # ω_r = ωᵢ at bᵢ
        tau_b, nos[..., 1] = coulomb_torque(reaction_b, sm.omega_s, mu, r, omega_eps)
    return tau_a, tau_b, nos


def _coulomb1(Rx, Ry, Rz, wx, wy, wz, mu, radius, omega_eps):
    """:func:`coulomb_torque` for one joint on Python floats: (τx, τy, τz, no_solution)."""
    speed = math.sqrt(wx * wx + wy * wy + wz * wz)
    if not speed > 0.0:
        return (0.0, 0.0, 0.0, False) if speed == 0.0 else (math.nan,) * 3 + (False,)
    sx, sy, sz = wx / speed, wy / speed, wz / speed                     # (97)
    k = 1.0 / math.sqrt(1.0 + mu * mu)
    Rn = math.sqrt(Rx * Rx + Ry * Ry + Rz * Rz)
    F_mag, N_mag = mu * k * Rn, k * Rn                                 # (99)–(101)
    Rs = Rx * sx + Ry * sy + Rz * sz
    px, py, pz = Rx - Rs * sx, Ry - Rs * sy, Rz - Rs * sz
    rho = math.sqrt(px * px + py * py + pz * pz)
    no_sol = F_mag > rho * (1.0 + 1e-12) and F_mag > 0
    if no_sol:                                                         # pivoting-friction limit
        a = -(radius * F_mag)
        tx, ty, tz = a * sx, a * sy, a * sz
    elif rho > 0:
        cg = F_mag / rho
        sg = math.sqrt(max(1.0 - cg * cg, 0.0))
        e1x, e1y, e1z = px / rho, py / rho, pz / rho
        e2x, e2y, e2z = sy * e1z - sz * e1y, sz * e1x - sx * e1z, sx * e1y - sy * e1x
        Fx, Fy, Fz = (F_mag * (cg * e1x + sg * e2x), F_mag * (cg * e1y + sg * e2y),
                      F_mag * (cg * e1z + sg * e2z))                   # root of (105) opposing ω_r
        a = -(radius / (N_mag if N_mag > 0 else 1.0))
        tx, ty, tz = a * (Ry * Fz - Rz * Fy), a * (Rz * Fx - Rx * Fz), a * (Rx * Fy - Ry * Fx)   # (102)
    elif rho == 0.0:
        return 0.0, 0.0, 0.0, False
    else:                                                              # NaN reaction
        return math.nan, math.nan, math.nan, False
    reg = speed / math.sqrt(speed * speed + omega_eps * omega_eps)
    return reg * tx, reg * ty, reg * tz, no_sol


def fixed_point_floats(forces, w_a, w_b, mu, radius, tol=1e-8, max_iter=50, omega_eps=OMEGA_EPS,
                       guess=None):
    """The fixed point of ``dynamics.solve_friction`` for one state, on Python floats.

    forces(tau_a, tau_b) -> (f, R_a, R_b, ...): the Newton-Euler solution with
        the friction torques (lists of six 3-tuples [N·m], or None: zero), f
        six strut forces [N], R_a, R_b six 3-tuples [N], the reactions on the
        struts at aᵢ and bᵢ; ``forces(None, None)`` is the frictionless one.
    w_a, w_b : six 3-tuples, ω_r of the ball relative to the socket at aᵢ / bᵢ
        [rad/s] in W, or None where that end is a (frictionless) universal joint.
    guess : (tau_a, tau_b) or None: the torques to start from (a previous
        solution); None starts from the frictionless reactions.
    Returns (tau_a, tau_b, state, converged, iterations, change, no_solution)
    with ``state`` the last return value of ``forces`` and no_solution six
    (a, b) bool pairs.
    """
    state = forces(*guess) if guess is not None else forces(None, None)
    zero = [(0.0, 0.0, 0.0)] * 6
    tau_a = tau_b = None
    nos = [(False, False)] * 6
    it, conv, change = 0, False, math.inf
    for _ in range(max_iter):
        f_old, Ra, Rb = state[0], state[1], state[2]
        na = nb = (False,) * 6
        if w_a is not None:
            ta = [_coulomb1(*R, *w, mu, radius, omega_eps) for R, w in zip(Ra, w_a)]
            na = [t[3] for t in ta]
            tau_a = [t[:3] for t in ta]
        if w_b is not None:
            tb = [_coulomb1(*R, *w, mu, radius, omega_eps) for R, w in zip(Rb, w_b)]
            nb = [t[3] for t in tb]
            tau_b = [t[:3] for t in tb]
        nos = list(zip(na, nb))
        state = forces(tau_a, tau_b)
        d = [abs(a - b) / (1.0 + abs(a)) for a, b in zip(state[0], f_old)]
        change = math.nan if any(x != x for x in d) else max(d)       # NaN: as numpy's max
        it += 1
        if change < tol:
            conv = True
            break
    return (tau_a or zero, tau_b or zero, state, conv, it, change, nos)


@dataclass(frozen=True)
class FrictionResult:
    """Consistent reactions and friction torques (batch shape ``...``).

    tau_a, tau_b : (..., 6, 3) friction torques on the struts at aᵢ, bᵢ [N·m], W.
    reactions : dynamics.Reactions of the final Newton-Euler solve.
    converged : (...) bool; iterations : (...) int fixed-point updates used;
    change : (...) last change of the strut forces [N];
    no_solution : (..., 6, 2) joints where (106) had no real root.
    """

    tau_a: np.ndarray
    tau_b: np.ndarray
    reactions: object
    converged: np.ndarray
    iterations: np.ndarray
    change: np.ndarray
    no_solution: np.ndarray


def fixed_point(model, lin, omega_s, omega, tol=1e-8, max_iter=50, omega_eps=OMEGA_EPS,
                tau_guess=None, q=None) -> FrictionResult:
    """The iteration of ``dynamics.solve_friction`` on a batch, given the
    Newton-Euler response ``lin`` (``dynamics.FrictionResponse``, batch shape
    ``...``: what the reactions are for given torques) and the angular
    velocities of the struts ``omega_s`` (..., 6, 3) and of the platform
    ``omega`` (..., 3) [rad/s] in W.  Arguments and result as there.
    """
    B, shape = lin.B, lin.shape
    mu, r = model.friction.coefficient, model.friction.ball_radius
    sph_a, sph_b = model.joints.platform == 'spherical', model.joints.base == 'spherical'
    w_s = np.asarray(omega_s, dtype=float).reshape(B, 6, 3)
    w_a = w_s - np.asarray(omega, dtype=float).reshape(B, 1, 3) if sph_a else None   # ω_r at aᵢ
    w_b = w_s if sph_b else None                                                   # ω_r at bᵢ
    tau_a, tau_b = np.zeros((B, 6, 3)), np.zeros((B, 6, 3))
    nos = np.zeros((B, 6, 2), bool)
    if tau_guess is not None:
        ga, gb = (np.broadcast_to(np.asarray(t, dtype=float), shape + (6, 3)).reshape(B, 6, 3)
                  for t in tau_guess)
        F, Ra, Rb = lin.forces(ga if sph_a else None, gb if sph_b else None)
    else:
        F, Ra, Rb = lin.F0.copy(), lin.Ra0.copy(), lin.Rb0.copy()
    iters = np.zeros(B, int)
    conv = np.zeros(B, bool)
    change = np.full(B, np.inf)
    act = np.arange(B)                                                # states still iterating
    with np.errstate(invalid='ignore', divide='ignore'):
        for _ in range(max_iter):
            ta = tb = None
            if sph_a:
                ta, nos[act, :, 0] = coulomb_torque(Ra[act], w_a[act], mu, r, omega_eps)
                tau_a[act] = ta
            if sph_b:
                tb, nos[act, :, 1] = coulomb_torque(Rb[act], w_b[act], mu, r, omega_eps)
                tau_b[act] = tb
            Fk, Ra[act], Rb[act] = lin.forces(ta, tb, act)
            ch = np.max(np.abs(Fk - F[act]) / (1.0 + np.abs(Fk)), axis=-1)
            F[act] = Fk
            change[act] = ch
            iters[act] += 1
            done = ch < tol
            conv[act[done]] = True
            act = act[~done]
            if act.size == 0:
                break
        react = lin.reactions(tau_a if sph_a else None, tau_b if sph_b else None, q=q)
    t6 = shape + (6, 3)
    return FrictionResult(tau_a=tau_a.reshape(t6), tau_b=tau_b.reshape(t6), reactions=react,
                          converged=conv.reshape(shape), iterations=iters.reshape(shape),
                          change=change.reshape(shape), no_solution=nos.reshape(shape + (6, 2)))
