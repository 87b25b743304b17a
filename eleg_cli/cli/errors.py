"""eleg's errors as click exceptions: one line on stderr and the error's exit code."""

import click

from eleg_cli.errors import ElegError


class CliError(click.ClickException):
    def __init__(self, error: ElegError):
        super().__init__(str(error))
        self.exit_code = error.exit_code
