"""`eleg sweep`: one simulation per point of a parameter grid, run on Dask distributed.

A sweep run directory (`runs/<time>_<names>_sweep/`) holds what is needed to resume it:
`sweep.toml` (configs, axes, duration), `configs/<name>.toml` and `profiles/<name>.toml` (the
resolved bases), and `sweep.parquet/`, one Parquet part per batch of finished points, appended
as they arrive (at most every FLUSH_S seconds), so a crash or a Ctrl-C keeps what finished.
"""

import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa
import pyarrow.parquet as pq

from eleg_cli import names
from eleg_cli.analysis.accumulate import RunAccumulator
from eleg_cli.config.grid import Axis, parse_axis, plan_points
from eleg_cli.config.loader import (
    dump_toml,
    load_config_data,
    load_profile,
    read_toml,
    resolve_profile_path,
    validate,
    validate_config,
    with_values,
)
from eleg_cli.config.schema import Config, Profile
from eleg_cli.errors import ConfigError, ElegError
from eleg_cli.stop import StopRequest
from eleg_cli.store import layout

if TYPE_CHECKING:  # the client plans and gathers; pandas is for reports, simulating for workers
    import pandas as pd
from eleg_cli.store.layout import PART_GLOB, part_name, write_atomic
from eleg_cli.store.rundir import RunDir

SWEEP = "sweep.toml"
RESULTS = "sweep.parquet"
CONFIGS_DIR = "configs"
PROFILES_DIR = "profiles"
KEPT_RUNS = "runs"  # --keep-runs: one run directory per point
FLUSH_S = 2.0  # the most a crash can lose of finished points
OBJECTIVE = "energy_consumed_J"  # what "best" minimises: the paper's consumed energy
UNSWEPT = ("name", "simulation.profile")  # a name or profile per point is one sweep per value


class SweepError(ElegError):
    """A sweep that cannot start or go on (a scheduler out of reach, a bad --resume)."""

    exit_code = 2


@dataclass(frozen=True)
class Point:
    index: int
    config_name: str
    values: dict[str, Any]
    config: Config


@dataclass
class SweepPlan:
    """Every point validated, the bases they vary and the schema of their results."""

    configs: list[str]  # config names, in the order given
    grid: list[Axis]
    zipped: list[Axis]
    duration_s: float | None
    bases: dict[str, dict]  # config name → merged config data
    profiles: dict[str, Profile]
    sources: dict[str, str] = field(default_factory=dict)  # config name → what errors name
    points: list[Point] = field(default_factory=list)

    @property
    def keys(self) -> list[str]:
        return [a.key for a in (*self.grid, *self.zipped)]

    @property
    def name(self) -> str:
        return "-".join(self.configs)[:80]


# --- the point: what a worker runs ------------------------------------------------------------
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


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):  # not on a Dask worker (a test running points in turn)
        return f"local:{os.getpid()}"


def run_point(
    config: Config, profile: Profile, duration_s: float | None, runs_dir: str | None = None
) -> dict[str, Any]:
    """One point: its summary metrics, status and reason, wall time and worker, and its run
    directory if it writes one into `runs_dir`. Metrics of a failed point are null (a run cut
    short by a fault would look cheap), except how far it got. Never raises for a bad point:
    one point must not stop a sweep."""
    from eleg_cli.pipelines.simulate import run_simulation, simulate_one

    start = time.perf_counter()
    run_dir = None
    try:
        if runs_dir is None:
            summary, reason = simulate_one(config, profile, duration_s)
        else:
            outcome = run_simulation(config, profile, Path(runs_dir), ["eleg sweep"], duration_s)
            summary, reason, run_dir = outcome.summary, outcome.failure, str(outcome.run.path)
        status = summary["status"]
        metrics = flatten_summary(summary)
    except ElegError as e:
        status, reason, metrics = "failed", " ".join(str(e).split()), {}
    except Exception as e:  # a bug must cost one point, and say what it was
        status, reason, metrics = "failed", f"{type(e).__name__}: {e}", {}
    if status != "completed":
        metrics = {"duration_s": metrics.get("duration_s")}
    return {
        **metrics,
        "status": status,
        "failure_reason": reason,
        "wall_s": time.perf_counter() - start,
        "worker": _worker_name(),
        "run_dir": run_dir,
    }


