"""A run's headline numbers for summary.json (MODEL.md 4): energies, peak power, torques."""

import numpy as np
import pandas as pd

from eleg_cli.analysis.energy import JOINTS, energy_row, motor_power_columns, sample_period_s


def run_summary(df: pd.DataFrame, squat_window_s: tuple[float, float] = (80.0, 120.0)) -> dict:
    """The summary.json numbers of one run (J, W, N m, rad)."""
    energy = energy_row(df, squat_window_s)
    t = df["t_s"].to_numpy()
    tau_pb = df[[f"tau_pb_{j}_Nm" for j in JOINTS]].to_numpy()
    err = (
        df[[f"q_ref_{j}_rad" for j in JOINTS]].to_numpy()
        - df[[f"q_{j}_rad" for j in JOINTS]].to_numpy()
    )
    ts = sample_period_s(df)
    return {
        "duration_s": float(t.size * ts) if t.size else 0.0,
        "ticks": int(t.size),
        "energy_consumed_J": energy["energy_consumed_J"],
        "energy_consumed_pb_J": energy["energy_consumed_pb_J"],
        "energy_consumed_esb_J": energy["energy_consumed_esb_J"],
        "energy_net_J": energy["energy_net_J"],
        "energy_consumed_by_motor_J": {
            m: energy[f"energy_consumed_{m}_J"] for m in motor_power_columns(df)
        },
        "peak_electrical_power_W": energy["peak_power_1s_W"],
        "peak_electrical_power_instantaneous_W": energy["peak_power_instantaneous_W"],
        "mean_electrical_power_squat_W": energy["mean_power_squat_W"],
        "squat_window_s": list(squat_window_s),
        "sea_torque_mean_Nm": [float(x) for x in tau_pb.mean(axis=0)],
        "sea_torque_peak_Nm": [float(x) for x in np.abs(tau_pb).max(axis=0)],
        "tracking_error_rms_rad": [float(x) for x in np.sqrt(np.mean(err**2, axis=0))],
    }
