"""A run's energy, power and torque figures computed chunk by chunk (MODEL.md 4).

The recorder feeds it every chunk while a run goes, so the summary needs no second pass and no
copy of the run in memory; `energy_row` and `run_summary` feed it a whole table at once. One
implementation either way, so the numbers cannot drift apart.
"""

from collections.abc import Mapping

import numpy as np

from eleg_cli import names

PEAK_WINDOW_S = 1.0
PEAK_FROM_S = 1.0
AVERAGE_WINDOW_S = 5.0


def nan_max(a: float, b: float) -> float:
    """max that keeps a NaN (Python's max(0.0, nan) is 0.0: a silently wrong peak)."""
    return float(np.maximum(a, b))


class ColumnView(Mapping):
    """Columns of a (ticks, columns) array by name, without copying."""

    def __init__(self, rows: np.ndarray, column_index: dict[str, int]):
        self.rows = rows
        self.index = column_index

    def __getitem__(self, column: str) -> np.ndarray:
        return self.rows[:, self.index[column]]

    def __iter__(self):
        return iter(self.index)

    def __len__(self) -> int:
        return len(self.index)


class TrailingPeak:
    """Largest trailing moving average of a series over samples with t ≥ from_s."""

    def __init__(self, window: int, from_s: float | None):
        self.window = window
        self.from_s = from_s  # None: from the first sample
        self.tail = np.zeros(0)
        self.peak: float | None = None

    def feed(self, t: np.ndarray, x: np.ndarray) -> None:
        if self.from_s is not None:
            x = x[t >= self.from_s - 1e-9]
        x = np.concatenate([self.tail, x])
        n = self.window
        if n < 1 or x.size < n:
            self.tail = x
            return
        c = np.concatenate([[0.0], np.cumsum(x)])
        best = float(np.max((c[n:] - c[:-n]) / n))
        self.peak = best if self.peak is None else nan_max(self.peak, best)
        self.tail = x[x.size - n + 1 :]


