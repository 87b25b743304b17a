"""The exceptions eleg raises; the CLI turns each into a one-line message and an exit code."""


class ElegError(Exception):
    """Base of every error eleg reports to its user."""

    exit_code = 1


class ConfigError(ElegError):
    """A config or profile file that cannot be used: names the file, the key and what was wrong."""

    exit_code = 2

    def __init__(self, source: str, message: str, key: str | None = None):
        self.source = source
        self.key = key
        self.message = message
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {message}")


class ModelError(ElegError):
    """The physics cannot be set up for this configuration (e.g. no static equilibrium)."""

    exit_code = 2


class RunFailed(ElegError):
    """A run that started and ended in a fault (joint limit, fall, pretension range, NaN)."""

    exit_code = 1


class StoppedBeforeStart(ElegError):
    """A stop asked for (by `reason`) before a hardware run's first tick: the drives are never
    enabled, and the run directory, which holds no sample, is removed."""

    def __init__(self, reason: str, exit_code: int):
        super().__init__(
            f"interrupted by {reason} before the drives were enabled: nothing was written"
        )
        self.exit_code = exit_code
