"""`eleg analyze`: per-run analysis tables written into each run, and their comparison."""

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from eleg_cli import __version__
from eleg_cli.analysis.energy import (
    energy_balance,
    energy_row,
    five_second_averages,
    motor_constants,
    reductions,
)
from eleg_cli.analysis.power_flows import power_flow_table, tendon_power_flows
from eleg_cli.analysis.torques import torque_table
from eleg_cli.config.loader import dump_toml
from eleg_cli.model.params import actuator_params, esb_slots
from eleg_cli.store.layout import write_atomic
from eleg_cli.store.rundir import git_revision
from eleg_cli.store.runs import Run, RunError, open_run
from eleg_cli.store.tables import table_parquet


@dataclass
class RunAnalysis:
    run: Run
    label: str
    energy: dict
    torques: pd.DataFrame
    power_flows: pd.DataFrame  # summary per tendon (empty for SEA-only)
    flow_series: pd.DataFrame
    averages: pd.DataFrame
    balance: pd.DataFrame
    reduction: dict = field(default_factory=dict)


def labels_for(runs: list[Run]) -> list[str]:
    """Each run's --label, else its config's name; the directory name where two runs would
    share one."""
    wanted = [r.metadata.get("label") or r.name for r in runs]
    return [w if wanted.count(w) == 1 else r.path.name for w, r in zip(wanted, runs, strict=True)]


def pick_baseline(runs: list[Run], labels: list[str], baseline: Path | None) -> str:
    """The run marked as baseline; by default the first run without an ESB (SEA-only)."""
    if baseline is not None:
        for r, label in zip(runs, labels, strict=True):
            if r.path.resolve() == Path(baseline).resolve():
                return label
        raise RunError(f"--baseline {baseline} is not one of the runs given")
    for r, label in zip(runs, labels, strict=True):
        if not r.config.esb:
            return label
    return labels[0]


def profile_ticks(run: Run) -> int | None:
    """Ticks of the profile proper: a hardware run's controlled stop after it does not count."""
    return run.metadata.get("profile_ticks", run.metadata.get("ticks"))


def check_same_profile(runs: list[Run]) -> None:
    """Runs compared must have followed the same profile for the same time."""
    first = runs[0]
    for r in runs[1:]:
        if r.profile_text != first.profile_text:
            raise RunError(
                f"{r.path} and {first.path} ran different profiles: their energies and "
                "torques are not comparable (compare runs of one profile)"
            )
        if profile_ticks(r) != profile_ticks(first):
            raise RunError(
                f"{r.path} ran {profile_ticks(r)} ticks of the profile and {first.path} "
                f"{profile_ticks(first)}: compare runs of the same duration"
            )


def profile_samples(run: Run):
    """The run's samples over the profile: a hardware run's ramp into the first pose (t < 0)
    and its controlled stop are cut off."""
    df = run.samples()
    start = run.metadata.get("start_ramp_ticks") or 0
    n = run.metadata.get("profile_ticks")
    return df.iloc[start : start + n if n is not None else None]


def run_tendons(run: Run) -> dict[str, tuple]:
    """ESB slot → (topology row, stiffness N/m) from the run's resolved config."""
    return {
        e: (tuple(run.config.esb[e].topology_m_per_rad), run.config.esb[e].stiffness_N_per_m)
        for e in esb_slots(run.config)
    }


def analyze_runs(
    paths: list[Path],
    baseline: Path | None,
    squat_window_s: tuple[float, float],
    write_tables: bool = True,
) -> tuple[list[RunAnalysis], str]:
    """Analyse each run and compute reductions vs the baseline; `write_tables`: also write each
    run's analysis/*.parquet (what `eleg analyze` is for; a report only reads its runs)."""
    seen: dict[Path, Path] = {}
    for p in paths:
        key = Path(p).resolve()
        if key in seen:
            raise RunError(f"{p} is given twice (also as {seen[key]})")
        seen[key] = p
    runs = [open_run(p) for p in paths]
    check_same_profile(runs)
    labels = labels_for(runs)
    base = pick_baseline(runs, labels, baseline)
    results = []
    for run, label in zip(runs, labels, strict=True):
        df = profile_samples(run)
        if len(df) < 2:
            raise RunError(f"{run.path}: {len(df)} samples recorded, too few to analyse")
        motors = motor_constants(actuator_params(run.config), esb_slots(run.config))
        tendons = run_tendons(run)
        results.append(
            RunAnalysis(
                run=run,
                label=label,
                energy=energy_row(df, squat_window_s),
                torques=torque_table(df),
                power_flows=power_flow_table(df, tendons),
                flow_series=tendon_power_flows(df, tendons),
                averages=five_second_averages(df),
                balance=energy_balance(df, motors),
            )
        )
    red = reductions({r.label: r.energy for r in results}, base)
    for r in results:
        r.reduction = red[r.label]
        if not write_tables:
            continue
        try:
            write_analysis(r, base)
        except OSError as e:
            raise RunError(
                f"{r.run.path / 'analysis'}: cannot write the analysis tables ({e.strerror}): "
                "analyse a copy of a read-only run"
            ) from None
    return results, base


def write_analysis(r: RunAnalysis, baseline: str) -> None:
    out = r.run.path / "analysis"
    out.mkdir(exist_ok=True)
    energy = {
        "run": r.label,
        "baseline": baseline,
        **r.energy,
        **{f"reduction_{k}": v for k, v in r.reduction.items()},
    }
    tables = {
        "energy": pd.DataFrame([energy]),
        "torques": r.torques,
        "power_averages_5s": r.averages,
        "energy_balance": r.balance,
    }
    if len(r.power_flows):
        tables["power_flows"] = r.power_flows
        tables["power_flow_series"] = r.flow_series
    metadata = {
        "format_version": str(r.run.metadata.get("format_version")),
        "eleg_version": __version__,
        "git_revision": git_revision(),
        "run": str(r.run.path),
        "run_started_utc": str(r.run.metadata.get("started_utc")),
        "config": r.run.name,
        "baseline": baseline,
        "config.toml": dump_toml(r.run.config),  # the resolved config the run ran with
    }
    for name, table in tables.items():
        write_atomic(out / f"{name}.parquet", table_parquet(table, metadata))
