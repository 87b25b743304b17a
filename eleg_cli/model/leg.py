"""Rigid-body leg: kinematics, M(q), G(q), C(q, q̇)q̇ and heel/toe contact (MODEL.md 1–2).

q = [x1, y1, θ1, q1, q2, q3]: foot CoM (floating base), foot pitch, ankle, knee, hip (rad).
All functions are numba-compiled so that the simulator and the controllers share them.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.model.smallmath import mat_t_vec, weighted_gram

N_Q = 6
N_JOINTS = 3


class LegParams(NamedTuple):
    """Constants of the leg (SI units). Arrays are float64."""

    g: float  # m/s²
    l2: float  # shank length, ankle to knee (m)
    l3: float  # thigh length, knee to hip (m)
    r1: float  # foot CoM ahead of the ankle along the sole (m)
    r2: float  # shank CoM from the ankle (m)
    r3: float  # thigh CoM from the knee (m)
    r4: float  # trunk CoM from the hip (m)
    r_heel: float  # heel behind the foot CoM (m)
    r_toe: float  # toe ahead of the foot CoM (m)
    masses: np.ndarray  # [m1..m4] (kg)
    inertias: np.ndarray  # [J1..J4] about each CoM (kg m²)
    joint_damping: float  # d (N m s/rad)
    contact_stiffness: float  # K_f (N/m)
    contact_damping: float  # D_f (N s/m)
    coulomb_force: float  # F_C (N)
    coulomb_slope: float  # tanh slope (s/m)
    viscous_per_load: float  # c_v (s/m)
    q_min: np.ndarray  # joint lower limits [q1, q2, q3] (rad)
    q_max: np.ndarray  # joint upper limits (rad)


@njit(cache=True)
def link_chain(q, qd, lp):
    """Stacked link CoM poses' Jacobian J = ∂X/∂q (12×6) and the bias J̇q̇ (12).

    X = [x1, y1, θ1, x2, y2, φ2, x3, y3, φ3, x4, y4, φ4]; a link at angle φ runs along
    u(φ) = (−sin φ, cos φ) from its proximal joint.
    """
    return link_chain_into(q, qd, lp, np.empty((12, N_Q)), np.empty(12))


@njit(cache=True, inline="always")
def link_chain_into(q, qd, lp, J, bias):
    """`link_chain` into given arrays (the integrator's tick allocates nothing)."""
    J[:] = 0.0
    bias[:] = 0.0
    th1 = q[2]
    c1 = np.cos(th1)
    s1 = np.sin(th1)
    # absolute angles and rates of shank, thigh, trunk: φ_k depends on θ1 and q1..q_{k+1}
    p2 = th1 + q[3]
    p3 = p2 + q[4]
    p4 = p3 + q[5]
    w2 = qd[2] + qd[3]
    w3 = w2 + qd[4]
    w4 = w3 + qd[5]
    c2, s2, c3, s3, c4, s4 = np.cos(p2), np.sin(p2), np.cos(p3), np.sin(p3), np.cos(p4), np.sin(p4)
    # each CoM = ankle + Σ_k a_k u(φ_k): shank [r2], thigh [l2, r3], trunk [l2, l3, r4]
    J[0, 0] = 1.0
    J[1, 1] = 1.0
    J[2, 2] = 1.0
    for link in range(3):
        row = 3 + 3 * link
        a2 = lp.r2 if link == 0 else lp.l2
        a3 = 0.0 if link == 0 else (lp.r3 if link == 1 else lp.l3)
        a4 = lp.r4 if link == 2 else 0.0
        J[row, 0] = 1.0
        J[row + 1, 1] = 1.0
        # ∂/∂θ1 and ∂/∂q1 see every segment, ∂/∂q2 the thigh and trunk ones, ∂/∂q3 the trunk's
        dx4, dy4 = -a4 * c4, -a4 * s4
        dx3, dy3 = dx4 - a3 * c3, dy4 - a3 * s3
        dx2, dy2 = dx3 - a2 * c2, dy3 - a2 * s2
        J[row, 2] = lp.r1 * s1 + dx2
        J[row + 1, 2] = -lp.r1 * c1 + dy2
        J[row, 3] = dx2
        J[row + 1, 3] = dy2
        J[row, 4] = dx3
        J[row + 1, 4] = dy3
        J[row, 5] = dx4
        J[row + 1, 5] = dy4
        bias[row] = lp.r1 * c1 * qd[2] ** 2 + a2 * s2 * w2**2 + a3 * s3 * w3**2 + a4 * s4 * w4**2
        bias[row + 1] = (
            lp.r1 * s1 * qd[2] ** 2 - a2 * c2 * w2**2 - a3 * c3 * w3**2 - a4 * c4 * w4**2
        )
        for j in range(2, 4 + link):
            J[row + 2, j] = 1.0
    return J, bias


@njit(cache=True)
def link_mass_diagonal(lp):
    """diag(Mc) = [m1, m1, J1, ..., m4, m4, J4]."""
    mc = np.empty(12)
    for k in range(4):
        mc[3 * k] = lp.masses[k]
        mc[3 * k + 1] = lp.masses[k]
        mc[3 * k + 2] = lp.inertias[k]
    return mc


@njit(cache=True)
def mass_matrix(q, lp):
    """M(q) = Jᵀ Mc J (6×6, kg and kg m²)."""
    J, _ = link_chain(q, np.zeros(N_Q), lp)
    mc = link_mass_diagonal(lp)
    return weighted_gram(J, mc)


@njit(cache=True)
def gravity_force(q, lp):
    """Generalized gravity force G(q) = Jᵀ Gc (N, N m); gravity compensation commands −G."""
    J, _ = link_chain(q, np.zeros(N_Q), lp)
    gc = np.zeros(12)
    for k in range(4):
        gc[3 * k + 1] = -lp.masses[k] * lp.g
    return mat_t_vec(J, gc)


@njit(cache=True, inline="always")
def joint_gravity_into(q, lp, out):
    """The joint entries of G(q) (ankle, knee, hip; N m) into `out`, in closed form: what the
    controller compensates every tick, without building J (gravity_force, tested equal)."""
    p2 = q[2] + q[3]
    p3 = p2 + q[4]
    p4 = p3 + q[5]
    s2, s3, s4 = np.sin(p2), np.sin(p3), np.sin(p4)
    m2, m3, m4 = lp.masses[1], lp.masses[2], lp.masses[3]
    trunk = m4 * lp.r4 * s4
    thigh = m3 * lp.r3 * s3 + m4 * lp.l3 * s3 + trunk
    out[2] = lp.g * trunk
    out[1] = lp.g * thigh
    out[0] = lp.g * (m2 * lp.r2 * s2 + (m3 + m4) * lp.l2 * s2 + thigh)
    return out


@njit(cache=True)
def potential_energy(q, lp):
    """Gravitational potential energy Σ m g y (J), for checking G = −∇V."""
    ys = link_com_heights(q, lp)
    v = 0.0
    for k in range(4):
        v += lp.masses[k] * lp.g * ys[k]
    return v


@njit(cache=True)
def link_com_heights(q, lp):
    """y of the foot, shank, thigh and trunk CoM (m)."""
    ys = np.empty(4)
    ya = q[1] - lp.r1 * np.sin(q[2])
    p2 = q[2] + q[3]
    p3 = p2 + q[4]
    p4 = p3 + q[5]
    ys[0] = q[1]
    ys[1] = ya + lp.r2 * np.cos(p2)
    ys[2] = ya + lp.l2 * np.cos(p2) + lp.r3 * np.cos(p3)
    ys[3] = ya + lp.l2 * np.cos(p2) + lp.l3 * np.cos(p3) + lp.r4 * np.cos(p4)
    return ys


@njit(cache=True)
def leg_dynamics_terms(q, qd, lp):
    """M(q), G(q) and the Coriolis/centrifugal force C(q, q̇)q̇ = Jᵀ Mc J̇q̇ in one pass."""
    J, bias = link_chain(q, qd, lp)
    mc = link_mass_diagonal(lp)
    M = weighted_gram(J, mc)
    gc = np.zeros(12)
    for k in range(4):
        gc[3 * k + 1] = -lp.masses[k] * lp.g
    G = mat_t_vec(J, gc)
    Cqd = mat_t_vec(J, mc * bias)
    return M, G, Cqd


@njit(cache=True, inline="always")
def contact_point(i, q, qd, lp):
    """Signed distance d along the sole from the foot CoM (heel i = 0, toe i = 1), position
    and velocity (x, y, ẋ, ẏ) of that contact point."""
    d = -lp.r_heel if i == 0 else lp.r_toe
    c1 = np.cos(q[2])
    s1 = np.sin(q[2])
    return d, q[0] + d * c1, q[1] + d * s1, qd[0] - d * s1 * qd[2], qd[1] + d * c1 * qd[2]


@njit(cache=True, inline="always")
def contact_force(y, xd, yd, lp):
    """Ground reaction (Fx, Fy) of one contact point (N), MODEL.md 2.3, and the slopes
    −∂Fx/∂ẋ, −∂Fy/∂ẏ the integrator treats implicitly; zero above the ground."""
    if y > 0.0:
        return 0.0, 0.0, 0.0, 0.0
    fy = lp.contact_stiffness * (-y)
    slope_y = 0.0
    if yd < 0.0:
        fy += lp.contact_damping * (-yd)
        slope_y = lp.contact_damping
    th = np.tanh(lp.coulomb_slope * xd)
    fx = -lp.coulomb_force * th - lp.viscous_per_load * fy * xd
    slope_x = lp.coulomb_force * lp.coulomb_slope * (1.0 - th * th) + lp.viscous_per_load * fy
    return fx, fy, slope_x, slope_y


@njit(cache=True)
def contact_points(q, qd, lp):
    """Heel and toe positions, velocities and J_GRF (4×6) rows [x_heel, y_heel, x_toe, y_toe]."""
    c1 = np.cos(q[2])
    s1 = np.sin(q[2])
    Jc = np.zeros((4, N_Q))
    pos = np.empty(4)
    vel = np.empty(4)
    for i in range(2):
        d, pos[2 * i], pos[2 * i + 1], vel[2 * i], vel[2 * i + 1] = contact_point(i, q, qd, lp)
        Jc[2 * i, 0] = 1.0
        Jc[2 * i, 2] = -d * s1
        Jc[2 * i + 1, 1] = 1.0
        Jc[2 * i + 1, 2] = d * c1
    return pos, vel, Jc


@njit(cache=True)
def contact_forces(pos, vel, lp):
    """Heel/toe ground reaction forces [Fx_heel, Fy_heel, Fx_toe, Fy_toe] (N), MODEL.md 2.3.

    Also returns the slopes −∂Fx/∂ẋ and −∂Fy/∂ẏ, which the integrator treats implicitly.
    """
    F = np.zeros(4)
    slope = np.zeros(4)
    for i in range(2):
        F[2 * i], F[2 * i + 1], slope[2 * i], slope[2 * i + 1] = contact_force(
            pos[2 * i + 1], vel[2 * i], vel[2 * i + 1], lp
        )
    return F, slope
