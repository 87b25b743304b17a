"""`eleg simulate`: run the model of leg, actuators, motors and control over a profile."""

import json
import sys
from pathlib import Path

import click

from eleg_cli import names
from eleg_cli.cli.errors import CliError
from eleg_cli.cli.options import (
    complete_profile,
    config_options,
    duration_option,
    label_option,
    live_options,
    log_rate_option,
    output_options,
    pace,
    serve_live,
)
from eleg_cli.cli.progress import Progress
from eleg_cli.cli.signals import signal_stop
from eleg_cli.errors import ElegError


@click.command()
@config_options("control.pretension.gain=1e-6")
@click.option(
    "--plant-set",
    "plant_overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Simulate a leg that differs from what its controller believes: KEY (of leg, contact, "
    "power_branch, esb_motor, tendon, esb) takes VALUE in the plant only, e.g. "
    "leg.trunk.mass_kg=22.5 (repeatable; recorded in plant.toml and metadata.json).",
)
@click.option(
    "--profile",
    default=None,
    shell_complete=complete_profile,
    help="Motion profile: a TOML path or a name in configs/profiles "
    "[default: the config's simulation.profile, the 140 s eLeg profile].",
)
@click.option(
    "--esb",
    "esb_file",
    default=None,
    type=click.Path(dir_okay=False),
    help="An esb.toml (from `eleg optimize`) whose [esb.*] tables replace the config's.",
)
@duration_option("Simulate only the first DURATION seconds of the profile.")
@output_options("Print one JSON object instead of text.")
@label_option
@log_rate_option
@live_options
@click.option(
    "--pace",
    type=float,
    default=None,
    metavar="FACTOR",
    callback=pace,
    help="Run at FACTOR × real time (1: as it would happen, to watch with --live) "
    "[default: as fast as it goes].",
)
def simulate(
    config_name,
    config_dirs,
    overrides,
    plant_overrides,
    profile,
    esb_file,
    duration,
    out_root,
    as_json,
    label,
    log_rate_hz,
    live,
    live_rate_hz,
    pace,
):
    """Simulate a configuration and write a run directory (MCAP log, Parquet samples, summary).

    Ctrl-C or SIGTERM stop the run between 2 s chunks: it ends `aborted` with every sample
    before the signal kept, and the command exits 130 (SIGINT) or 143 (SIGTERM).

    \b
    Examples:
      eleg simulate --config mono
      eleg simulate --config sea --set control.pretension.gain=0 --json
      eleg simulate --config mono --pace 1 --live 8765   # watch it in Foxglove
      eleg simulate --config mono --plant-set leg.trunk.mass_kg=22.5   # a heavier leg
      eleg simulate --config configs/my-leg.toml --profile configs/profiles/eleg140.toml --out runs/
    """
    with signal_stop(as_json) as stop, Progress(stop, as_json, "tick", True, False) as bar:
        try:
            from eleg_cli.config.loader import (
                load_config,
                load_plant,
                load_profile,
                resolve_profile_path,
            )  # here: pydantic and the schema cost 40 ms of --help

            config, config_path = load_config(config_name, overrides, esb_file, config_dirs)
            plant = load_plant(config_name, overrides, plant_overrides, esb_file, config_dirs)
            profile_def = load_profile(
                resolve_profile_path(config, config_path, profile, config_dirs)
            )
            from eleg_cli.pipelines.simulate import RunSettings, run_simulation  # when it runs

            settings = RunSettings(
                out_root, sys.argv, duration, label, log_rate_hz, stop, bar.start, bar.update,
                serve_live(live, live_rate_hz), pace,
            )  # fmt: skip
            outcome = run_simulation(config, profile_def, settings, plant)
        except ElegError as e:
            raise CliError(e) from None
    if as_json:
        click.echo(json.dumps({"run_dir": str(outcome.run.path), **outcome.summary}))
    else:
        click.echo(format_summary(outcome.run.path, outcome.summary))
    if stop.signum is not None:  # the run's status says whether its samples are complete
        click.echo(
            f"run {outcome.status}: {outcome.failure or 'signal after the last tick'}", err=True
        )
        raise click.exceptions.Exit(stop.exit_code)
    if outcome.exit_code:
        raise click.ClickException(f"run {outcome.status}: {outcome.failure}")


def _num(x, fmt=".1f", unit=""):
    return "n/a" if x is None else f"{x:{fmt}}{unit}"


def _per_joint(values, fmt) -> str:
    return ", ".join(f"{j} {_num(v, fmt)}" for j, v in zip(names.JOINTS, values, strict=True))


def format_summary(run_path: Path, s: dict) -> str:
    """A few lines a person reads at the end of a run (n/a where a value is not finite)."""
    motors = ", ".join(f"{m} {_num(v)}" for m, v in s["energy_consumed_by_motor_J"].items())
    torque = ", ".join(
        f"{j} {_num(m, '+.1f')}/{_num(p)}"
        for j, m, p in zip(
            names.JOINTS, s["sea_torque_mean_Nm"], s["sea_torque_peak_Nm"], strict=True
        )
    )
    track = _per_joint([None if e is None else e * 1e3 for e in s["tracking_error_rms_rad"]], ".2f")
    return "\n".join(
        [
            f"run       {run_path}  ({s['status']}, {s['duration_s']:.1f} s simulated)",
            f"energy    {_num(s['energy_consumed_J'])} J consumed "
            f"(PB {_num(s['energy_consumed_pb_J'])} J, ESB {_num(s['energy_consumed_esb_J'])} J), "
            f"net {_num(s['energy_net_J'])} J",
            f"          per motor [J]: {motors}",
            f"power     peak {_num(s['peak_electrical_power_W'], unit=' W')} (1 s average), "
            f"{_num(s['peak_electrical_power_instantaneous_W'], unit=' W')} instantaneous, "
            f"squat mean {_num(s['mean_electrical_power_squat_W'], unit=' W')}",
            f"SEA torque mean/peak [N m]: {torque}",
            f"tracking  RMS error [mrad]: {track}",
        ]
    )
