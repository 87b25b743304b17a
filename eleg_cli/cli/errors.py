"""eleg's errors as click exceptions: one line on stderr and the error's exit code."""

import click

from eleg_cli.errors import ElegError


def one_line(text: str) -> str:
    """A message as one printable line: third-party causes (Arrow, SciPy) bring newlines and
    control bytes that would break the promise of one line, or the terminal."""
    return " ".join("".join(ch if ch.isprintable() else " " for ch in text).split())


def for_terminal(text: str) -> str:
    """Text read from files (a run's label, a sweep's values) made safe to print: a control
    character other than a newline is shown escaped (`\\x1b`), never sent to the terminal."""
    return "".join(
        ch if ch.isprintable() or ch == "\n" else ch.encode("unicode_escape").decode()
        for ch in text
    )


class CliError(click.ClickException):
    def __init__(self, error: ElegError):
        super().__init__(one_line(str(error)))
        self.exit_code = error.exit_code
