"""The whole plant: leg + power branches + energy storage branches, and its integrators.

Generalized positions pos = [q (6), θ_m (3), p (n_esb)], velocities vel of the same layout.
The motor currents are inputs held over a step. `plant_terms` returns the mass matrix, the
force vector and the Jacobian of the damping-like forces, which the semi-implicit step treats
implicitly: (M + h D) Δv = h f (MODEL.md 7).
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.model.actuators import tendon_elongations, tendon_force, tendon_forces
from eleg_cli.model.leg import (
    N_JOINTS,
    N_Q,
    contact_force,
    contact_forces,
    contact_point,
    contact_points,
    leg_dynamics_terms,
    link_chain_into,
    potential_energy,
)
from eleg_cli.model.smallmath import mat_t_vec, solve_spd, solve_spd_in_place, weighted_gram

SCHEME_SEMI_IMPLICIT = 0
SCHEME_RK4 = 1


class StepScratch(NamedTuple):
    """Work arrays of one semi-implicit step, allocated once per run (`new_step_scratch`)."""

    J: np.ndarray  # (12 × 6) link CoM Jacobian
    bias: np.ndarray  # (12) J̇ q̇
    A: np.ndarray  # (6 × 6) the leg's block of M + h D, then its Schur complement
    b: np.ndarray  # (6) the leg's h f, then the Schur right-hand side, then Δv of the leg
    act: np.ndarray  # (3 × (3 + n_esb)) per actuator: h f, diagonal of M + h D, h d_p


def new_step_scratch(n_esb: int) -> StepScratch:
    return StepScratch(
        np.empty((12, N_Q)),
        np.empty(12),
        np.empty((N_Q, N_Q)),
        np.empty(N_Q),
        np.empty((3, N_JOINTS + n_esb)),
    )


@njit(cache=True, inline="always")
def split_state(pos, vel):
    """Views (q, q̇, θ_m, θ̇_m, p, ṗ) of the generalized positions and velocities."""
    m, s = N_Q, N_Q + N_JOINTS
    return pos[:m], vel[:m], pos[m:s], vel[m:s], pos[s:], vel[s:]


@njit(cache=True)
def plant_terms(pos, vel, i_pb, i_esb, lp, ap):
    """Mass matrix M, force f and damping Jacobian D = −∂f/∂v (damping-like part) of the plant."""
    n_esb = ap.topology.shape[0]
    n = N_Q + N_JOINTS + n_esb
    q = pos[:N_Q]
    qd = vel[:N_Q]
    M = np.zeros((n, n))
    D = np.zeros((n, n))
    f = np.zeros(n)

    M6, G, Cqd = leg_dynamics_terms(q, qd, lp)
    M[:N_Q, :N_Q] = M6
    f[:N_Q] = G - Cqd
    for j in range(N_JOINTS):
        f[3 + j] -= lp.joint_damping * qd[3 + j]
        D[3 + j, 3 + j] += lp.joint_damping

    cpos, cvel, Jc = contact_points(q, qd, lp)
    F_grf, slope = contact_forces(cpos, cvel, lp)
    f[:N_Q] += mat_t_vec(Jc, F_grf)
    D[:N_Q, :N_Q] += weighted_gram(Jc, slope)

    # power branches: rotor at index 6 + j, in joint coordinates after the gear
    r2 = ap.pb_gear_ratio * ap.pb_gear_ratio
    rotor_inertia = ap.pb_rotor_inertia * r2
    rotor_damping = ap.pb_motor_damping * r2
    for j in range(N_JOINTS):
        m = N_Q + j
        qj = 3 + j
        M[m, m] = rotor_inertia
        tau = ap.pb_stiffness * (pos[m] - q[qj]) + ap.pb_damping * (vel[m] - qd[qj])
        f[qj] += tau
        f[m] += ap.pb_torque_constant * ap.pb_gear_ratio * i_pb[j] - rotor_damping * vel[m] - tau
        D[m, m] += rotor_damping + ap.pb_damping
        D[qj, qj] += ap.pb_damping
        D[m, qj] -= ap.pb_damping
        D[qj, m] -= ap.pb_damping

    # energy storage branches: slider at index 9 + e
    if n_esb > 0:
        s2 = ap.esb_ratio * ap.esb_ratio
        slider_mass = ap.esb_rotor_inertia * s2
        slider_damping = ap.esb_motor_damping * s2
        p = pos[N_Q + N_JOINTS :]
        pd = vel[N_Q + N_JOINTS :]
        elong, elong_rate = tendon_elongations(p, pd, q[3:], qd[3:], ap.topology)
        F = tendon_forces(elong, elong_rate, ap.tendon_stiffness, ap.tendon_damping)
        for e in range(n_esb):
            s = N_Q + N_JOINTS + e
            M[s, s] = slider_mass
            for j in range(N_JOINTS):
                f[3 + j] -= ap.topology[e, j] * F[e]
            f[s] += (
                ap.esb_torque_constant * ap.esb_ratio * i_esb[e] - slider_damping * vel[s] - F[e]
            )
            D[s, s] += slider_damping
            if F[e] > 0.0:
                # d_p w wᵀ with w = ∂Δ/∂(q, p): non-zero at the joints (t) and the slider (1)
                d = ap.tendon_damping[e]
                for a in (3, 4, 5, s):
                    wa = ap.topology[e, a - 3] if a < s else 1.0
                    for b in (3, 4, 5, s):
                        wb = ap.topology[e, b - 3] if b < s else 1.0
                        D[a, b] += d * wa * wb
    return M, f, D


# Not inlined: a step is long enough that the call costs nothing measurable, while numba copies
# an inlined body (block by block, every variable each time) into each caller: 3.5 s of the
# first run's compile (issue 27).
@njit(cache=True)
def step_semi_implicit(pos, vel, i_pb, i_esb, h, lp, ap, ws):
    """One semi-implicit Euler step in place: damping implicit, springs and gravity explicit,
    (M + h D) Δv = h f with the terms of `plant_terms`.

    Solved by eliminating the actuators: in M + h D each rotor and slider couples to the leg
    only (its own diagonal entry plus a column C into the joints), so with B that diagonal,
    (A − C B⁻¹ Cᵀ) Δv_leg = b_leg − C B⁻¹ b_act is a 6×6 solve and Δv_act = B⁻¹ (b_act − Cᵀ Δv_leg)
    follows entry by entry. The same system as the full 11×11 one, at a fifth of the work.
    `ws` is a `StepScratch`: the step allocates nothing."""
    n_esb = ap.topology.shape[0]
    q = pos[:N_Q]
    qd = vel[:N_Q]
    # the leg: A = M6 = Jᵀ Mc J and b = G − C q̇ = Jᵀ (Gc − Mc J̇q̇), summed row by row of J
    J, bias, A, b = ws.J, ws.bias, ws.A, ws.b
    link_chain_into(q, qd, lp, J, bias)
    A[:] = 0.0  # becomes M6 + h D of the leg, then the Schur complement
    b[:] = 0.0  # becomes h f of the leg, then the Schur right-hand side
    for r in range(12):
        k, axis = r // 3, r % 3
        mc = lp.inertias[k] if axis == 2 else lp.masses[k]
        w = (-lp.masses[k] * lp.g if axis == 1 else 0.0) - mc * bias[r]
        for a in range(N_Q):
            ja = J[r, a]
            if ja != 0.0:
                b[a] += ja * w
                mja = mc * ja
                for c in range(a, N_Q):
                    A[a, c] += mja * J[r, c]
    for a in range(N_Q):
        for c in range(a):
            A[a, c] = A[c, a]
    for j in range(N_JOINTS):
        b[3 + j] -= lp.joint_damping * qd[3 + j]
        A[3 + j, 3 + j] += h * lp.joint_damping
    # heel and toe: J_GRF rows (1, 0, −d sin θ1) for x and (0, 1, d cos θ1) for y
    c1, s1 = np.cos(q[2]), np.sin(q[2])
    for i in range(2):
        d, _, y, xd, yd = contact_point(i, q, qd, lp)
        fx, fy, slope_x, slope_y = contact_force(y, xd, yd, lp)
        jx, jy = -d * s1, d * c1
        b[0] += fx
        b[1] += fy
        b[2] += jx * fx + jy * fy
        hx, hy = h * slope_x, h * slope_y
        A[0, 0] += hx
        A[1, 1] += hy
        A[0, 2] += hx * jx
        A[2, 0] += hx * jx
        A[1, 2] += hy * jy
        A[2, 1] += hy * jy
        A[2, 2] += hx * jx * jx + hy * jy * jy
    for a in range(N_Q):
        b[a] *= h

    # power branches: rotor m = 6 + j couples to joint 3 + j through the SEA damping
    r2 = ap.pb_gear_ratio * ap.pb_gear_ratio
    rotor_inertia = ap.pb_rotor_inertia * r2
    rotor_damping = ap.pb_motor_damping * r2
    c_pb = h * ap.pb_damping
    act = ws.act
    b_act = act[0]  # h f of each actuator
    B_act = act[1]  # its diagonal entry of M + h D
    hd_esb = act[2, N_JOINTS:]  # h d_p of each taut tendon: its slider's coupling to the joints
    for j in range(N_JOINTS):
        m = N_Q + j
        qj = 3 + j
        tau = ap.pb_stiffness * (pos[m] - q[qj]) + ap.pb_damping * (vel[m] - qd[qj])
        b[qj] += h * tau
        f_m = ap.pb_torque_constant * ap.pb_gear_ratio * i_pb[j] - rotor_damping * vel[m] - tau
        B = rotor_inertia + h * (rotor_damping + ap.pb_damping)
        A[qj, qj] += c_pb - c_pb * c_pb / B  # own damping, minus C B⁻¹ Cᵀ with C = −h d
        b[qj] += c_pb * h * f_m / B
        b_act[j] = h * f_m
        B_act[j] = B

    # energy storage branches: slider s = 9 + e couples to the joints its tendon spans
    if n_esb > 0:
        s2 = ap.esb_ratio * ap.esb_ratio
        slider_mass = ap.esb_rotor_inertia * s2
        slider_damping = ap.esb_motor_damping * s2
        p = pos[N_Q + N_JOINTS :]
        pd = vel[N_Q + N_JOINTS :]
        q_j, qd_j = q[3:], qd[3:]
        for e in range(n_esb):
            s = N_Q + N_JOINTS + e
            F = tendon_force(
                e, p, pd, q_j, qd_j, ap.topology, ap.tendon_stiffness, ap.tendon_damping
            )
            for j in range(N_JOINTS):
                b[3 + j] -= h * ap.topology[e, j] * F
            f_s = ap.esb_torque_constant * ap.esb_ratio * i_esb[e] - slider_damping * vel[s] - F
            hd = h * ap.tendon_damping[e] if F > 0.0 else 0.0  # d_p w wᵀ, w = (t, 1)
            B = slider_mass + h * slider_damping + hd
            t = ap.topology[e]
            for a in range(N_JOINTS):
                b[3 + a] -= hd * t[a] * h * f_s / B  # C = h d_p t at the joints
                for c in range(N_JOINTS):
                    A[3 + a, 3 + c] += (hd - hd * hd / B) * t[a] * t[c]
            hd_esb[e] = hd
            b_act[N_JOINTS + e] = h * f_s
            B_act[N_JOINTS + e] = B

    solve_spd_in_place(A, b)
    dv_leg = b
    for j in range(N_JOINTS):
        vel[N_Q + j] += (b_act[j] + c_pb * dv_leg[3 + j]) / B_act[j]
    for e in range(n_esb):
        acc = b_act[N_JOINTS + e]
        for a in range(N_JOINTS):
            acc -= hd_esb[e] * ap.topology[e, a] * dv_leg[3 + a]
        vel[N_Q + N_JOINTS + e] += acc / B_act[N_JOINTS + e]
    for a in range(N_Q):
        vel[a] += dv_leg[a]
    for i in range(pos.shape[0]):
        pos[i] += h * vel[i]


@njit(cache=True)
def _acceleration(pos, vel, i_pb, i_esb, lp, ap):
    M, f, _ = plant_terms(pos, vel, i_pb, i_esb, lp, ap)
    return solve_spd(M, f)


# RK4 allocates its stages, so it keeps numba's reference counting (`_nrt=True`) when a loop
# compiled without it calls it: a callee takes its caller's setting unless it names its own.
@njit(cache=True, _nrt=True)
def step_rk4(pos, vel, i_pb, i_esb, h, lp, ap, ws=None):
    """One classic RK4 step in place; the reference integrator (use h ≤ 0.1 ms). `ws` is
    unused: both steps take the same arguments, so that one loop calls either."""
    a1 = _acceleration(pos, vel, i_pb, i_esb, lp, ap)
    p2 = pos + 0.5 * h * vel
    v2 = vel + 0.5 * h * a1
    a2 = _acceleration(p2, v2, i_pb, i_esb, lp, ap)
    p3 = pos + 0.5 * h * v2
    v3 = vel + 0.5 * h * a2
    a3 = _acceleration(p3, v3, i_pb, i_esb, lp, ap)
    p4 = pos + h * v3
    v4 = vel + h * a3
    a4 = _acceleration(p4, v4, i_pb, i_esb, lp, ap)
    pos += h / 6.0 * (vel + 2.0 * v2 + 2.0 * v3 + v4)
    vel += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)


@njit(cache=True, inline="always")
def advance_semi_implicit(pos, vel, i_pb, i_esb, period, substeps, lp, ap, ws):
    """Advance the plant by one control period with the currents held, in `substeps`
    semi-implicit steps (`ws`: their `StepScratch`). Allocates nothing."""
    h = period / substeps
    for _ in range(substeps):
        step_semi_implicit(pos, vel, i_pb, i_esb, h, lp, ap, ws)


@njit(cache=True, inline="always")
def advance_rk4(pos, vel, i_pb, i_esb, period, substeps, lp, ap, ws):
    """`advance_semi_implicit` with RK4 steps, the reference (`ws` unused)."""
    h = period / substeps
    for _ in range(substeps):
        step_rk4(pos, vel, i_pb, i_esb, h, lp, ap, ws)


@njit(cache=True)
def mechanical_energy(pos, vel, lp, ap):
    """Kinetic + gravitational + elastic energy of the plant (J), contact springs included."""
    n_esb = ap.topology.shape[0]
    q = pos[:N_Q]
    qd = vel[:N_Q]
    M6, _, _ = leg_dynamics_terms(q, qd, lp)
    e = 0.5 * qd @ (M6 @ qd)
    e += potential_energy(q, lp)
    cpos, _, _ = contact_points(q, qd, lp)
    for i in range(2):
        y = cpos[2 * i + 1]
        if y < 0.0:
            e += 0.5 * lp.contact_stiffness * y * y
    r2 = ap.pb_gear_ratio * ap.pb_gear_ratio
    for j in range(N_JOINTS):
        m = N_Q + j
        e += 0.5 * ap.pb_rotor_inertia * r2 * vel[m] ** 2
        e += 0.5 * ap.pb_stiffness * (pos[m] - q[3 + j]) ** 2
    if n_esb > 0:
        s2 = ap.esb_ratio * ap.esb_ratio
        p = pos[N_Q + N_JOINTS :]
        elong = p + ap.topology @ q[3:]
        for e_i in range(n_esb):
            e += 0.5 * ap.esb_rotor_inertia * s2 * vel[N_Q + N_JOINTS + e_i] ** 2
            if elong[e_i] > 0.0:
                e += 0.5 * ap.tendon_stiffness[e_i] * elong[e_i] ** 2
    return e
