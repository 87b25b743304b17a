"""Torque statistics per joint: SEA, ESB and net torque, and the tracking error."""

import numpy as np
import pandas as pd

JOINTS = ("ankle", "knee", "hip")


def torque_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per joint: signed mean and peak |τ| of SEA, ESB and net torque (N m), and the
    RMS and max tracking error (rad)."""
    rows = []
    for j in JOINTS:
        row = {"joint": j}
        for part in ("pb", "esb", "net"):
            tau = df[f"tau_{part}_{j}_Nm"].to_numpy()
            row[f"{part}_mean_Nm"] = float(tau.mean())
            row[f"{part}_peak_Nm"] = float(np.abs(tau).max())
        err = df[f"q_ref_{j}_rad"].to_numpy() - df[f"q_{j}_rad"].to_numpy()
        row["tracking_rms_rad"] = float(np.sqrt(np.mean(err**2)))
        row["tracking_max_rad"] = float(np.abs(err).max())
        rows.append(row)
    return pd.DataFrame(rows)
