"""The `eleg` executable: SIGINT and SIGTERM are handled before the commands are imported
(0.2–0.4 s of NumPy, SciPy, numba and click), so that a Ctrl-C at start-up ends the process
with 130 (143) and one line, as it does later, not with a KeyboardInterrupt traceback; and
running out of memory is one line too, not a MemoryError traceback."""

import atexit
import os
import sys
import threading
from typing import NoReturn

from eleg_cli.cli.signals import before_start

# one BLAS thread: eleg's matrices are 3 × 3 to 130 000 × 3, and under a memory limit
# OpenBLAS's per-thread buffers made NumPy's import spin instead of failing
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# the address space eleg's libraries reserve (numba's LLVM, Arrow's allocator, BLAS): below
# it a command dies wherever the limit hits first, in C (std::bad_alloc, OpenBLAS giving up)
# as often as in Python; measured: every command runs at 1.2 GiB, report fails at 1.0
MIN_ADDRESS_SPACE = 1280 << 20
OUT_OF_MEMORY = (
    "Error: out of memory ({}): eleg needs {} MiB of address space (ulimit -v) and about "
    "300 MiB of memory for a 140 s run"
)


def address_space_limit() -> int | None:
    """The soft RLIMIT_AS in bytes, None if unlimited."""
    import resource

    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    return None if soft == resource.RLIM_INFINITY else soft


COMPILING = ("simulate", "optimize", "sweep", "identify", "run-hardware", "emulate")  # numba's
SIMULATING = ("simulate", "identify", "emulate")  # integrate the plant in this process
# the commands that handle the signals themselves (`signal_stop`); the others (optimize,
# analyze, report) clean up after a KeyboardInterrupt
TAKE_SIGNALS = ("simulate", "sweep", "identify", "run-hardware", "emulate")
COLD_START = (
    "eleg: compiling the model for this machine, once (5 to 30 s); later runs load it "
    "from the cache in about a second"
)


def announce_compiling(argv: list[str]) -> None:
    """One line on stderr before a command that compiles on a cold kernel cache, so that a
    first run does not look like a hang; a command that simulates starts its compiler's
    helper process too, which then gets ready while the command starts."""
    from eleg_cli import kernel_cache

    helping = any(a in ("-h", "--help", "--version") for a in argv)
    if len(argv) > 1 and argv[1] in COMPILING and not helping and kernel_cache.is_cold():
        sys.stderr.write(COLD_START + "\n")
        sys.stderr.flush()
        if argv[1] in SIMULATING:  # its compile is in two halves (kernel_cache.compile_aside)
            kernel_cache.start_compiler()


def exit_without_teardown(code) -> NoReturn:
    """End the process as the interpreter would, less its teardown of the loaded modules
    (NumPy, SciPy, numba, Arrow: 170 ms after a simulate, measured), during which the signals
    are Python's defaults again and a SIGTERM kills the finished command. First what that exit
    does before the teardown: thread pools are told to end and the threads still running are
    waited for, the atexit hooks run (multiprocessing's children, logging) and the standard
    streams are flushed; then `os._exit`."""
    if not isinstance(code, int | None):  # a message to print: Python's own exit does that
        raise SystemExit(code)
    threading._shutdown()  # what the interpreter's exit calls first: it tells thread pools to
    # end (their idle workers would wait for work forever) and joins the non-daemon threads
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except OSError:  # a closed pipe: Python's own exit reports it
        raise SystemExit(code) from None
    os._exit(code or 0)


def main() -> None:
    limit = address_space_limit()
    if limit is not None and limit < MIN_ADDRESS_SPACE:
        shown = f"ulimit -v is {limit >> 20} MiB"
        sys.stderr.write(OUT_OF_MEMORY.format(shown, MIN_ADDRESS_SPACE >> 20) + "\n")
        sys.exit(2)
    announce_compiling(sys.argv)
    try:
        hand_over = len(sys.argv) > 1 and sys.argv[1] in TAKE_SIGNALS
        with before_start("--json" in sys.argv, hand_over):
            from eleg_cli.cli.main import cli
        cli()
    except SystemExit as e:  # how click ends every command
        exit_without_teardown(e.code)
    except MemoryError as e:
        sys.stderr.write(OUT_OF_MEMORY.format(e or "MemoryError", MIN_ADDRESS_SPACE >> 20) + "\n")
        sys.exit(1)
    except ImportError as e:  # a library that cannot be mapped into memory
        if "failed to map segment" not in str(e) and "cannot allocate memory" not in str(e):
            raise
        loading = f"loading {e.name or 'a library'}"
        sys.stderr.write(OUT_OF_MEMORY.format(loading, MIN_ADDRESS_SPACE >> 20) + "\n")
        sys.exit(1)
