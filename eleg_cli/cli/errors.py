"""eleg's errors as click exceptions: one line on stderr and the error's exit code."""

import click

from eleg_cli.errors import ElegError


def one_line(text: str) -> str:
    """A message as one printable line: third-party causes (Arrow, SciPy) bring newlines and
    control bytes that would break the promise of one line, or the terminal."""
    return " ".join("".join(ch if ch.isprintable() else " " for ch in text).split())


class CliError(click.ClickException):
    def __init__(self, error: ElegError):
        super().__init__(one_line(str(error)))
        self.exit_code = error.exit_code
