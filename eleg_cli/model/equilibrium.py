"""The plant at rest at a given pose: foot settled on its contacts, springs carrying gravity.

MODEL.md 7: zero velocities, the heel/toe loads and the small foot tilt that balance the leg,
SEA motors at their static deflection, ESB pretensions that make the tendons carry gravity.
"""

import numpy as np
from scipy.optimize import fsolve, nnls

from eleg_cli.kernel_cache import interpreted
from eleg_cli.model import actuators, leg
from eleg_cli.model.leg import N_JOINTS, N_Q

# solved once per run: interpreted, so that a first run does not compile them (2 s)
gravity_force = interpreted(leg.gravity_force)
contact_points = interpreted(leg.contact_points)
contact_forces = interpreted(leg.contact_forces)
tendon_forces = interpreted(actuators.tendon_forces)
esb_joint_torques = interpreted(actuators.esb_joint_torques)


def settle_foot(q_joints: np.ndarray, lp, x_ankle_m: float = 0.0) -> np.ndarray:
    """Floating base [x1, y1, θ1] at which the contacts carry the leg at rest with these joints.

    Solves the vertical and pitch balance G_base + J_GRFᵀ F = 0 for foot height and tilt; the
    ankle is placed at x = x_ankle_m.
    """
    m_total = float(np.sum(lp.masses))

    def base_of(z):
        return np.array([x_ankle_m + lp.r1 * np.cos(z[1]), z[0], z[1], *q_joints])

    def residual(z):
        q = base_of(z)
        G = gravity_force(q, lp)
        cpos, _, Jc = contact_points(q, np.zeros(N_Q), lp)
        F, _ = contact_forces(cpos, np.zeros(4), lp)
        r = G + Jc.T @ F
        return [r[1], r[2]]

    z0 = [-m_total * lp.g / (2.0 * lp.contact_stiffness), 0.0]
    z, info, ok, msg = fsolve(residual, z0, xtol=1e-13, full_output=True)
    if ok != 1 or np.max(np.abs(residual(z))) > 1e-6:
        raise ValueError(f"no static foot equilibrium at joints {q_joints}: {msg}")
    return base_of(z)[:3]


def gravity_carrying_pretension(q_joints, G_joints, ap, margin_m: float = 0.0):
    """Pretensions p (m) whose tendons best carry the joint gravity load, inside their ranges.

    Tendon forces F ≥ 0 solve min ‖Tᵀ F − G‖ over ankle and knee (non-negative least squares),
    then p = F/k_p − t·q, clipped into [p_min + margin, p_max − margin].
    """
    T = ap.topology
    if T.shape[0] == 0:
        return np.zeros(0)
    F, _ = nnls(T[:, :2].T, G_joints[:2])
    p = F / ap.tendon_stiffness - T @ q_joints
    return np.clip(p, ap.pretension_min + margin_m, ap.pretension_max - margin_m)


def rest_state(q_joints, lp, ap, margin_m: float = 0.0):
    """Generalized positions and (zero) velocities of the plant at rest at these joint angles."""
    q_joints = np.asarray(q_joints, dtype=float)
    base = settle_foot(q_joints, lp)
    q = np.concatenate([base, q_joints])
    G_joints = gravity_force(q, lp)[3:]
    p = gravity_carrying_pretension(q_joints, G_joints, ap, margin_m)
    n_esb = p.shape[0]
    elong = p + ap.topology @ q_joints
    F = tendon_forces(elong, np.zeros(n_esb), ap.tendon_stiffness, ap.tendon_damping)
    tau_pb = -G_joints - esb_joint_torques(F, ap.topology)
    theta_m = q_joints + tau_pb / ap.pb_stiffness
    pos = np.concatenate([q, theta_m, p])
    return pos, np.zeros(N_Q + N_JOINTS + n_esb)