# --- planning -----------------------------------------------------------------------------------
def _points(plan: SweepPlan) -> list[Point]:
    grid_points = plan_points(plan.grid, plan.zipped)
    for key in plan.keys:
        if key in UNSWEPT:
            raise ConfigError(f"--grid {key}", "cannot be swept: run one sweep per value")
    points = []
    for name in plan.configs:
        for values in grid_points:
            shown = ", ".join(f"{k}={v}" for k, v in values.items())
            source = f"{plan.sources.get(name, name)} (sweep point {shown})"
            data = with_values(plan.bases[name], values, source)
            config = validate_config(data, source)
            points.append(Point(len(points), name, values, config))
    return points


def plan_sweep(
    config_names: list[str],
    grid: list[str],
    zipped: list[str],
    overrides: list[str] = (),
    esb_file: str | None = None,
    profile: str | None = None,
    duration_s: float | None = None,
    search: list[Path] = (),
) -> SweepPlan:
    """Every point of the sweep, validated before any runs (a bad key or value is a ConfigError
    naming the point)."""
    if not grid and not zipped:
        raise ConfigError("eleg sweep", "nothing to sweep: give --grid KEY=SPEC or --zip KEY=SPEC")
    bases, profiles, sources, configs = {}, {}, {}, []
    for name_or_path in config_names:
        data, path, source = load_config_data(name_or_path, overrides, esb_file, search)
        base = validate_config(data, source)
        if base.name in bases:
            raise ConfigError(name_or_path, f"config {base.name} is given twice")
        profile_path = resolve_profile_path(base, path, profile, search)
        bases[base.name], sources[base.name] = data, source
        profiles[base.name] = load_profile(profile_path)
        configs.append(base.name)
    plan = SweepPlan(
        configs,
        [parse_axis(t, "--grid") for t in grid],
        [parse_axis(t, "--zip") for t in zipped],
        duration_s,
        bases,
        profiles,
        sources,
    )
    plan.points = _points(plan)
    return plan


def _write_definition(run: RunDir, plan: SweepPlan) -> None:
    import tomli_w

    (run.path / CONFIGS_DIR).mkdir()
    (run.path / PROFILES_DIR).mkdir()
    for name in plan.configs:
        run.write(f"{CONFIGS_DIR}/{name}.toml", dump_toml(validate_config(plan.bases[name], name)))
        run.write(f"{PROFILES_DIR}/{name}.toml", dump_toml(plan.profiles[name]))
    definition = {
        "configs": plan.configs,
        "grid": [{"key": a.key, "values": list(a.values)} for a in plan.grid],
        "zip": [{"key": a.key, "values": list(a.values)} for a in plan.zipped],
    }
    if plan.duration_s is not None:
        definition["duration_s"] = plan.duration_s
    run.write(SWEEP, tomli_w.dumps(definition))


def load_plan(sweep_dir: Path) -> SweepPlan:
    """The plan of an existing sweep run directory (for --resume and the report)."""
    try:
        definition = read_toml(sweep_dir / SWEEP)
        configs = list(definition["configs"])
        axes = {
            k: [Axis(a["key"], tuple(a["values"])) for a in definition.get(k, [])]
            for k in ("grid", "zip")
        }
    except ConfigError as e:
        raise SweepError(f"{sweep_dir}: not a sweep run directory ({e})") from None
    except (KeyError, TypeError) as e:
        raise SweepError(f"{sweep_dir / SWEEP}: malformed sweep definition ({e})") from None
    bases, profiles = {}, {}
    for name in configs:
        bases[name] = read_toml(sweep_dir / CONFIGS_DIR / f"{name}.toml")
        path = sweep_dir / PROFILES_DIR / f"{name}.toml"
        profiles[name] = validate(Profile, read_toml(path), str(path))
    sources = {n: str(sweep_dir / CONFIGS_DIR / f"{n}.toml") for n in configs}
    plan = SweepPlan(
        configs, axes["grid"], axes["zip"], definition.get("duration_s"), bases, profiles, sources
    )
    plan.points = _points(plan)
    return plan


