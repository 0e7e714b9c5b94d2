"""The result types of :mod:`hexapod_control.dynamics` (numpy only)."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

__all__ = ['TERM_KEYS', 'Reactions', 'InverseDynamicsResult', 'REACTION_FIELDS', 'new_result']

TERM_KEYS = ('rigid_inertial', 'actuator_inertial', 'coriolis', 'damping', 'gravity', 'friction')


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


REACTION_FIELDS = tuple(f.name for f in dataclasses.fields(Reactions))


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


def new_result(fields):
    """InverseDynamicsResult(**fields) without the frozen dataclass's 19
    object.__setattr__ calls (on the single-pose hot path); every field given.
    """
    r = object.__new__(InverseDynamicsResult)
    r.__dict__.update(fields)
    return r