class RunAccumulator:
    """Consumed/net energy per motor and branch, peak and window powers, SEA torque and
    tracking statistics of a samples stream. `feed` takes any mapping column → array."""

    def __init__(
        self,
        motors: list[tuple[str, str]],
        period_s: float,
        squat_window_s: tuple[float, float] = (80.0, 120.0),
    ):
        self.motors = motors
        self.period_s = period_s
        self.squat_window_s = squat_window_s
        self.ticks = 0
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.consumed = {m: 0.0 for m in motors}
        self.positive_sum = 0.0
        self.net_sum = 0.0
        self.peak_instant: float | None = None
        self.squat_sum = 0.0
        self.squat_n = 0
        self.peak_1s = TrailingPeak(int(round(PEAK_WINDOW_S / period_s)), PEAK_FROM_S)
        self.peak_5s = TrailingPeak(int(round(AVERAGE_WINDOW_S / period_s)), None)
        self.tau_pb_sum = np.zeros(len(names.JOINTS))
        self.tau_pb_peak = np.zeros(len(names.JOINTS))
        self.err_sq_sum = np.zeros(len(names.JOINTS))

    def feed(self, chunk: Mapping[str, np.ndarray]) -> None:
        """Add one chunk of samples (a diverged run's overflows become inf, reported as null)."""
        with np.errstate(over="ignore", invalid="ignore"):
            self._feed(chunk)

    def _feed(self, chunk: Mapping[str, np.ndarray]) -> None:
        t = np.asarray(chunk[names.TIME], dtype=float)
        if t.size == 0:
            return
        if self.first_t is None:
            self.first_t = float(t[0])
        self.last_t = float(t[-1])
        self.ticks += t.size
        power = {m: np.asarray(chunk[names.power(*m)], dtype=float) for m in self.motors}
        positive = np.zeros(t.size)
        for m, p in power.items():
            clipped = np.clip(p, 0.0, None)
            self.consumed[m] += float(clipped.sum())
            positive += clipped
            self.net_sum += float(p.sum())
        self.positive_sum += float(positive.sum())
        top = float(positive.max())
        self.peak_instant = top if self.peak_instant is None else nan_max(self.peak_instant, top)
        self.peak_1s.feed(t, positive)
        self.peak_5s.feed(t, positive)
        lo, hi = self.squat_window_s
        inside = (t >= lo - 1e-9) & (t < hi - 1e-9)
        self.squat_sum += float(positive[inside].sum())
        self.squat_n += int(inside.sum())
        for i, j in enumerate(names.JOINTS):
            tau = np.asarray(chunk[names.tau_pb(j)], dtype=float)
            self.tau_pb_sum[i] += float(tau.sum())
            self.tau_pb_peak[i] = nan_max(self.tau_pb_peak[i], float(np.abs(tau).max()))
            err = np.asarray(chunk[names.q_ref(j)], dtype=float) - np.asarray(
                chunk[names.q(j)], dtype=float
            )
            self.err_sq_sum[i] += float(np.sum(err**2))

    def feed_rows(self, rows: np.ndarray, column_index: dict[str, int]) -> None:
        """Feed a (ticks, columns) array whose columns `column_index` names."""
        self.feed(ColumnView(rows, column_index))

    def _squat_mean(self) -> float | None:
        lo, hi = self.squat_window_s
        if self.first_t is None or self.first_t > lo + 1e-9:
            return None
        if self.last_t + self.period_s < hi - 1e-9 or self.squat_n == 0:
            return None
        return self.squat_sum / self.squat_n

    def energy_row(self) -> dict[str, float | None]:
        """The paper's Table 3 figures: consumed energy (total, per branch, per motor), net
        energy, peak power (instantaneous, 1 s and 5 s averages), mean squatting power."""
        ts = self.period_s
        per_motor = {names.motor_key(*m): ts * v for m, v in self.consumed.items()}
        row: dict[str, float | None] = {"energy_consumed_J": ts * self.positive_sum}
        for branch in ("pb", "esb"):
            row[f"energy_consumed_{branch}_J"] = float(
                sum(
                    v
                    for (b, _), v in zip(self.motors, per_motor.values(), strict=True)
                    if b == branch
                )
            )
        row["energy_net_J"] = ts * self.net_sum
        for m, v in per_motor.items():
            row[f"energy_consumed_{m}_J"] = v
        row["peak_power_instantaneous_W"] = self.peak_instant
        row["peak_power_1s_W"] = self.peak_1s.peak
        row["peak_power_5s_W"] = self.peak_5s.peak
        row["mean_power_squat_W"] = self._squat_mean()
        return row

    def summary(self) -> dict:
        """The summary.json numbers (J, W, N m, rad)."""
        energy = self.energy_row()
        n = max(self.ticks, 1)
        return {
            "duration_s": float(self.ticks * self.period_s),
            "ticks": int(self.ticks),
            "energy_consumed_J": energy["energy_consumed_J"],
            "energy_consumed_pb_J": energy["energy_consumed_pb_J"],
            "energy_consumed_esb_J": energy["energy_consumed_esb_J"],
            "energy_net_J": energy["energy_net_J"],
            "energy_consumed_by_motor_J": {
                names.motor_key(*m): energy[f"energy_consumed_{names.motor_key(*m)}_J"]
                for m in self.motors
            },
            "peak_electrical_power_W": energy["peak_power_1s_W"],
            "peak_electrical_power_instantaneous_W": energy["peak_power_instantaneous_W"],
            "mean_electrical_power_squat_W": energy["mean_power_squat_W"],
            "squat_window_s": list(self.squat_window_s),
            "sea_torque_mean_Nm": [float(x) for x in self.tau_pb_sum / n],
            "sea_torque_peak_Nm": [float(x) for x in self.tau_pb_peak],
            "tracking_error_rms_rad": [float(x) for x in np.sqrt(self.err_sq_sum / n)],
        }
