"""SIGINT and SIGTERM for a command that writes a run: before the run directory exists they
interrupt at once (nothing to keep); once it exists they ask the loop to stop, so the run ends
`aborted` with every sample before the signal written, and the command exits 128 + signal."""

import signal
from contextlib import contextmanager

from eleg_cli.loop import StopRequest

HANDLED = (signal.SIGINT, signal.SIGTERM)


class Interrupted(BaseException):
    """A signal arrived before there was anything to keep. A BaseException, like
    KeyboardInterrupt, so that no `except Exception` on the way (numba's compiler) eats it."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


class SignalStop(StopRequest):
    """A StopRequest that the handled signals set once `arm()` is called."""

    def __init__(self) -> None:
        super().__init__()
        self.signum: int | None = None
        self.armed = False

    def arm(self) -> None:
        self.armed = True

    def handle(self, signum, frame) -> None:
        if not self.armed:
            raise Interrupted(signum)
        if self.signum is None:
            self.signum = signum
            self.set(signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or signal.SIGINT)


@contextmanager
def signal_stop():
    """Install the handlers for the duration of a command; restore the previous ones after."""
    stop = SignalStop()
    previous = {s: signal.signal(s, stop.handle) for s in HANDLED}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def interrupted(e: Interrupted, as_json: bool) -> int:
    """Report a signal that came before a run existed; the exit code 128 + signal."""
    import json

    import click

    message = f"interrupted by {e} before the run started: nothing was written"
    if as_json:
        click.echo(json.dumps({"run_dir": None, "status": "aborted", "failure_reason": message}))
    click.echo(f"Error: {message}", err=True)
    return 128 + e.signum
