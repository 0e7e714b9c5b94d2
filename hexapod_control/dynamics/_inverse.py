"""The public entry points of the fused path: inverse dynamics with or without
friction, the bias and gravity forces.
"""
from __future__ import annotations

import numpy as np

from ._common import gravity_vector, model_constants, states
from ._fast import fused
from ._friction_solve import FrictionRequest, FrictionResponse, solve_friction
from ._results import InverseDynamicsResult, new_result, REACTION_FIELDS, Reactions
from .. import friction as fr
from .. import kinematics as kin
from ..model import HexapodModel

__all__ = ['inverse_dynamics', 'bias_forces', 'gravity_forces']

_FLOAT_FRICTION_KW = frozenset(('tol', 'max_iter', 'omega_eps'))


def inverse_dynamics(model: HexapodModel, q, qd, qdd, friction=None, terms=True, gravity=None,
                     friction_guess=None, **friction_kw) -> InverseDynamicsResult:
    """Actuator forces and motor torques for the motion (q, q̇, q̈), §6 and (82).

    Parameters
    ----------
    model
        HexapodModel
    q, qd, qdd
        (..., 6) pose [X, Y, Z, φ, θ, ψ] in W [m, rad] and its first
        and second time derivatives.
    friction
        None (on iff model.friction.coefficient > 0), True or False.
        On: the Coulomb joint friction of §10, the fixed point of
        ``friction.solve_friction(model, sm, **friction_kw)`` (tol, max_iter,
        omega_eps, …; a non-default ``gravity`` is passed on as ``gravity=``),
        started from the fused frictionless solution.  One pose: iterated on
        Python floats (``friction.fixed_point_floats``; other ``friction_kw``
        than tol, max_iter, omega_eps take the numpy route).  Off: the fast
        fused path only (no StrutMotion is built).
    terms
        also return the split of the joint force into the terms (78)–(82)
        (two more Newton-Euler sets and one more 6×6 solve;
        control loops that need only the torques pass terms=False).
    gravity
        None/True (model.gravity), False (none), or (3,) in W [m/s²].
    friction_guess
        None, or the friction torques to start the fixed point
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
    q, qd, qdd = states(q, qd, qdd)
    g = gravity_vector(model, gravity)
    use_fr = model.friction.enabled if friction is None else bool(friction)
    fric = None
    if use_fr:
        guess = _friction_guess(friction_guess)
        if _FLOAT_FRICTION_KW.issuperset(friction_kw):                        # else: solve_friction
            fric = FrictionRequest(friction_kw, None if guess is None or q.ndim > 1 else
                                   tuple(np.broadcast_to(np.asarray(t, dtype=float), (6, 3))
                                         for t in guess))
    res = fused(model, q, qd, qdd, g, terms, fric)
    fr_conv = np.ones(q.shape[:-1], bool) if q.ndim > 1 else np.True_
    fr_iter = np.zeros(q.shape[:-1], int) if q.ndim > 1 else 0
    tau_a = tau_b = None
    F_nofr = res['strut_forces']
    tm = res.get('motor_torques')
    if use_fr and '_friction' in res:                                         # one pose, on floats
        sol = res['_friction']
        fr_conv, fr_iter = np.bool_(sol.converged), sol.iterations
        tau_a, tau_b = np.array(sol.tau_a, dtype=float), np.array(sol.tau_b, dtype=float)
    elif use_fr:
        if '_n' in res:
            # a batch: the friction response from the fused solution and its geometry
            lin = FrictionResponse(model, q.shape[:-1], res['_n'], res['_l'], res['_Ri'],
                                   res.get('_c'), res.get('_icn'),
                                   Reactions(**{k: res[k] for k in REACTION_FIELDS}))
            fres = fr.fixed_point(model, lin, res['_ws'], res['_w'], tau_guess=guess, q=q,
                                  **friction_kw)
        else:                                                                 # the reference route
            sm = kin.strut_motion(model, q, qd, qdd)
            if not np.array_equal(g, model.gravity):
                friction_kw = dict(friction_kw, gravity=g)
            friction_kw.setdefault('reactions', Reactions(**{k: res[k] for k in REACTION_FIELDS}))
            fres = solve_friction(model, sm, tau_guess=guess, q=q, **friction_kw)
        rx = fres.reactions
        for key in REACTION_FIELDS:
            res[key] = np.asarray(getattr(rx, key))
        fr_conv = np.asarray(fres.converged)
        fr_iter = np.asarray(fres.iterations)
        tau_a, tau_b = fres.tau_a, fres.tau_b
        tm = None
    F, ld, ldd = res['strut_forces'], res['ld'], res['ldd']
    K = model_constants(model)
    M_a, V_a, K_a = K.M_a, K.V_a, K.K_a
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
    out = {k: res[k] for k in REACTION_FIELDS}
    out.update(ld=res['ld'], ldd=res['ldd'], motor_torques=tm, terms=tt, friction_converged=fr_conv,
               friction_iterations=fr_iter, friction_tau_a=tau_a, friction_tau_b=tau_b)
    return new_result(out)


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
    """Bias forces h = N + G (76): τ at q̈ = 0 without friction, (..., 6) [N, N·m], conjugate to q."""
    q, qd = states(q, qd)
    return fused(model, q, qd, np.zeros_like(q), gravity_vector(model, gravity), False)['cartesian_forces']


def gravity_forces(model: HexapodModel, q, gravity=None):
    """G (76): τ at q̇ = q̈ = 0, (..., 6) [N, N·m], conjugate to q."""
    q, = states(q)
    z = np.zeros_like(q)
    return fused(model, q, z, z, gravity_vector(model, gravity), False)['cartesian_forces']