# --- results ------------------------------------------------------------------------------------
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


def read_results(sweep_dir: Path) -> pa.Table | None:
    """Every finished point of a sweep so far (parts in order; empty if none)."""
    parts = sorted((sweep_dir / RESULTS).glob(PART_GLOB))
    if not parts:
        return None
    tables = []
    for part in parts:
        try:
            tables.append(pq.read_table(part, page_checksum_verification=True))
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


# --- running ------------------------------------------------------------------------------------
def default_workers() -> int:
    return len(os.sched_getaffinity(0))


def open_client(scheduler: str | None, workers: int | None):
    """A Dask client: of the scheduler at `scheduler`, or of a new LocalCluster with one
    single-threaded worker process per core (the compiled loop is CPU-bound)."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    cluster = LocalCluster(
        n_workers=workers or default_workers(),
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        silence_logs=logging.ERROR,
        preload=["eleg_cli.pipelines.sweep_worker"],
    )
    return Client(cluster), cluster


@dataclass
class SweepOutcome:
    run: RunDir
    total: int
    completed: int
    failed: int
    status: str
    best: dict[str, dict]  # config name → its best row
    reason: str | None = None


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


def run_sweep(
    plan: SweepPlan,
    out_root: Path | None,
    command: list[str],
    scheduler: str | None = None,
    workers: int | None = None,
    stop: StopRequest | None = None,
    resume: Path | None = None,
    on_start: Callable[[RunDir, int], None] | None = None,
    on_result: Callable[[dict], None] | None = None,
    keep_runs: bool = False,
) -> SweepOutcome:
    """Run every point not yet in the results (all of them, unless resuming) and gather the
    results into the sweep run directory as they arrive. `keep_runs`: every point also writes
    its own run directory under the sweep's `runs/` (on a cluster, a path the workers share)."""
    stop = stop if stop is not None else StopRequest()
    schema = results_schema(plan)
    done: set[int] = set()
    if resume is not None:
        metadata = _read_metadata(resume)
        previous = read_results(resume)
        done = set(previous.column("point").to_pylist()) if previous is not None else set()
    todo = [p for p in plan.points if p.index not in done]
    # the cluster first: a scheduler out of reach leaves nothing behind
    client, cluster = open_client(scheduler, workers) if todo else (None, None)
    try:
        if resume is None:
            run = RunDir.create(out_root, plan.name, "sweep", command)
            _write_definition(run, plan)
        else:
            run = RunDir(resume, metadata)
            run.metadata.update(status="running", ended_utc=None, failure_reason=None)
            run.metadata.setdefault("resumed", []).append(command)
            run.save_metadata()
        writer = ResultsWriter(run.path / RESULTS, schema)
        if on_start is not None:
            on_start(run, len(todo))
        status, reason = "completed", None
        started = time.perf_counter()
        if todo:
            try:
                status, reason = _gather(client, plan, todo, writer, stop, on_result, keep_runs)
            except BaseException as e:
                writer.flush()
                run.finish("failed", f"{type(e).__name__}: {e}")
                raise
        writer.flush()
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    table = read_results(run.path)
    statuses = table.column("status").to_pylist() if table is not None else []
    completed = statuses.count("completed")
    best = best_rows(table)
    run.finish(
        status,
        reason,
        points=len(plan.points),
        points_completed=completed,
        points_failed=len(statuses) - completed,
        wall_s=time.perf_counter() - started,
        best={
            name: {k: row[k] for k in ("point", *plan.keys, OBJECTIVE)}
            for name, row in best.items()
        },
    )
    return SweepOutcome(
        run, len(plan.points), completed, len(statuses) - completed, status, best, reason
    )


