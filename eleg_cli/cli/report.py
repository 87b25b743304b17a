"""`eleg report`: the paper's figures and tables as one HTML page plus PNG and SVG files."""

from pathlib import Path

import click

from eleg_cli.cli.errors import CliError
from eleg_cli.errors import ElegError


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Directory for report.html and figures/ (must be new).",
)
def report(runs, out_dir):
    """Profile, tracking, torques, power, tendon work, cumulative energy and the energy table of
    the runs given (and torque landscapes of optimize runs).

    \b
    Examples:
      eleg report runs/<sea run> runs/<mono run> runs/<bi run> --out reports/eleg140
      eleg report runs/<bi sim run> runs/<bi hardware run> --out reports/sim-vs-hw
    """
    try:
        from eleg_cli.pipelines.report import build_report  # imported when it runs

        outcome = build_report(list(runs), out_dir)
    except ElegError as e:
        raise CliError(e) from None
    click.echo(f"report  {outcome.html}")
    click.echo(f"figures {len(outcome.figures)} files in {outcome.html.parent / 'figures'}")
