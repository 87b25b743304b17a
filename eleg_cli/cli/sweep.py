"""`eleg sweep`: parameter studies on Dask distributed, one simulation per grid point."""

import json
import sys
from pathlib import Path

import click

from eleg_cli.cli.errors import CliError, for_terminal
from eleg_cli.cli.options import cluster_options, complete_config, complete_profile, duration_option
from eleg_cli.cli.progress import Progress
from eleg_cli.cli.signals import signal_stop
from eleg_cli.errors import ElegError


def _best_path(path: Path, config: str, several: bool) -> Path:
    """--best-config FILE, with the config's name before the suffix when there are several."""
    return path.with_name(f"{path.stem}-{config}{path.suffix or '.toml'}") if several else path


@click.command()
@click.option(
    "--config",
    "-c",
    "config_names",
    multiple=True,
    shell_complete=complete_config,
    help="A config name or TOML path (repeatable: each is swept over the same grid) "
    "[default: mono].",
)
@click.option(
    "--grid",
    multiple=True,
    metavar="KEY=SPEC",
    help="A swept config key (repeatable; the axes span a full product). SPEC: [a, b, ...], "
    "START:STOP:STEP (inclusive), linspace(A, B, N), logspace(A, B, N) or one value.",
)
@click.option(
    "--zip",
    "zipped",
    multiple=True,
    metavar="KEY=SPEC",
    help="A key that moves together with the other --zip keys (same number of values).",
)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="As in simulate.")
@click.option(
    "--plant-set",
    "plant_overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="As in simulate: every point's simulated leg takes VALUE, after the point's values; "
    "its controller keeps the point's config.",
)
@click.option(
    "--config-dir",
    "config_dirs",
    multiple=True,
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    help="A directory of your own named configs (repeatable).",
)
@click.option(
    "--profile",
    default=None,
    shell_complete=complete_profile,
    help="A motion profile for every point, as in simulate.",
)
@click.option(
    "--esb", "esb_file", default=None, type=click.Path(dir_okay=False), help="As in simulate."
)
@duration_option("Simulate only the first DURATION seconds of the profile at every point.")
@cluster_options("one per core")
@click.option(
    "--resume",
    type=click.Path(file_okay=False, exists=True, path_type=Path),
    default=None,
    help="Finish the points a sweep run directory does not have yet (its grid and configs are "
    "read from it; --config, --grid, --zip, --set and --duration are not given).",
)
@click.option(
    "--keep-runs",
    is_flag=True,
    help="Also write every point's run directory (MCAP, Parquet) under the sweep's runs/.",
)
@click.option(
    "--best-config",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the best point's full config here (with several configs: FILE-<config>.toml).",
)
@click.option(
    "--out",
    "out_root",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs"),
    show_default=True,
    help="Where the sweep run directory is created.",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def sweep(
    config_names,
    grid,
    zipped,
    overrides,
    plant_overrides,
    config_dirs,
    profile,
    esb_file,
    duration,
    scheduler,
    workers,
    resume,
    keep_runs,
    best_config,
    out_root,
    as_json,
):
    """Simulate every point of a parameter grid on Dask and gather the results into one
    sweep run directory (sweep.parquet: one row per point). The best point (least consumed
    energy) of each config is printed. Ctrl-C keeps every finished point: --resume finishes.

    \b
    Examples:
      eleg sweep --config mono --config bi --grid 'control.pretension.gain=logspace(-8,-4,17)'
      eleg sweep --grid 'leg.trunk.mass_kg=10:30:5' --grid 'esb.knee.stiffness_N_per_m=[4000,8600]'
      eleg sweep --config bi --zip 'a=[1,2]' --zip 'b=[3,4]' --duration 60
      eleg sweep ... --scheduler tcp://10.0.0.5:8786
      eleg sweep --grid 'control.pretension.gain=[1e-7,3e-7]' --plant-set leg.trunk.mass_kg=25
    """
    given = config_names or grid or zipped or overrides or plant_overrides or duration
    if resume is not None and given:
        raise click.UsageError("--resume reads the sweep from its directory: give only --resume")
    counts = {"done": 0, "failed": 0}

    def on_result(row):
        counts["done"] += 1
        counts["failed"] += row["status"] != "completed"
        bar.update(counts["done"], failed=counts["failed"])

    with signal_stop(as_json) as stop, Progress(stop, as_json, "point") as bar:
        try:
            from eleg_cli.pipelines import sweep as pipeline  # imported when it runs
            from eleg_cli.pipelines.recording import RunSettings

            if scheduler is not None:
                pipeline.check_scheduler(scheduler)  # before the points are planned
            if resume is not None:
                plan = pipeline.load_plan(resume)
            else:
                plan = pipeline.plan_sweep(
                    list(config_names) or ["mono"],
                    list(grid),
                    list(zipped),
                    list(overrides),
                    esb_file,
                    profile,
                    duration,
                    list(config_dirs),
                    list(plant_overrides),
                )
            _say_capped(pipeline, scheduler, workers, len(plan.points))
            settings = RunSettings(out_root, sys.argv, stop=stop, on_start=bar.start)
            options = pipeline.SweepOptions(scheduler, workers, resume, keep_runs)
            outcome = pipeline.run_sweep(plan, settings, options, on_result)
            written = _write_best(pipeline, plan, outcome, best_config)
        except ElegError as e:
            raise CliError(e) from None
    if as_json:
        click.echo(
            json.dumps(
                {
                    "run_dir": str(outcome.run.path),
                    "status": outcome.status,
                    "failure_reason": outcome.reason,
                    "points": outcome.total,
                    "completed": outcome.completed,
                    "failed": outcome.failed,
                    "best": {n: _jsonable(r) for n, r in outcome.best.items()},
                    "best_configs": [str(p) for p in written],
                }
            )
        )
    else:
        click.echo(for_terminal(format_outcome(outcome, plan.keys, written)))
    if stop.signum is not None:
        click.echo(f"sweep {outcome.status}: {outcome.reason}; --resume finishes it", err=True)
        raise click.exceptions.Exit(stop.exit_code)
    if outcome.status != "completed":
        raise click.ClickException(f"sweep {outcome.status}: {outcome.reason}")


def _say_capped(pipeline, scheduler, workers: int | None, points: int) -> None:
    """One line on stderr when --workers asks for more local workers than are used."""
    used = pipeline.capped_workers(workers, points)
    if scheduler is None and workers is not None and workers > used:
        click.echo(
            f"--workers {workers}: starting {used} (at most one per core and one per point)",
            err=True,
        )


def _jsonable(row: dict) -> dict:
    return {k: v for k, v in row.items() if not isinstance(v, float) or v == v}


def _write_best(pipeline, plan, outcome, path: Path | None) -> list[Path]:
    if path is None:
        return []
    written = []
    for name, row in outcome.best.items():
        target = _best_path(path, name, len(plan.configs) > 1)
        pipeline.write_best_config(plan, row["point"], target)
        written.append(target)
    return written


def format_outcome(outcome, keys: list[str], written: list[Path]) -> str:
    lines = [
        f"sweep     {outcome.run.path}  ({outcome.status}: {outcome.completed} of "
        f"{outcome.total} points completed, {outcome.failed} failed)"
    ]
    for name, row in outcome.best.items():
        shown = ", ".join(
            f"{k}={row[k]:.4g}" if isinstance(row[k], float) else f"{k}={row[k]}" for k in keys
        )
        lines.append(f"best      {name}: {shown}  →  {row['energy_consumed_J']:.1f} J consumed")
    if not outcome.best:
        lines.append("best      none: no point completed")
    lines += [f"config    {p}" for p in written]
    return "\n".join(lines)
