"""SIGINT and SIGTERM for a command that writes a run: before the run starts they end the
process at once (nothing has been recorded, nothing to keep, and a run directory still being
set up is removed; an exception could be swallowed by the compiler it interrupts); once it has
started they ask the loop to stop, so the run ends `aborted` with every sample before the
signal written, and the command exits 128 + signal."""

import json
import os
import shutil
import signal
import sys
from contextlib import contextmanager

from eleg_cli.stop import StopRequest

HANDLED = (signal.SIGINT, signal.SIGTERM)


class SignalStop(StopRequest):
    """A StopRequest that the handled signals set once `arm()` is called."""

    def __init__(self, as_json: bool = False) -> None:
        super().__init__()
        self.signum: int | None = None
        self.armed = False
        self.as_json = as_json
        self.start_up = False  # the executable's, before a command takes the signals over
        self.unstarted_run = None  # a run directory being set up, removed if a signal ends it

    def arm(self) -> None:
        self.armed = True

    def setting_up(self, run_dir) -> None:
        self.unstarted_run = run_dir

    def handle(self, signum, frame) -> None:
        if not self.armed:
            message = (
                f"interrupted by {signal.Signals(signum).name} before the run started: "
                "nothing was written"
            )
            if self.unstarted_run is not None:  # nothing recorded yet: nothing to keep
                shutil.rmtree(self.unstarted_run, ignore_errors=True)
            if self.as_json:
                line = {"run_dir": None, "status": "aborted", "failure_reason": message}
                sys.stdout.write(json.dumps(line) + "\n")
                sys.stdout.flush()
            sys.stderr.write(f"Error: {message}\n")
            sys.stderr.flush()
            os._exit(128 + signum)
        if self.signum is None:
            self.signum = signum
            self.set(signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or signal.SIGINT)


@contextmanager
def before_start(as_json: bool = False, hand_over: bool = False):
    """The handled signals end the process at once, as before a run starts, for the duration
    of the block (the command's imports). After it the previous handlers come back, unless
    `hand_over`: then these stay until the command's `signal_stop` takes over, so that no
    signal meets Python's own handlers in between (click's parsing: "Aborted!", exit 1)."""
    early = SignalStop(as_json)  # never armed
    early.start_up = True
    previous = {s: signal.signal(s, early.handle) for s in HANDLED}
    try:
        yield
    except BaseException:
        hand_over = False
        raise
    finally:
        if not hand_over:
            for s, handler in previous.items():
                signal.signal(s, handler)


def _is_start_up(handler) -> bool:
    return getattr(getattr(handler, "__self__", None), "start_up", False)


@contextmanager
def signal_stop(as_json: bool = False):
    """Install the handlers for the duration of a command; restore the previous ones after.
    Where those are the executable's start-up handlers, the command's stay: a signal while it
    prints its result is recorded, not reported as one before the run started."""
    stop = SignalStop(as_json)
    previous = {s: signal.signal(s, stop.handle) for s in HANDLED}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            if not _is_start_up(handler):
                signal.signal(s, handler)
