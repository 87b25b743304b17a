"""`eleg identify`: fit the leg's model to a measured run."""

import json
import math
import sys
from pathlib import Path

import click

from eleg_cli.cli.errors import CliError
from eleg_cli.cli.options import cluster_options, output_options
from eleg_cli.cli.signals import signal_stop
from eleg_cli.errors import ElegError


@click.command()
@click.argument("run_dir", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option(
    "--fit",
    "keys",
    multiple=True,
    metavar="KEY",
    help="A plant parameter to fit, a dotted config key (of leg, contact, power_branch, "
    "esb_motor, tendon, esb), e.g. leg.trunk.mass_kg (repeatable, at least one).",
)
@click.option(
    "--bounds",
    multiple=True,
    metavar="KEY=LO:HI",
    help="Keep a fitted KEY within [LO, HI] [default: what the config schema allows].",
)
@click.option(
    "--window",
    default=None,
    metavar="START:END",
    help="Fit only the samples from START to END seconds of the profile [default: all].",
)
@cluster_options("one per fitted key, up to the cores")
@output_options("Print summary.json as one JSON object.")
def identify(run_dir, keys, bounds, window, scheduler, workers, out_root, as_json):
    """Fit the plant's parameters to a run (hardware or simulated): its profile is replayed under
    its own controller config with the --fit keys free, until the joint and motor angles, the
    currents and the pretensions match the measured ones. Writes a run directory with the
    fitted values (±1σ, correlations), residuals, energies, fitted.toml and the replay.

    \b
    Examples:
      eleg identify runs/<run> --fit leg.trunk.mass_kg --fit esb.knee.stiffness_N_per_m
      eleg identify runs/<run> --fit leg.trunk.mass_kg --window 5:30 --json
      eleg simulate --config runs/<identify run>/fitted.toml
    """
    # a signal ends it at once: until the fit is done nothing is written (and the identify
    # directory, written last, says `running` if it was cut short)
    with signal_stop(as_json):
        try:
            from eleg_cli.pipelines.identify import identify as run_identify
            from eleg_cli.pipelines.recording import RunSettings

            settings = RunSettings(out_root, sys.argv)
            outcome = run_identify(
                run_dir, list(keys), list(bounds), window, settings, scheduler, workers
            )
        except ElegError as e:
            raise CliError(e) from None
    s = outcome.summary
    if as_json:
        click.echo(json.dumps({"run_dir": str(outcome.run.path), **s}))
    else:
        click.echo(format_identify(outcome.run.path, s))


def _num(x: float | None, fmt: str = ".6g") -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:{fmt}}"


def format_identify(path: Path, s: dict) -> str:
    """The parameters, the residuals and the energies, as a person reads them."""
    lines = [f"run       {path}", "", f"{'parameter':<34} {'start':>12} {'fitted':>12} {'±1σ':>10}"]
    for key, p in s["parameters"].items():
        start, fitted, sigma = _num(p["start"]), _num(p["fitted"]), _num(p["sigma"], ".3g")
        lines.append(f"{key:<34} {start:>12} {fitted:>12} {sigma:>10}")
        if p.get("at_bound") and p["fitted"] is not None:
            lines.append("  at its bound: the fit was stopped there, its ±1σ says little")
        if p["not_identifiable"]:
            lines.append(f"  not identifiable from this run: {p['not_identifiable']}")
    lines += ["", f"{'residual RMS':<34} {'start':>12} {'fitted':>12}"]
    for signal, r in s["residual_rms"].items():
        lines.append(f"{signal:<34} {r['start']:>12.4g} {r['fitted']:>12.4g}")
    e = s["energy_consumed_J"]
    lines += [
        "",
        f"energy    measured {e['measured']:.2f} J, run's config {e['run_config']:.2f} J, "
        f"fitted plant {e['fitted_plant']:.2f} J",
        f"fitted    {s['fitted_config']}",
        f"replay    {s['replay_run']}",
    ]
    return "\n".join(lines)
