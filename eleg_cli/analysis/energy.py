"""Electrical energy and power of a run (MODEL.md 4, the paper's Table 3), 5 s power averages
and the energy balance. Works on any samples table with eleg's column names."""

from dataclasses import dataclass

import numpy as np
import pandas as pd

JOINTS = ("ankle", "knee", "hip")
PEAK_WINDOW_S = 1.0
PEAK_FROM_S = 1.0
AVERAGE_WINDOW_S = 5.0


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


def peak_moving_average(
    t: np.ndarray,
    power: np.ndarray,
    period_s: float,
    window_s: float = PEAK_WINDOW_S,
    from_s: float = PEAK_FROM_S,
):
    """Largest trailing moving average over samples with t ≥ from_s (None if too short)."""
    p = power[t >= from_s - 1e-9]
    n = int(round(window_s / period_s))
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


def energy_row(df: pd.DataFrame, squat_window_s: tuple[float, float]) -> dict[str, float | None]:
    """Consumed energy (total, per branch, per motor), net energy and power figures of one run."""
    ts = sample_period_s(df)
    t = df["t_s"].to_numpy()
    motors = motor_power_columns(df)
    per_motor = {m: float(ts * np.clip(df[c].to_numpy(), 0, None).sum()) for m, c in motors.items()}
    positive = positive_power_W(df)
    row: dict[str, float | None] = {"energy_consumed_J": float(ts * positive.sum())}
    for branch in ("pb", "esb"):
        row[f"energy_consumed_{branch}_J"] = float(
            sum(v for m, v in per_motor.items() if m.endswith(f"_{branch}"))
        )
    row["energy_net_J"] = float(ts * df[list(motors.values())].to_numpy().sum())
    for m, v in per_motor.items():
        row[f"energy_consumed_{m}_J"] = v
    row["peak_power_instantaneous_W"] = float(positive.max()) if positive.size else None
    row["peak_power_1s_W"] = peak_moving_average(t, positive, ts)
    row["peak_power_5s_W"] = peak_moving_average(t, positive, ts, AVERAGE_WINDOW_S, from_s=t[0])
    row["mean_power_squat_W"] = window_mean(t, positive, squat_window_s, ts)
    return row


def reductions(rows: dict[str, dict], baseline: str) -> dict[str, dict[str, float | None]]:
    """Per run, 1 − value / baseline value of every energy and power figure (a fraction)."""
    base = rows[baseline]
    out = {}
    for run, row in rows.items():
        out[run] = {
            k: (None if v is None or not base.get(k) else 1.0 - v / base[k])
            for k, v in row.items()
            if k in base
        }
    return out


def five_second_averages(df: pd.DataFrame, window_s: float = AVERAGE_WINDOW_S) -> pd.DataFrame:
    """Mean positive power per motor, per branch and in total over consecutive windows.

    These are the paper's thick dashed lines: columns `t_start_s`, `t_end_s`, then
    `power_pb_knee_W`…, `power_pb_W`, `power_esb_W`, `power_positive_W` (all means of max(P, 0)).
    """
    t = df["t_s"].to_numpy()
    motors = motor_power_columns(df)
    pos = {c: np.clip(df[c].to_numpy(), 0, None) for c in motors.values()}
    index = np.floor((t - t[0]) / window_s + 1e-9).astype(int)
    table = pd.DataFrame({"window": index, **pos})
    table["power_pb_W"] = sum(
        v for m, v in zip(motors, pos.values(), strict=True) if m.endswith("_pb")
    )
    table["power_esb_W"] = sum(
        (v for m, v in zip(motors, pos.values(), strict=True) if m.endswith("_esb")),
        start=np.zeros_like(t),
    )
    table["power_positive_W"] = table["power_pb_W"] + table["power_esb_W"]
    means = table.groupby("window").mean().reset_index()
    means.insert(0, "t_start_s", t[0] + means.pop("window") * window_s)
    means.insert(1, "t_end_s", means["t_start_s"] + window_s)
    return means


@dataclass(frozen=True)
class MotorConstants:
    """What the balance needs of one motor: winding resistance and back-EMF per unit rate."""

    resistance_ohm: float
    bemf_per_rate: float  # V per (rad/s after the gear) or per (m/s of the slider)
    rate_column: str  # the samples column of that rate


def energy_balance(df: pd.DataFrame, motors: dict[str, MotorConstants]) -> pd.DataFrame:
    """Per motor: electrical energy in = copper losses + mechanical work at the rotor (J).

    Electrical energy from the logged v·i (net and consumed), copper losses ∫R i², rotor work
    ∫k_t ω i; the closing error is what the logged voltage does not explain.
    """
    ts = sample_period_s(df)
    rows = []
    for name, m in motors.items():
        branch, joint = name.split("_")[1], name.split("_")[0]
        i = df[f"i_{branch}_{joint}_A"].to_numpy()
        v = df[f"v_{branch}_{joint}_V"].to_numpy()
        electrical = ts * float(np.sum(v * i))
        copper = ts * float(np.sum(m.resistance_ohm * i**2))
        mechanical = ts * float(np.sum(m.bemf_per_rate * df[m.rate_column].to_numpy() * i))
        rows.append(
            {
                "motor": name,
                "electrical_net_J": electrical,
                "electrical_consumed_J": ts * float(np.sum(np.clip(v * i, 0, None))),
                "copper_loss_J": copper,
                "mechanical_work_J": mechanical,
                "closing_error_J": electrical - copper - mechanical,
            }
        )
    return pd.DataFrame(rows)
