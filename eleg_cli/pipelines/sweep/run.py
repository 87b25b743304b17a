"""Running a sweep on Dask distributed: one simulation per point (`run_point`, what a worker
runs), on a LocalCluster of single-threaded worker processes or an existing scheduler, the
results gathered as they finish."""

import contextlib
import logging
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eleg_cli.config.schema import Config, Profile
from eleg_cli.errors import ElegError
from eleg_cli.pipelines.recording import RunSettings
from eleg_cli.pipelines.sweep.plan import SweepError, SweepPlan, read_metadata, write_definition
from eleg_cli.pipelines.sweep.results import (
    OBJECTIVE,
    RESULTS,
    ResultsWriter,
    best_rows,
    flatten_summary,
    read_results,
    results_schema,
)
from eleg_cli.pipelines.sweep_worker import dask_loggers, silence_dask
from eleg_cli.store.layout import describe_os_error
from eleg_cli.store.rundir import RunDir

KEPT_RUNS = "runs"  # --keep-runs: one run directory per point


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):  # not on a Dask worker (a test running points in turn)
        return f"local:{os.getpid()}"


def run_point(
    config: Config,
    profile: Profile,
    duration_s: float | None,
    runs_dir: str | None = None,
    plant: Config | None = None,
) -> dict[str, Any]:
    """One point: its summary metrics, status and reason, wall time and worker, and its run
    directory if it writes one into `runs_dir`; `plant`: its simulated leg, where it differs.
    Metrics of a failed point are null (a run cut short by a fault would look cheap), except
    how far it got. Never raises for a bad point: one point must not stop a sweep."""
    from eleg_cli.pipelines.simulate import RunSettings, run_simulation, simulate_one

    start = time.perf_counter()
    run_dir = None
    try:
        if runs_dir is None:
            summary, reason = simulate_one(config, profile, duration_s, plant)
        else:
            settings = RunSettings(Path(runs_dir), ["eleg sweep"], duration_s)
            outcome = run_simulation(config, profile, settings, plant)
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


def default_workers() -> int:
    return len(os.sched_getaffinity(0))


def capped_workers(requested: int | None, points: int) -> int:
    """Local workers for `points` points: as requested (default one per core), but never more
    than the cores (the loop is CPU-bound) nor the points (an idle worker costs ~80 MB)."""
    return max(1, min(requested or default_workers(), default_workers(), points))


SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")  # Dask's comms that cross processes


