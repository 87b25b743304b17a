"""A run's headline numbers from its samples table (MODEL.md 4): energies, peak power, torques.

Works on any samples table with eleg's column names, simulated or measured.
"""

import numpy as np
import pandas as pd

JOINTS = ("ankle", "knee", "hip")
PEAK_WINDOW_S = 1.0
PEAK_FROM_S = 1.0


def motor_power_columns(df: pd.DataFrame) -> dict[str, str]:
    """{'ankle_pb': 'power_pb_ankle_W', ..., 'knee_esb': 'power_esb_knee_W'} for motors present."""
    motors = {f"{j}_pb": f"power_pb_{j}_W" for j in JOINTS}
    motors |= {f"{e}_esb": f"power_esb_{e}_W" for e in ("ankle", "knee")}
    return {m: c for m, c in motors.items() if c in df.columns}


def sample_period_s(df: pd.DataFrame) -> float:
    t = df["t_s"].to_numpy()
    return float(np.median(np.diff(t))) if t.size > 1 else float("nan")


def positive_power_W(df: pd.DataFrame) -> np.ndarray:
    """Σ over motors of max(P, 0) per sample: what the supply delivers without regeneration."""
    cols = list(motor_power_columns(df).values())
    return np.clip(df[cols].to_numpy(), 0.0, None).sum(axis=1)


def peak_moving_average(t: np.ndarray, power: np.ndarray, period_s: float) -> float | None:
    """Largest trailing 1 s moving average over samples with t ≥ 1 s (None if too short)."""
    p = power[t >= PEAK_FROM_S - 1e-9]
    n = int(round(PEAK_WINDOW_S / period_s))
    if n < 1 or p.size < n:
        return None
    c = np.concatenate([[0.0], np.cumsum(p)])
    return float(np.max((c[n:] - c[:-n]) / n))


def window_mean(t: np.ndarray, x: np.ndarray, window_s: tuple[float, float], period_s: float):
    """Mean of x over t in [start, end) if the samples cover the whole window, else None."""
    lo, hi = window_s
    if t.size == 0 or t[0] > lo + 1e-9 or t[-1] + period_s < hi - 1e-9:
        return None
    return float(np.mean(x[(t >= lo - 1e-9) & (t < hi - 1e-9)]))


def run_summary(df: pd.DataFrame, squat_window_s: tuple[float, float] = (80.0, 120.0)) -> dict:
    """The summary.json numbers of one run (J, W, N m, rad)."""
    ts = sample_period_s(df)
    t = df["t_s"].to_numpy()
    motors = motor_power_columns(df)
    per_motor = {m: float(ts * np.clip(df[c].to_numpy(), 0, None).sum()) for m, c in motors.items()}
    positive = positive_power_W(df)
    net = df[list(motors.values())].to_numpy().sum(axis=1)
    tau_pb = df[[f"tau_pb_{j}_Nm" for j in JOINTS]].to_numpy()
    err = (
        df[[f"q_ref_{j}_rad" for j in JOINTS]].to_numpy()
        - df[[f"q_{j}_rad" for j in JOINTS]].to_numpy()
    )
    return {
        "duration_s": float(t.size * ts) if t.size else 0.0,
        "ticks": int(t.size),
        "energy_consumed_J": float(ts * positive.sum()),
        "energy_consumed_pb_J": float(sum(v for m, v in per_motor.items() if m.endswith("_pb"))),
        "energy_consumed_esb_J": float(sum(v for m, v in per_motor.items() if m.endswith("_esb"))),
        "energy_net_J": float(ts * net.sum()),
        "energy_consumed_by_motor_J": per_motor,
        "peak_electrical_power_W": peak_moving_average(t, positive, ts),
        "peak_electrical_power_instantaneous_W": float(positive.max()) if positive.size else None,
        "mean_electrical_power_squat_W": window_mean(t, positive, squat_window_s, ts),
        "squat_window_s": list(squat_window_s),
        "sea_torque_mean_Nm": [float(x) for x in tau_pb.mean(axis=0)],
        "sea_torque_peak_Nm": [float(x) for x in np.abs(tau_pb).max(axis=0)],
        "tracking_error_rms_rad": [float(x) for x in np.sqrt(np.mean(err**2, axis=0))],
    }
