"""The `eleg` command: a thin click layer over the Python API. The only place that prints."""

import click

from eleg_cli.cli.analyze import analyze
from eleg_cli.cli.hardware import emulate_command, run_hardware_command
from eleg_cli.cli.identify import identify
from eleg_cli.cli.optimize import optimize
from eleg_cli.cli.report import report
from eleg_cli.cli.simulate import simulate
from eleg_cli.cli.sweep import sweep


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="eleg", prog_name="eleg")  # looked up when asked
def cli() -> None:
    """Design, simulate, run and compare compliantly actuated eLeg robot legs."""


cli.add_command(simulate)
cli.add_command(optimize)
cli.add_command(sweep)
cli.add_command(analyze)
cli.add_command(report)
cli.add_command(identify)
cli.add_command(run_hardware_command)
cli.add_command(emulate_command)
