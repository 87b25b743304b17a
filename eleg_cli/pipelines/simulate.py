"""One simulated experiment from validated inputs to a finished run directory, and the pure
`simulate_one` (inputs → summary, no files) that sweeps run on their workers."""

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from eleg_cli import names
from eleg_cli.analysis.accumulate import RunAccumulator
from eleg_cli.config.loader import dump_toml
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.safety import OK
from eleg_cli.loop import LoopOutcome, StopRequest
from eleg_cli.pipelines.recording import chunk_recorder, recorder_kwargs
from eleg_cli.sim.simulator import Simulation
from eleg_cli.store import layout
from eleg_cli.store.layout import SIGNALS_RATE_HZ
from eleg_cli.store.recorder import Recorder, RecorderError, describe_os_error
from eleg_cli.store.rundir import RunDir

SQUAT_WINDOW_S = (80.0, 120.0)


@dataclass
class SimulationOutcome:
    run: RunDir
    summary: dict
    status: str  # completed | failed | aborted
    failure: str | None


def finite_or_none(value):
    """JSON-safe numbers: NaN and ±inf become None (null), containers recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    return value


def new_accumulator(esb_slots: tuple[str, ...], period_s: float) -> RunAccumulator:
    """The summary accumulator of a run with these ESBs at this control period."""
    return RunAccumulator(names.motors(esb_slots), period_s, SQUAT_WINDOW_S)


def end_of_run(sim: Simulation, outcome: LoopOutcome, failure: str | None, stop: StopRequest):
    """(status, reason) of a finished loop."""
    if outcome.code != OK:
        return "failed", failure
    if outcome.stopped:
        t = sim.time_of_tick(max(outcome.ticks - 1, 0))
        return "aborted", f"interrupted by {stop.reason} at t = {t:.3f} s"
    return "completed", None


def run_simulation(
    config: Config,
    profile: Profile,
    out_root: Path,
    command: list[str],
    duration_s: float | None = None,
    stop: StopRequest | None = None,
    on_start: Callable[[RunDir, int], None] | None = None,
    on_progress: Callable[[int], None] | None = None,
    label: str | None = None,
    log_rate_hz: float = SIGNALS_RATE_HZ,
) -> SimulationOutcome:
    """Set up (fails before any directory exists on bad input), run, record while running
    (`log_rate_hz`: of the log's /eleg/* topics; inf: every tick)."""
    stop = stop if stop is not None else StopRequest()
    sim = Simulation(config, profile, duration_s)
    run = RunDir.create(out_root, config.name, sim.backend.name, command, label)
    config_toml, profile_toml = dump_toml(config), dump_toml(profile)
    run.write(layout.CONFIG, config_toml)
    run.write(layout.PROFILE, profile_toml)
    acc = new_accumulator(sim.esb_slots, sim.config.simulation.control_period_s)
    index = {c: i for i, c in enumerate(sim.columns)}
    texts = {"config.toml": config_toml, "profile.toml": profile_toml}
    consumers = (lambda rows: acc.feed_rows(rows, index),)
    kwargs = recorder_kwargs(
        run, config, profile, sim.backend.name, sim.columns, sim.groups, texts, log_rate_hz
    )
    run.write(layout.URDF, kwargs["robot"].urdf)
    recorder = Recorder(**kwargs, consumers=consumers)
    if on_start is not None:
        on_start(run, sim.n_ticks)
    record = chunk_recorder(recorder, sim.refs, on_progress)

    try:
        result = sim.run(record, stop)
        status, reason = end_of_run(sim, result.outcome, result.failure, stop)
        end_t = sim.time_of_tick(max(result.outcome.ticks - 1, 0))
        if result.failure:
            recorder.add_events([{"t_s": end_t, "kind": "fault", "message": result.failure}])
        recorder.add_events([{"t_s": end_t, "kind": "status", "message": status}])
        recorder.close()
    except RecorderError as e:
        status, reason = "failed", str(e)
    except BaseException as e:
        run.finish("failed", f"{type(e).__name__}: {e}", ticks=recorder.rows_written)
        raise
    summary = finite_or_none({**acc.summary(), "status": status, "failure_reason": reason})
    run.release_reserve()  # the summary and the final metadata fit even on a full disk
    try:
        run.write_json(layout.SUMMARY, summary)
    except OSError as e:
        status, reason = "failed", f"writing {layout.SUMMARY} failed: {describe_os_error(e)}"
    run.finish(status, reason, ticks=recorder.rows_written)
    return SimulationOutcome(run, summary, status, reason)


def simulate_one(
    config: Config, profile: Profile, duration_s: float | None = None
) -> tuple[dict, str | None]:
    """The summary.json numbers of one simulation and its failure reason, without writing
    anything: what a sweep point computes."""
    sim = Simulation(config, profile, duration_s)
    acc = new_accumulator(sim.esb_slots, sim.config.simulation.control_period_s)
    index = {c: i for i, c in enumerate(sim.columns)}
    result = sim.run(lambda rows: acc.feed_rows(rows, index), reuse_rows=True)
    status, reason = end_of_run(sim, result.outcome, result.failure, StopRequest())
    return finite_or_none({**acc.summary(), "status": status}), reason
