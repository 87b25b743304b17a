"""Torque statistics per joint: SEA, ESB and net torque, and the tracking error."""

import numpy as np
import pandas as pd

from eleg_cli import names

PARTS = {"pb": names.tau_pb, "esb": names.tau_esb_total, "net": names.tau_net}


def torque_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per joint: signed mean and peak |τ| of SEA, ESB and net torque (N m), and the
    RMS and max tracking error (rad)."""
    rows = []
    for j in names.JOINTS:
        row = {"joint": j}
        for part, column in PARTS.items():
            tau = df[column(j)].to_numpy()
            row[f"{part}_mean_Nm"] = float(tau.mean())
            row[f"{part}_peak_Nm"] = float(np.abs(tau).max())
        err = df[names.q_ref(j)].to_numpy() - df[names.q(j)].to_numpy()
        row["tracking_rms_rad"] = float(np.sqrt(np.mean(err**2)))
        row["tracking_max_rad"] = float(np.abs(err).max())
        rows.append(row)
    return pd.DataFrame(rows)
