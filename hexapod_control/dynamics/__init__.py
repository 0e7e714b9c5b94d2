"""Inverse and forward-dynamics forms of the Stewart platform (docs/equations.md §6–8), numpy only.

Every function takes leading batch dimensions: ``q: (..., 6)`` gives results
of shape ``(..., 6)``, ``(..., 6, 3)`` or ``(..., 6, 6)``.  Frames: every
vector is in W unless stated otherwise; q = [X, Y, Z, φ, θ, ψ] (m, rad).

Two implementations of the same Newton-Euler solve (51)–(75):

* :func:`newton_euler` works from a :class:`~hexapod_control.kinematics.StrutMotion`
  and follows the paper equation by equation.  It is the reference, and the
  entry point of the friction iteration (``tau_a``, ``tau_b``, (110)).
* :func:`inverse_dynamics` (without friction) uses a fused kinematics +
  dynamics path, written once in component form and run either on Python
  floats (single pose: cheaper than numpy calls on 6-vectors) or on
  structure-of-arrays chunks (batches, in cache).  It uses exact simplifications of
  (51)–(61) that need no strut angular velocity: a₁ = (l − l₁)n̈ + 2l̇ṅ + l̈n,
  Nᵢ = nᵢ × (m₁(l − l₁)(a₁ − G) + m₂l₂(a₂ − G) + Ī_nn n̈) + Ī_aa(ṡn + sṅ),
  with s = ωᵢ·nᵢ the strut spin.  The tests hold it to :func:`newton_euler`.

τ, the generalized ("Cartesian") force, is conjugate to q: τ·q̇ = F·l̇ with
F the actuator forces, so τ = J⁻ᵀF = (J⁻¹)ᵀF (74) — no inverse of J⁻¹ needed.
Its last three entries are torques about the Euler-angle axes (N·m).

The mass matrix :func:`mass_matrix` is assembled directly from the kinetic
energy (derivation in its docstring), :func:`mass_matrix_columns` is the
paper's column-by-column construction from Newton-Euler; they must agree.

Friction (§10): the Newton-Euler solution is affine in the friction torques
(110), (109), so the fixed point of ``friction`` re-evaluates only the
torque-linear part (:class:`FrictionResponse`; per strut on floats for one
pose), starting from the fused frictionless solution; every state of a batch
iterates until it has converged itself.  ``friction_guess=`` starts from the
torques of a previous call (``InverseDynamicsResult.friction_tau_a/_b``).

Where the parts live (all re-exported here; import this package, not its
private modules):

* ``_newton_euler`` — :func:`newton_euler`, the reference.
* ``_fast`` — the fused component-form kernel (floats and arrays);
  ``_inverse`` — its entry points :func:`inverse_dynamics`,
  :func:`bias_forces`, :func:`gravity_forces`.
* ``_mass`` — :func:`mass_matrix` and :func:`mass_matrix_columns`.
* ``_drive`` — :func:`joint_space_dynamics`, :func:`drive_joint_space`,
  :func:`drive_cartesian`.
* ``_friction_solve`` — :class:`FrictionResponse`, :func:`solve_friction` and
  the single-pose float fixed point.
* ``_results`` — :class:`Reactions`, :class:`InverseDynamicsResult`,
  ``TERM_KEYS``; ``_common`` — helpers and the per-model constants.
"""
from __future__ import annotations

from ._common import SINGULAR_TOL
from ._drive import drive_cartesian, drive_joint_space, joint_space_dynamics
from ._friction_solve import FrictionResponse, solve_friction
from ._inverse import bias_forces, gravity_forces, inverse_dynamics
from ._mass import mass_matrix, mass_matrix_columns
from ._newton_euler import newton_euler
from ._results import InverseDynamicsResult, Reactions, TERM_KEYS

__all__ = [
    'SINGULAR_TOL', 'Reactions', 'InverseDynamicsResult', 'TERM_KEYS', 'newton_euler',
    'inverse_dynamics', 'mass_matrix', 'mass_matrix_columns', 'bias_forces', 'gravity_forces',
    'joint_space_dynamics', 'drive_joint_space', 'drive_cartesian', 'FrictionResponse',
    'solve_friction',
]
