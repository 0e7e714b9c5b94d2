"""The joint-space (78)–(81) and drive forms (86)–(93) of the dynamics, from
M, the bias and the gravity forces.
"""
from __future__ import annotations

import numpy as np

from ._common import solve as _solve, states
from ._inverse import bias_forces, gravity_forces
from ._mass import mass_matrix
from .. import kinematics as kin
from ..model import HexapodModel

__all__ = ['joint_space_dynamics', 'drive_joint_space', 'drive_cartesian']


def _jacobians(model, q, qd):
    """J⁻¹, J (= solve(J⁻¹, I)), dJ⁻¹/dt q̇: (..., 6, 6), (..., 6, 6), (..., 6)."""
    J_inv = kin.inverse_jacobian(model, q)
    J = _solve(J_inv, np.broadcast_to(np.eye(6), J_inv.shape))
    Jd_qd = np.einsum('...ij,...j->...i', kin.inverse_jacobian_rate(model, q, qd), qd)
    return J_inv, J, Jd_qd


def joint_space_dynamics(model: HexapodModel, q, qd, gravity=None):
    """(78)–(81): M_j l̈ + N_j + G_j = F (actuator forces, no friction).

    q, qd : (..., 6) [m, rad], [m/s, rad/s].
    Returns M_j (..., 6, 6) = JᵀMJ [kg], N_j (..., 6) = JᵀN − M_j (dJ⁻¹/dt)q̇ [N],
    G_j (..., 6) = JᵀG [N].
    """
    q, qd = states(q, qd)
    M = mass_matrix(model, q)
    h = bias_forces(model, q, qd, gravity)
    G = gravity_forces(model, q, gravity)
    _, J, Jd_qd = _jacobians(model, q, qd)
    JT = np.swapaxes(J, -1, -2)
    M_j = JT @ M @ J                                                                  # (79)
    N_j = np.einsum('...ij,...j->...i', JT, h - G) - np.einsum('...ij,...j->...i', M_j, Jd_qd)  # (80)
    G_j = np.einsum('...ij,...j->...i', JT, G)                                        # (81)
    return M_j, N_j, G_j


def drive_joint_space(model: HexapodModel, q, qd, gravity=None):
    """(86)–(89): M̄_j l̈ + N̄_j + Ḡ_j = τ_m (motor torques, identical drives).

    Returns M̄_j (..., 6, 6) = K_a JᵀMJ + M_a [N·m per m/s²],
    N̄_j (..., 6) = K_a JᵀN + (V_a − K_a JᵀMJ (dJ⁻¹/dt) J) J⁻¹q̇ [N·m],
    Ḡ_j (..., 6) = K_a JᵀG [N·m].
    """
    q, qd = states(q, qd)
    dr = model.drive
    M_j, N_j, G_j = joint_space_dynamics(model, q, qd, gravity)
    ld = kin.strut_rates(model, q, qd)                                                # J⁻¹q̇
    Mbar_j = dr.K_a * M_j + dr.M_a * np.eye(6)                                        # (87)
    # (88): K_a JᵀN − K_a JᵀMJ (dJ⁻¹/dt) J J⁻¹q̇ + V_a J⁻¹q̇ = K_a N_j + V_a l̇
    Nbar_j = dr.K_a * N_j + dr.V_a * ld
    Gbar_j = dr.K_a * G_j                                                             # (89)
    return Mbar_j, Nbar_j, Gbar_j


def drive_cartesian(model: HexapodModel, q, qd, gravity=None):
    """(90)–(93): M_c q̈ + N_c + G_c = τ_m, no forward kinematics needed.

    Returns M_c (..., 6, 6) = K_a JᵀM + M_a J⁻¹, N_c (..., 6) = K_a JᵀN +
    (V_a J⁻¹ + M_a dJ⁻¹/dt) q̇, G_c (..., 6) = K_a JᵀG [N·m; q-conjugate units].
    """
    q, qd = states(q, qd)
    dr = model.drive
    M = mass_matrix(model, q)
    h = bias_forces(model, q, qd, gravity)
    G = gravity_forces(model, q, gravity)
    J_inv, _, Jd_qd = _jacobians(model, q, qd)
    J_invT = np.swapaxes(J_inv, -1, -2)
    JT_M = _solve(J_invT, M)                                                          # Jᵀ M
    JT_NG = _solve(J_invT, np.stack((h - G, G), -1))                                  # Jᵀ N, Jᵀ G
    M_c = dr.K_a * JT_M + dr.M_a * J_inv                                              # (91)
    N_c = dr.K_a * JT_NG[..., 0] + dr.V_a * np.einsum('...ij,...j->...i', J_inv, qd) + dr.M_a * Jd_qd  # (92)
    G_c = dr.K_a * JT_NG[..., 1]                                                      # (93)
    return M_c, N_c, G_c
