"""One simulated experiment from validated inputs to a finished run directory."""

from collections.abc import Callable
from pathlib import Path

from eleg_cli.analysis.summary import run_summary
from eleg_cli.config.loader import dump_toml
from eleg_cli.config.schema import Config, Profile
from eleg_cli.sim.simulator import SimResult, Simulation
from eleg_cli.store.mcap_log import write_mcap
from eleg_cli.store.rundir import RunDir
from eleg_cli.store.tables import write_samples


def segment_events(result: SimResult) -> list[dict]:
    """MCAP events for the start of each profile segment the run reached."""
    refs = result.references
    end = result.data[-1, 0] if len(result.data) else 0.0
    return [
        {"t_s": float(t), "kind": "segment", "message": label}
        for t, label in zip(refs.segment_starts_s, refs.segment_labels, strict=True)
        if t <= end
    ]


def run_simulation(
    config: Config,
    profile: Profile,
    out_root: Path,
    command: list[str],
    duration_s: float | None = None,
    on_start: Callable[[RunDir, int], None] | None = None,
    on_progress: Callable[[int], None] | None = None,
    on_stage: Callable[[str], None] = lambda stage: None,
) -> tuple[RunDir, SimResult, dict]:
    """Set up (fails before any directory exists on bad input), run, and write the run."""
    sim = Simulation(config, profile, duration_s)
    run = RunDir.create(out_root, config.name, "sim", command)
    config_toml = dump_toml(config)
    profile_toml = dump_toml(profile)
    run.write("config.toml", config_toml)
    run.write("profile.toml", profile_toml)
    if on_start is not None:
        on_start(run, sim.n_ticks)
    try:
        result = sim.run(on_progress)
    except KeyboardInterrupt:
        run.finish("aborted", "interrupted by the user before the first samples were kept")
        raise
    try:
        return _write_results(run, result, config, profile, config_toml, profile_toml, on_stage)
    except BaseException as e:
        run.finish("failed", f"writing the run failed: {type(e).__name__}: {e}")
        raise


def _write_results(run, result, config, profile, config_toml, profile_toml, on_stage):
    status = "completed" if result.completed else ("aborted" if result.aborted else "failed")
    events = segment_events(result)
    if result.failure:
        events.append({"t_s": result.failure_time_s, "kind": "fault", "message": result.failure})
    events.append({"t_s": float(result.data[-1, 0]), "kind": "status", "message": status})
    on_stage("writing samples.parquet")
    write_samples(
        run.path / "samples.parquet",
        result.columns,
        result.data,
        {"backend": "sim", "config": config.name, "profile": profile.name, "status": status},
    )
    on_stage("writing log.mcap")
    write_mcap(
        run.path / "log.mcap",
        run.started,
        result.columns,
        result.data,
        result.groups,
        events,
        metadata={
            "eleg": {"config_name": config.name, "profile": profile.name, "backend": "sim"},
            "config": {"config.toml": config_toml, "profile.toml": profile_toml},
        },
        attachments={"config.toml": config_toml, "profile.toml": profile_toml},
    )
    summary = run_summary(result.to_pandas())
    summary["status"] = status
    run.write_json("summary.json", summary)
    run.finish(status, result.failure, ticks=int(len(result.data)))
    return run, result, summary
