"""Mechanical power flows of the tendons (MODEL.md 3.4).

The power a tendon delivers to joint j is P_j = τ_esb,j q̇_j; W_j = ∫P_j dt; their sum is the
tendon's net work on the leg. A biarticular tendon moves energy between its joints: while it
absorbs at one joint and delivers at the other, min(|P_absorbed|, P_delivered) is carried across.
"""

import numpy as np
import pandas as pd

from eleg_cli import names
from eleg_cli.analysis.energy import sample_period_s


def spanned_joints(topology_m_per_rad) -> list[str]:
    return [j for j, r in zip(names.JOINTS, topology_m_per_rad, strict=True) if r != 0.0]


def joint_powers(df: pd.DataFrame, tendon: str, joints: list[str]) -> dict[str, np.ndarray]:
    """P_j = τ_esb,j q̇_j (W): the power the tendon delivers to each joint it spans."""
    return {
        j: df[names.tau_esb_on(tendon, j)].to_numpy() * df[names.qd(j)].to_numpy() for j in joints
    }


def tendon_power_flows(df: pd.DataFrame, tendons: dict[str, tuple]) -> pd.DataFrame:
    """Time series per tendon: power and cumulative work per spanned joint, net work, stored
    elastic energy ½ k Δ⁺². `tendons` maps ESB name → (topology, stiffness N/m)."""
    ts = sample_period_s(df)
    out = {names.TIME: df[names.TIME].to_numpy()}
    for e, (topology, stiffness) in tendons.items():
        net = np.zeros(len(df))
        for j, p in joint_powers(df, e, spanned_joints(topology)).items():
            out[f"power_{e}_to_{j}_W"] = p
            out[f"work_{e}_on_{j}_J"] = ts * np.cumsum(p)
            net += p
        out[f"work_{e}_net_J"] = ts * np.cumsum(net)
        elong = np.clip(df[names.elongation(e)].to_numpy(), 0, None)
        out[f"stored_{e}_J"] = 0.5 * stiffness * elong**2
    return pd.DataFrame(out)


def power_flow_table(df: pd.DataFrame, tendons: dict[str, tuple]) -> pd.DataFrame:
    """Per tendon: positive and negative work per joint, net work, stored-energy change, and for
    a tendon over two joints the energy it carried knee → ankle and ankle → knee (J)."""
    ts = sample_period_s(df)
    rows = []
    for e, (topology, stiffness) in tendons.items():
        joints = spanned_joints(topology)
        power = joint_powers(df, e, joints)
        row = {"tendon": e, "joints": "-".join(joints)}
        for j, p in power.items():
            row[f"work_on_{j}_positive_J"] = ts * float(np.clip(p, 0, None).sum())
            row[f"work_on_{j}_negative_J"] = ts * float(np.clip(p, None, 0).sum())
        row["net_work_J"] = ts * float(sum(p.sum() for p in power.values()))
        elong = np.clip(df[names.elongation(e)].to_numpy(), 0, None)
        row["stored_change_J"] = 0.5 * stiffness * float(elong[-1] ** 2 - elong[0] ** 2)
        if len(joints) == 2:
            a, b = (power[j] for j in joints)
            a_to_b = np.where((a < 0) & (b > 0), np.minimum(-a, b), 0.0)
            b_to_a = np.where((b < 0) & (a > 0), np.minimum(-b, a), 0.0)
            row[f"moved_{joints[0]}_to_{joints[1]}_J"] = ts * float(a_to_b.sum())
            row[f"moved_{joints[1]}_to_{joints[0]}_J"] = ts * float(b_to_a.sum())
            moved = (
                row[f"moved_{joints[0]}_to_{joints[1]}_J"]
                + row[f"moved_{joints[1]}_to_{joints[0]}_J"]
            )
            row["moved_J"] = moved
            row["net_to_moved_ratio"] = abs(row["net_work_J"]) / moved if moved > 0 else None
        rows.append(row)
    return pd.DataFrame(rows)
