"""Electrical energy and power of a run (MODEL.md 4, the paper's Table 3), 5 s power averages
and the energy balance. Works on any samples table with eleg's column names."""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from eleg_cli import names
from eleg_cli.analysis.accumulate import AVERAGE_WINDOW_S, RunAccumulator


def motors_present(df: pd.DataFrame) -> list[tuple[str, str]]:
    """(branch, slot) of every motor whose power column the table has."""
    return [m for m in names.motors(names.ESB_SLOTS) if names.power(*m) in df.columns]


def motor_power_columns(df: pd.DataFrame) -> dict[str, str]:
    """{'ankle_pb': 'power_pb_ankle_W', ..., 'knee_esb': 'power_esb_knee_W'} for motors present."""
    return {names.motor_key(*m): names.power(*m) for m in motors_present(df)}


def sample_period_s(df: pd.DataFrame) -> float:
    t = df[names.TIME].to_numpy()
    return float(np.median(np.diff(t))) if t.size > 1 else float("nan")


def positive_power_W(df: pd.DataFrame) -> np.ndarray:
    """Σ over motors of max(P, 0) per sample: what the supply delivers without regeneration."""
    cols = list(motor_power_columns(df).values())
    return np.clip(df[cols].to_numpy(), 0.0, None).sum(axis=1)


def accumulate(df: pd.DataFrame, squat_window_s: tuple[float, float]) -> RunAccumulator:
    """A whole samples table fed to the run accumulator at once."""
    acc = RunAccumulator(motors_present(df), sample_period_s(df), squat_window_s)
    acc.feed(df)
    return acc


def energy_row(df: pd.DataFrame, squat_window_s: tuple[float, float]) -> dict[str, float | None]:
    """Consumed energy (total, per branch, per motor), net energy and power figures of one run."""
    return accumulate(df, squat_window_s).energy_row()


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
    t = df[names.TIME].to_numpy()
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
    end = t[-1] + sample_period_s(df)  # a last, partial window ends with the run
    means.insert(1, "t_end_s", np.minimum(means["t_start_s"] + window_s, end))
    return means


@dataclass(frozen=True)
class MotorConstants:
    """What the balance needs of one motor: winding resistance and back-EMF per unit rate."""

    resistance_ohm: float
    bemf_per_rate: float  # V per (rad/s after the gear) or per (m/s of the slider)
    rate_column: str  # the samples column of that rate


def motor_constants(ap, esb_slots: tuple[str, ...]) -> dict[str, MotorConstants]:
    """Per motor key, what the energy balance needs, from a run's `ActuatorParams`."""
    out = {}
    for branch, slot in names.motors(esb_slots):
        if branch == "pb":
            c = MotorConstants(
                ap.pb_resistance, ap.pb_torque_constant * ap.pb_gear_ratio, names.motor_rate(slot)
            )
        else:
            c = MotorConstants(
                ap.esb_resistance,
                ap.esb_torque_constant * ap.esb_ratio,
                names.pretension_rate(slot),
            )
        out[names.motor_key(branch, slot)] = c
    return out


def energy_balance(df: pd.DataFrame, motors: dict[str, MotorConstants]) -> pd.DataFrame:
    """Per motor: electrical energy in = copper losses + mechanical work at the rotor (J).

    Electrical energy from the logged v·i (net and consumed), copper losses ∫R i², rotor work
    ∫k_t ω i; the closing error is what the logged voltage does not explain.
    """
    ts = sample_period_s(df)
    rows = []
    for name, m in motors.items():
        slot, branch = name.split("_")
        i = df[names.current(branch, slot)].to_numpy()
        v = df[names.voltage(branch, slot)].to_numpy()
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