def _read_metadata(path: Path, allow_running: bool = False) -> dict:
    try:
        metadata = json.loads((path / layout.METADATA).read_text())
    except (OSError, ValueError) as e:
        raise SweepError(f"{path}: not a sweep run directory ({e})") from None
    if not isinstance(metadata, dict) or metadata.get("backend") != "sweep":
        raise SweepError(f"{path}: not a sweep run directory (backend is not 'sweep')")
    if metadata.get("status") == "running" and not allow_running:
        raise SweepError(
            f"{path}: says it is still running: another eleg may be working on it (if none is, "
            "it crashed: set its metadata status to 'aborted' and resume)"
        )
    return metadata


def _gather(client, plan, todo, writer, stop, on_result, keep_runs) -> tuple[str, str | None]:
    """Submit the points, write each result as it arrives; (status, reason) at the end."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    profiles = {n: client.scatter(p, broadcast=True) for n, p in plan.profiles.items()}
    runs_dir = str(writer.directory.parent.resolve() / KEPT_RUNS) if keep_runs else None
    prefix = writer.directory.parent.name
    futures = {}
    for p in todo:
        f = client.submit(
            run_point,
            p.config,
            profiles[p.config_name],
            plan.duration_s,
            runs_dir,
            key=f"{prefix}-point-{p.index}",
            pure=False,
        )
        futures[f.key] = (f, p)
    # results are gathered by as_completed itself, on the client's loop (errors as values)
    pending = as_completed([f for f, _ in futures.values()], with_results=True, raise_errors=False)
    finished = 0
    while not pending.is_empty():
        if stop():
            client.cancel([f for f, _ in futures.values()])
            return "aborted", (
                f"interrupted by {stop.reason} after {finished} of {len(todo)} points"
            )
        if not pending.has_ready():
            time.sleep(0.05)
            continue
        for f, result in pending.next_batch(block=False):
            _, point = futures.pop(f.key)
            if isinstance(result, KilledWorker):
                result = _lost(f"the workers running it died ({result})")
            elif isinstance(result, BaseException):  # a failure of Dask's, not of the point
                result = _lost(f"{type(result).__name__}: {result}")
            row = {"point": point.index, "config": point.config_name, **point.values, **result}
            writer.add(row)
            finished += 1
            if on_result is not None:
                on_result(row)
    return "completed", None


def _lost(reason: str) -> dict:
    return {"status": "failed", "failure_reason": reason}


def write_best_config(plan: SweepPlan, index: int, path: Path) -> None:
    """The full config of point `index`, loadable with `eleg simulate --config PATH`."""
    try:
        write_atomic(path, dump_toml(plan.points[index].config))
    except OSError as e:
        raise SweepError(f"--best-config {path}: cannot be written ({e.strerror})") from None


def is_sweep(path: Path) -> bool:
    """Whether `path` is a sweep run directory (by its definition file)."""
    return (Path(path) / SWEEP).is_file()


def sweep_table(path: Path) -> tuple["pd.DataFrame", list[str]]:
    """The results of a sweep as a table, and its swept keys (for the report)."""
    _read_metadata(path, allow_running=True)  # a sweep's, in a format this eleg reads
    try:
        definition = read_toml(path / SWEEP)
        keys = [a["key"] for k in ("grid", "zip") for a in definition.get(k, [])]
    except (ConfigError, KeyError, TypeError) as e:
        raise SweepError(f"{path / SWEEP}: malformed sweep definition ({e})") from None
    table = read_results(path)
    if table is None:
        raise SweepError(f"{path}: no point has finished yet")
    return table.to_pandas(), keys
