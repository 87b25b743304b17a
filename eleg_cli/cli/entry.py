"""The `eleg` executable: SIGINT and SIGTERM are handled before the commands are imported
(0.2–0.4 s of NumPy, SciPy, numba and click), so that a Ctrl-C at start-up ends the process
with 130 (143) and one line, as it does later, not with a KeyboardInterrupt traceback."""

import sys

from eleg_cli.cli.signals import before_start


def main() -> None:
    with before_start("--json" in sys.argv):
        from eleg_cli.cli.main import cli
    cli()
