"""A progress bar for a command that runs: simulate's ticks, a sweep's points."""

import sys

from tqdm import tqdm


class Progress:
    """A bar on a terminal (none with --json, or off a terminal) from the moment the run
    directory exists, which is also when signals start asking for a stop at the next chunk
    instead of ending the command at once (`start` arms `stop`). A context manager: the bar
    goes when the command is done."""

    def __init__(self, stop, hidden: bool, unit: str, scale: bool = False, leave: bool = True):
        self.stop, self.hidden, self.unit = stop, hidden, unit
        self.scale, self.leave, self.bar = scale, leave, None

    def start(self, run, total: int) -> None:
        self.stop.arm()
        self.bar = tqdm(
            total=total,
            unit=self.unit,
            unit_scale=self.scale,
            desc=run.path.name,
            leave=self.leave,
            disable=self.hidden or not sys.stderr.isatty(),
            file=sys.stderr,
        )

    def update(self, done: int, **postfix) -> None:
        if postfix:
            self.bar.set_postfix(refresh=False, **postfix)
        self.bar.update(done - self.bar.n)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()
