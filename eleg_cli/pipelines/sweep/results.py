"""A sweep's results: `sweep.parquet/`, one row per finished point (the swept values, every
`summary.json` number, status, reason, wall time, worker), one Parquet part per batch appended
as points finish (at most every FLUSH_S seconds), so a crash or a Ctrl-C keeps what finished."""

import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from eleg_cli import names
from eleg_cli.analysis.accumulate import RunAccumulator
from eleg_cli.config.loader import read_toml, validate_config
from eleg_cli.config.schema import Config
from eleg_cli.errors import ConfigError
from eleg_cli.pipelines.sweep.plan import SWEEP, SweepError, SweepPlan, read_metadata
from eleg_cli.store.layout import PART_GLOB, part_name, write_atomic

if TYPE_CHECKING:  # pandas only for the report's table
    import pandas as pd


RESULTS = "sweep.parquet"
FLUSH_S = 2.0  # the most a crash can lose of finished points
OBJECTIVE = "energy_consumed_J"  # what "best" minimises: the paper's consumed energy


def flatten_summary(summary: dict) -> dict[str, float | None]:
    """summary.json as flat columns: motors and joints folded into the name before the unit
    (`energy_consumed_knee_esb_J`, `sea_torque_peak_ankle_Nm`)."""
    out: dict[str, float | None] = {}
    for key, value in summary.items():
        if key in ("status", "failure_reason", "squat_window_s"):
            continue
        base, _, unit = key.rpartition("_")
        if isinstance(value, dict):  # energy_consumed_by_motor_J
            for motor, v in value.items():
                out[f"energy_consumed_{motor}_{unit}"] = v
        elif isinstance(value, list):  # per joint
            for joint, v in zip(names.JOINTS, value, strict=True):
                out[f"{base}_{joint}_{unit}"] = v
        else:
            out[key] = value
    return out


def _arrow_type(values: tuple[Any, ...]) -> pa.DataType:
    """int64 for integers that fit, float64 for any other numbers, else what Arrow infers."""
    numbers = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
    if len(numbers) == len(values):
        fits = all(isinstance(v, int) and -(2**63) <= v < 2**63 for v in values)
        return pa.int64() if fits else pa.float64()
    return pa.array(list(values)).type


def _motors(config: Config) -> list[tuple[str, str]]:
    return names.motors(names.present_esb_slots(config.esb))


def results_schema(plan: SweepPlan) -> pa.Schema:
    """point, config, the swept keys, every summary metric (the union over the configs),
    status, failure_reason, wall_s, worker."""
    metrics: dict[str, None] = {}
    for name in plan.configs:
        config = validate_config(plan.bases[name], plan.sources.get(name, name))
        period = config.simulation.control_period_s
        metrics.update(
            dict.fromkeys(flatten_summary(RunAccumulator(_motors(config), period).summary()))
        )
    fields = [pa.field("point", pa.int64()), pa.field("config", pa.string())]
    fields += [pa.field(a.key, _arrow_type(a.values)) for a in (*plan.grid, *plan.zipped)]
    fields += [pa.field(m, pa.int64() if m == "ticks" else pa.float64()) for m in metrics]
    fields += [
        pa.field("status", pa.string()),
        pa.field("failure_reason", pa.string()),
        pa.field("wall_s", pa.float64()),
        pa.field("worker", pa.string()),
        pa.field("run_dir", pa.string()),
    ]
    return pa.schema(fields, metadata={"eleg.objective": OBJECTIVE})


def read_results(sweep_dir: Path, columns: list[str] | None = None) -> pa.Table | None:
    """Every finished point of a sweep so far (parts in order; None if none), all its
    `columns` or only those given."""
    parts = sorted((sweep_dir / RESULTS).glob(PART_GLOB))
    if not parts:
        return None
    tables = []
    for part in parts:
        try:
            tables.append(pq.read_table(part, columns=columns, page_checksum_verification=True))
        except (pa.ArrowException, OSError) as e:
            raise SweepError(
                f"{part}: unreadable results ({e}): move the part away and --resume reruns "
                "its points"
            ) from None
    for part, table in zip(parts[1:], tables[1:], strict=True):
        if not table.schema.equals(tables[0].schema, check_metadata=False):
            raise SweepError(
                f"{part} and {parts[0]} have different columns: one is corrupted or from "
                "another sweep (move it away and --resume reruns its points)"
            )
    return pa.concat_tables(tables)


class ResultsWriter:
    """Finished points, buffered and appended as one Parquet part every FLUSH_S seconds."""

    def __init__(self, directory: Path, schema: pa.Schema):
        self.directory = directory
        directory.mkdir(exist_ok=True)
        existing = sorted(directory.glob(PART_GLOB))
        self.next_part = int(existing[-1].stem.split("-")[1]) + 1 if existing else 0
        self.schema = schema
        self.rows: list[dict] = []
        self.flushed_at = -float("inf")  # the first point is written at once

    def add(self, row: dict) -> None:
        floats = (f.name for f in self.schema if pa.types.is_floating(f.type))
        self.rows.append(row | {k: float(row[k]) for k in floats if isinstance(row.get(k), int)})
        if time.monotonic() - self.flushed_at >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        self.flushed_at = time.monotonic()
        if not self.rows:
            return
        table = pa.Table.from_pylist(self.rows, schema=self.schema)
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink, compression="zstd", write_page_checksum=True)
        write_atomic(self.directory / part_name(self.next_part), sink.getvalue().to_pybytes())
        self.next_part += 1
        self.rows = []


def best_rows(table: pa.Table | None) -> dict[str, dict]:
    """Per config, the completed point of least consumed energy."""
    best: dict[str, dict] = {}
    if table is None:
        return best
    for row in table.to_pylist():
        value = row.get(OBJECTIVE)
        if row["status"] != "completed" or value is None or not math.isfinite(value):
            continue
        if row["config"] not in best or value < best[row["config"]][OBJECTIVE]:
            best[row["config"]] = row
    return best


def sweep_table(path: Path) -> tuple["pd.DataFrame", list[str]]:
    """The results of a sweep as a table, and its swept keys (for the report)."""
    read_metadata(path, allow_running=True)  # a sweep's, in a format this eleg reads
    try:
        definition = read_toml(path / SWEEP)
        keys = [a["key"] for k in ("grid", "zip") for a in definition.get(k, [])]
    except (ConfigError, KeyError, TypeError) as e:
        raise SweepError(f"{path / SWEEP}: malformed sweep definition ({e})") from None
    table = read_results(path)
    if table is None:
        raise SweepError(f"{path}: no point has finished yet")
    return table.to_pandas(), keys