def check_scheduler(address: str) -> str:
    """`address` if it names a Dask scheduler eleg can reach (SCHEME://HOST:PORT), else a
    SweepError saying what was expected."""
    from urllib.parse import urlsplit

    expected = f"expected SCHEME://HOST:PORT with SCHEME one of {', '.join(SCHEDULER_SCHEMES)}"
    try:
        parts = urlsplit(address.strip())
        port = parts.port
    except ValueError as e:
        raise SweepError(f"--scheduler {address}: {expected} ({e})") from None
    if parts.scheme not in SCHEDULER_SCHEMES or not parts.hostname or port is None or port == 0:
        raise SweepError(f"--scheduler {address}: {expected}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise SweepError(f"--scheduler {address}: {expected} (nothing after the port)")
    return address.strip()


def reach(address: str, timeout_s: float = 10.0) -> None:
    """Raise OSError unless a TCP connection to the scheduler's host and port opens: a port that
    refuses is said at once, where Dask's client would retry it for its whole timeout."""
    from urllib.parse import urlsplit

    parts = urlsplit(address)
    if parts.scheme != "ucx":  # every other scheme runs over TCP
        socket.create_connection((parts.hostname, parts.port), timeout=timeout_s).close()


def open_client(scheduler: str | None, workers: int):
    """A Dask client: of the scheduler at `scheduler`, or of a new LocalCluster of `workers`
    single-threaded worker processes (the compiled loop is CPU-bound). The local scheduler's
    HTTP routes (health, metrics), which Dask starts even without a dashboard, listen on a free
    loopback port: at Dask's default, 8787, it warns whenever another cluster holds that."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            reach(check_scheduler(scheduler))
            return Client(check_scheduler(scheduler), timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as e:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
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


@dataclass(frozen=True)
class SweepOptions:
    """Where a sweep's points run and what it keeps: the address of a Dask scheduler (None: a
    local cluster of `workers`), a sweep directory to finish (`resume`), and every point's own
    run directory under the sweep's `runs/` (`keep_runs`; on a cluster, a path the workers
    share)."""

    scheduler: str | None = None
    workers: int | None = None
    resume: Path | None = None
    keep_runs: bool = False


def run_sweep(
    plan: SweepPlan,
    settings: RunSettings,
    options: SweepOptions = SweepOptions(),  # noqa: B008 - frozen
    on_result: Callable[[dict], None] | None = None,
) -> SweepOutcome:
    """Run every point not yet in the results (all of them, unless resuming) and gather the
    results into the sweep run directory as they arrive (`settings.out_root`, unless
    resuming; `on_result` gets each point's row)."""
    schema = results_schema(plan)
    done: set[int] = set()
    metadata = None
    if options.resume is not None:
        metadata = read_metadata(options.resume)
        previous = read_results(options.resume)
        done = set(previous.column("point").to_pylist()) if previous is not None else set()
    todo = [p for p in plan.points if p.index not in done]
    # the cluster first: a scheduler out of reach leaves nothing behind
    workers = capped_workers(options.workers, len(todo))
    client, cluster = open_client(options.scheduler, workers) if todo else (None, None)
    run = None
    try:
        run = _sweep_dir(plan, settings, options.resume, metadata)
        writer = ResultsWriter(run.path / RESULTS, schema)
        if settings.on_start is not None:
            settings.on_start(run, len(todo))
        status, reason = "completed", None
        started = time.perf_counter()
        if todo:
            try:
                status, reason = _gather(
                    client, plan, todo, writer, settings.stop, on_result, options.keep_runs
                )
            except BaseException as e:
                if not isinstance(e, OSError):  # a full disk is the handler's below
                    writer.flush()
                    run.finish("failed", f"{type(e).__name__}: {e}")
                raise
        writer.flush()
    except OSError as e:  # a full disk: what was written is kept, and --resume goes on
        if run is None:
            raise SweepError(f"--out {settings.out_root}: {describe_os_error(e)}") from None
        raise run.fail_writing(e, summary=False) from None
    finally:
        with quiet_shutdown():
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
    return _finish(run, plan, status, reason, time.perf_counter() - started)


@contextlib.contextmanager
def quiet_shutdown():
    """Dask's loggers silenced while the client and cluster close: after a Ctrl-C the
    in-process scheduler may still report to the closing client, and logs each such attempt
    as CRITICAL with a traceback; the sweep's status already says how it ended."""
    loggers = dask_loggers()
    levels = [log.level for log in loggers]
    silence_dask()
    try:
        yield
    finally:
        for log, level in zip(loggers, levels, strict=True):
            log.setLevel(level)


def _sweep_dir(plan: SweepPlan, settings: RunSettings, resume: Path | None, metadata) -> RunDir:
    """A new sweep run directory with the sweep's definition, or the one to finish (with its
    `metadata`)."""
    if resume is None:
        run = RunDir.create(settings.out_root, plan.name, "sweep", settings.command)
        write_definition(run, plan)
        return run
    run = RunDir(resume, metadata)
    run.metadata.update(status="running", ended_utc=None, failure_reason=None)
    run.metadata.setdefault("resumed", []).append(settings.command)
    run.save_metadata()
    return run


def _finish(run: RunDir, plan: SweepPlan, status: str, reason, wall_s: float) -> SweepOutcome:
    """The sweep's status, point counts and best points in its metadata; its outcome."""
    table = read_results(run.path, columns=["point", "config", *plan.keys, OBJECTIVE, "status"])
    statuses = table.column("status").to_pylist() if table is not None else []
    completed = statuses.count("completed")
    best = best_rows(table)
    run.finish(
        status,
        reason,
        points=len(plan.points),
        points_completed=completed,
        points_failed=len(statuses) - completed,
        points_missing=len(plan.points) - len(statuses),
        wall_s=wall_s,
        best={
            name: {k: row[k] for k in ("point", *plan.keys, OBJECTIVE)}
            for name, row in best.items()
        },
    )
    return SweepOutcome(
        run, len(plan.points), completed, len(statuses) - completed, status, best, reason
    )


IN_FLIGHT_PER_THREAD = 4  # points queued per worker thread: busy workers, memory flat in points
FETCH_TIMEOUT_S = 10.0  # for a finished point's result; a result is a dict of a few numbers
FETCH_ATTEMPTS = 3  # runs of a point whose result cannot be fetched, before it counts as lost


def _gather(client, plan, todo, writer, stop, on_result, keep_runs) -> tuple[str, str | None]:
    """Submit the points a few per worker at a time and write each result as it arrives;
    (status, reason) at the end. A point Dask loses (a scheduler gone, a cancelled task) is
    not written, so that --resume runs it, and no more are submitted after one is lost.

    `as_completed` says which points finished; their results are fetched here (`_fetch`). Its
    own fetching (`with_results`) waited forever for two results after a worker died, both in
    memory on a live worker (a CI run of 2026-12-23; dask/distributed#6074). A point whose
    result cannot be fetched is run again, up to FETCH_ATTEMPTS times."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    profiles = {n: client.scatter(p, broadcast=True) for n, p in plan.profiles.items()}
    runs_dir = str(writer.directory.parent.resolve() / KEPT_RUNS) if keep_runs else None
    prefix = writer.directory.parent.name
    window = IN_FLIGHT_PER_THREAD * max(1, sum(client.nthreads().values()))
    queue, in_flight = iter(todo), {}
    pending = as_completed([])
    finished, lost = 0, []

    def submit(p, attempt=1):
        args = (plan.config(p), profiles[p.config_name], plan.duration_s, runs_dir, plan.plant(p))
        key = f"{prefix}-point-{p.index}" + (f"-attempt-{attempt}" if attempt > 1 else "")
        f = client.submit(run_point, *args, key=key, pure=False)
        in_flight[f.key] = (f, p, attempt)
        pending.add(f)

    while True:
        while not lost and len(in_flight) < window and (p := next(queue, None)) is not None:
            submit(p)
        if pending.is_empty():
            break
        if stop():
            client.cancel([f for f, _, _ in in_flight.values()])
            return "aborted", (
                f"interrupted by {stop.reason} after {finished} of {len(todo)} points"
            )
        if not pending.has_ready():
            time.sleep(0.05)
            continue
        for f in pending.next_batch(block=False):
            _, point, attempt = in_flight.pop(f.key)
            result, fetched = _fetch(client, f)
            if not fetched:
                f.release()
                if attempt < FETCH_ATTEMPTS:
                    submit(point, attempt + 1)
                else:
                    lost.append(f"no result of point {point.index} in {attempt} runs")
                continue
            if isinstance(result, KilledWorker):  # the point itself kills its workers
                result = _lost(f"the workers running it died ({result})")
            elif isinstance(result, BaseException):  # Dask's failure, not the point's
                lost.append(f"{type(result).__name__}: {result}".rstrip(": "))
                continue
            row = {"point": point.index, "config": point.config_name, **point.values, **result}
            writer.add(row)
            finished += 1
            if on_result is not None:
                on_result(row)
    if lost:
        missing = len(todo) - finished
        return "failed", (
            f"{missing} of {len(todo)} points did not run ({lost[0]}): --resume runs them"
        )
    return "completed", None


def _fetch(client, future) -> tuple[object, bool]:
    """(result, True) for a finished point; (exception, True) for a task that raised
    (KilledWorker) or that Dask cancelled; (None, False) when a finished point's result could
    not be fetched: its worker died meanwhile (the point is then lost or being rerun), or
    nothing came in FETCH_TIMEOUT_S, through the scheduler (as Dask fetches: a remote
    cluster's workers may be out of the client's reach) nor straight from the worker holding
    it (the scheduler's gathers hung in a CI run)."""
    from concurrent.futures import CancelledError

    status = future.status
    if status == "error":
        try:
            return future.exception(timeout=FETCH_TIMEOUT_S), True
        except Exception:  # noqa: BLE001 - whatever kept it, the point runs again
            return None, False
    if status == "cancelled":
        return CancelledError("Dask cancelled it"), True
    if status == "finished":
        for direct in (False, True):
            try:
                gathered = client.sync(
                    client._gather, [future], direct=direct, callback_timeout=FETCH_TIMEOUT_S
                )
            except Exception:  # noqa: BLE001 - whatever kept it: the other way, then again
                continue
            return gathered[0], True
    return None, False


def _lost(reason: str) -> dict:
    return {"status": "failed", "failure_reason": reason}
