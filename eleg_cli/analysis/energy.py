"""Energy tables of a run (the paper's Table 3), 5 s power averages and the energy balance."""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from eleg_cli.analysis.summary import (
    motor_power_columns,
    peak_moving_average,
    positive_power_W,
    sample_period_s,
    window_mean,
)

AVERAGE_WINDOW_S = 5.0


def energy_row(df: pd.DataFrame, squat_window_s: tuple[float, float]) -> dict[str, float | None]:
    """Consumed energy (total, per branch, per motor), net energy and power figures of one run."""
    ts = sample_period_s(df)
    t = df["t_s"].to_numpy()
    motors = motor_power_columns(df)
    positive = positive_power_W(df)
    row: dict[str, float | None] = {"energy_consumed_J": float(ts * positive.sum())}
    for branch in ("pb", "esb"):
        row[f"energy_consumed_{branch}_J"] = float(
            sum(
                ts * np.clip(df[c].to_numpy(), 0, None).sum()
                for m, c in motors.items()
                if m.endswith(f"_{branch}")
            )
        )
    row["energy_net_J"] = float(ts * df[list(motors.values())].to_numpy().sum())
    for m, c in motors.items():
        row[f"energy_consumed_{m}_J"] = float(ts * np.clip(df[c].to_numpy(), 0, None).sum())
    row["peak_power_instantaneous_W"] = float(positive.max())
    row["peak_power_1s_W"] = peak_moving_average(t, positive, ts)
    row["peak_power_5s_W"] = _peak_window_average(positive, ts, AVERAGE_WINDOW_S)
    row["mean_power_squat_W"] = window_mean(t, positive, squat_window_s, ts)
    return row


def _peak_window_average(power: np.ndarray, period_s: float, window_s: float) -> float | None:
    n = int(round(window_s / period_s))
    if power.size < n:
        return None
    c = np.concatenate([[0.0], np.cumsum(power)])
    return float(np.max((c[n:] - c[:-n]) / n))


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
