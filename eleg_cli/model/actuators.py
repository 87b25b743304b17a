"""Asymmetric compliant actuators: the SEA power branch and the tendon energy storage branch.

MODEL.md 3: τ_pb = k_pb Δ_pb + d_pb Δ̇_pb; a tendon with elongation Δ = p + t·q pulls with
F = max(0, k_p Δ + d_p Δ̇) while taut and never pushes; τ_esb = −Tᵀ F.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.model.smallmath import mat_t_vec, mat_vec


class ActuatorParams(NamedTuple):
    """Constants of the three power branches and the n energy storage branches (SI)."""

    pb_stiffness: float  # k_pb (N m/rad)
    pb_damping: float  # d_pb (N m s/rad)
    pb_gear_ratio: float  # r_m1 (-)
    pb_torque_constant: float  # k_t1 (N m/A), also the back-EMF constant (V s/rad)
    pb_resistance: float  # R1 (Ω)
    pb_rotor_inertia: float  # I_m1 (kg m²)
    pb_motor_damping: float  # d_m1 (N m s/rad, motor side)
    pb_current_max: float  # A
    pb_voltage_max: float  # V
    topology: np.ndarray  # T (n_esb × 3) signed pulley radii (m/rad)
    tendon_stiffness: np.ndarray  # k_p per ESB (N/m)
    tendon_damping: np.ndarray  # d_p per ESB (N s/m)
    esb_ratio: float  # r_m2, gearbox and ball screw (rad/m)
    esb_torque_constant: float  # k_t2 (N m/A)
    esb_resistance: float  # R2 (Ω)
    esb_rotor_inertia: float  # I_m2 (kg m²)
    esb_motor_damping: float  # d_m2 (N m s/rad, motor side)
    esb_current_max: float  # A
    esb_voltage_max: float  # V
    pretension_min: np.ndarray  # per ESB (m)
    pretension_max: np.ndarray  # per ESB (m)


@njit(cache=True)
def tendon_elongations(p, pd, q_joints, qd_joints, topology):
    """Δ = p + T q and Δ̇ = ṗ + T q̇ per tendon (m, m/s)."""
    return p + mat_vec(topology, q_joints), pd + mat_vec(topology, qd_joints)


@njit(cache=True, inline="always")
def tendon_elongation(p, t, q_joints):
    """Δ = p + t·q of one tendon (m), summed as `tendon_elongations` sums it."""
    s = 0.0
    for j in range(q_joints.shape[0]):
        s += t[j] * q_joints[j]
    return p + s


@njit(cache=True, inline="always")
def tendon_force(e, p, pd, q_joints, qd_joints, topology, stiffness, damping):
    """The force of tendon e (N), as `tendon_forces` of `tendon_elongations` computes it, in
    scalars: what every tick asks for each tendon, without temporaries."""
    s = 0.0
    sd = 0.0
    for j in range(q_joints.shape[0]):
        s += topology[e, j] * q_joints[j]
        sd += topology[e, j] * qd_joints[j]
    elong = p[e] + s
    if elong > 0.0:
        return max(0.0, stiffness[e] * elong + damping[e] * (pd[e] + sd))
    return 0.0


@njit(cache=True)
def tendon_forces(elong, elong_rate, stiffness, damping):
    """Unidirectional tendon force (N): k Δ + d Δ̇ while taut, clipped at zero; 0 while slack."""
    n = elong.shape[0]
    F = np.zeros(n)
    for e in range(n):
        if elong[e] > 0.0:
            F[e] = max(0.0, stiffness[e] * elong[e] + damping[e] * elong_rate[e])
    return F


@njit(cache=True)
def esb_joint_torques(F, topology):
    """Net ESB torque on each joint τ_esb = −Tᵀ F (N m)."""
    return -mat_t_vec(topology, F)


@njit(cache=True)
def pb_torques(theta_m, thetad_m, q_joints, qd_joints, ap):
    """SEA output torque on each joint (N m) from the spring deflection θ_m − q."""
    return ap.pb_stiffness * (theta_m - q_joints) + ap.pb_damping * (thetad_m - qd_joints)
