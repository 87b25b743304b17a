"""A request to end a run early, set by whoever wants it (the CLI's signal handlers) and asked
by the loop. Its own module, so that the CLI can hold one without importing the loop's kernels."""

import signal


class StopRequest:
    """Calling it says whether a stop was requested; `reason` says by whom."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def set(self, reason: str) -> None:
        if self.reason is None:
            self.reason = reason

    def __call__(self) -> bool:
        return self.reason is not None

    @property
    def exit_code(self) -> int:
        """What a command stopped this way exits with: an interrupt's (128 + SIGINT)."""
        return 128 + signal.SIGINT

    def setting_up(self, run_dir) -> None:
        """A run directory (a Path) now exists and its run is being set up, until `None`: one
        who ends the command before the run starts removes it first (it holds no sample)."""
