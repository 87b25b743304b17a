"""What a 1 kHz loop in Python needs from the interpreter and the kernel: no garbage-collector
pauses, sleeps that end on time, and a CPU of its own, which its process's other threads stay
off.

A full collection of a process holding numpy, pyarrow and numba takes milliseconds, several
control periods. The loops allocate no reference cycles per tick, so collecting is switched off
for their duration (after one collection, with the survivors frozen out of later ones).
"""

import ctypes
import ctypes.util
import gc
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress

from eleg_cli.errors import ElegError

PR_SET_TIMERSLACK = 29


def tight_timer_slack() -> bool:
    """Let this thread's sleeps end within 1 ns of their time instead of Linux's default 50 µs
    of slack (prctl PR_SET_TIMERSLACK); False where the call is not available."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


@contextmanager
def without_gc_pauses() -> Iterator[None]:
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


class CpuError(ElegError):
    """A hardware config names a CPU this process may not run on."""

    exit_code = 2


def check_cpu(cpu: int | None, key: str) -> None:
    """CpuError naming the config `key` unless this process may run on `cpu` (None: any)."""
    available = os.sched_getaffinity(0)
    if cpu is not None and cpu not in available:
        raise CpuError(f"{key} = {cpu}, but this process may run on CPUs {sorted(available)}")


def pin_thread(cpu: int | None) -> None:
    """Run the calling thread (and the threads it starts) on `cpu` only (None: anywhere)."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})


def cpus_except(cpu: int | None) -> set[int] | None:
    """The CPUs this process may use but `cpu` (None if that leaves none, or cpu is None)."""
    if cpu is None:
        return None
    rest = os.sched_getaffinity(0) - {cpu}
    return rest or None


@contextmanager
def helpers_kept_off(cpu: int | None) -> Iterator[None]:
    """For its duration, every other thread of this process runs off `cpu` (the loop's; None:
    anywhere) and at idle priority (SCHED_IDLE), then as before where the kernel allows it
    (leaving SCHED_IDLE needs root or RLIMIT_NICE). They were started before the loop pinned
    itself, so they may run on its CPU: pyarrow's jemalloc purger holds one for 4-5 ms at a
    time, several deadlines."""
    me, rest = threading.get_native_id(), cpus_except(cpu)
    saved = {}
    for task in map(int, os.listdir("/proc/self/task")):
        if task == me:
            continue
        with suppress(OSError):  # a thread may end meanwhile
            saved[task] = (os.sched_getaffinity(task), os.sched_getscheduler(task),
                           os.sched_getparam(task))  # fmt: skip
            if rest:
                os.sched_setaffinity(task, rest)
            os.sched_setscheduler(task, os.SCHED_IDLE, os.sched_param(0))
    try:
        yield
    finally:
        for task, (cpus, policy, param) in saved.items():
            with suppress(OSError):
                os.sched_setaffinity(task, cpus)
                os.sched_setscheduler(task, policy, param)
