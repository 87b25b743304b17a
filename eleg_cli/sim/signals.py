"""The logged signals of a run (MODEL.md 7): names with units, their groups, and the compiled
function that fills one row per tick. `signal_groups` and `write_row` list them in one order.
"""

import numpy as np
from numba import njit

from eleg_cli.model.actuators import (
    esb_joint_torques,
    pb_torques,
)
from eleg_cli.model.leg import JOINT_NAMES, N_JOINTS, contact_forces, contact_points
from eleg_cli.model.plant import split_state

TIME_COLUMN = "t_s"


def signal_groups(esb_names: tuple[str, ...]) -> list[tuple[str, list[str]]]:
    """(group, columns) in row order after `t_s`; a group becomes one MCAP topic.

    Three groups keep the MCAP writer's per-message cost down: joints (references, angles,
    torques), base (floating base, ground reaction, CoP) and actuators (PB, ESB, electrical).
    """
    J = JOINT_NAMES
    joints = ["hip_ref_x_m", "hip_ref_y_m"]
    for pattern in (
        "q_ref_{}_rad",
        "qd_ref_{}_radps",
        "q_{}_rad",
        "qd_{}_radps",
        "tau_ref_{}_Nm",
        "tau_pb_{}_Nm",
        "tau_esb_{}_Nm",
        "tau_net_{}_Nm",
    ):
        joints += [pattern.format(j) for j in J]
    base = [
        "base_x_m",
        "base_y_m",
        "base_pitch_rad",
        "base_vx_mps",
        "base_vy_mps",
        "base_pitch_rate_radps",
        "grf_heel_x_N",
        "grf_heel_y_N",
        "grf_toe_x_N",
        "grf_toe_y_N",
        "cop_x_m",
    ]
    pb = []
    for pattern in (
        "theta_m_{}_rad",
        "thetad_m_{}_radps",
        "defl_pb_{}_rad",
        "i_pb_{}_A",
        "v_pb_{}_V",
        "power_pb_{}_W",
    ):
        pb += [pattern.format(j) for j in J]
    actuators = pb
    for e in esb_names:
        actuators += [f"p_{e}_m", f"pd_{e}_mps", f"p_ref_{e}_m", f"elong_{e}_m", f"force_{e}_N"]
        actuators += [f"tau_esb_{e}_on_{j}_Nm" for j in J]
        actuators += [f"i_esb_{e}_A", f"v_esb_{e}_V", f"power_esb_{e}_W"]
    actuators += ["power_positive_W", "power_net_W"]
    groups = [("joints", joints), ("base", base), ("actuators", actuators)]
    return groups


def column_names(esb_names: tuple[str, ...]) -> list[str]:
    """Every column of samples.parquet, in the order `write_row` fills them."""
    return [TIME_COLUMN] + [c for _, cols in signal_groups(esb_names) for c in cols]


@njit(cache=True)
def write_row(
    row,
    t,
    hip,
    q_ref,
    qd_ref,
    pos,
    vel,
    elong,
    F,
    tau_ref,
    p_ref,
    i_pb,
    v_pb,
    i_esb,
    v_esb,
    lp,
    ap,
):
    """Fill one samples row from the plant state, the tendon elongations and forces at this
    state (m, N), and the controller's outputs at this tick."""
    n_esb = ap.topology.shape[0]
    q, qd, theta_m, thetad_m, p, pd = split_state(pos, vel)
    tau_pb = pb_torques(theta_m, thetad_m, q[3:], qd[3:], ap)
    tau_esb = esb_joint_torques(F, ap.topology)
    cpos, cvel, _ = contact_points(q, qd, lp)
    grf, _ = contact_forces(cpos, cvel, lp)

    c = 0
    row[c] = t
    c += 1
    row[c] = hip[0]
    row[c + 1] = hip[1]
    c += 2
    for block in (q_ref, qd_ref, q[3:], qd[3:], tau_ref, tau_pb, tau_esb, tau_pb + tau_esb):
        for j in range(N_JOINTS):
            row[c] = block[j]
            c += 1
    for i in range(3):
        row[c] = q[i]
        row[c + 3] = qd[i]
        c += 1
    c += 3
    for i in range(4):
        row[c] = grf[i]
        c += 1
    load = grf[1] + grf[3]
    row[c] = (cpos[0] * grf[1] + cpos[2] * grf[3]) / load if load > 0.0 else np.nan
    c += 1
    power_pb = v_pb * i_pb
    for block in (theta_m, thetad_m, theta_m - q[3:], i_pb, v_pb, power_pb):
        for j in range(N_JOINTS):
            row[c] = block[j]
            c += 1
    positive = 0.0
    net = 0.0
    for j in range(N_JOINTS):
        positive += max(power_pb[j], 0.0)
        net += power_pb[j]
    for e in range(n_esb):
        power = v_esb[e] * i_esb[e]
        row[c] = p[e]
        row[c + 1] = pd[e]
        row[c + 2] = p_ref[e]
        row[c + 3] = elong[e]
        row[c + 4] = F[e]
        c += 5
        for j in range(N_JOINTS):
            row[c] = -ap.topology[e, j] * F[e]
            c += 1
        row[c] = i_esb[e]
        row[c + 1] = v_esb[e]
        row[c + 2] = power
        c += 3
        positive += max(power, 0.0)
        net += power
    row[c] = positive
    row[c + 1] = net
    return c + 2
