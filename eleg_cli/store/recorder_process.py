"""The streaming recorder in a child process, for loops that must keep a deadline.

A writer thread in the loop's own process holds the GIL for milliseconds at a time (the MCAP
writer is pure Python; 5 ms is CPython's switch interval), which costs a 1 kHz loop several
deadlines per chunk. Here the loop's process only copies each chunk into a ring of shared-memory
slots and sends a few bytes down a pipe; the child copies it out, frees the slot and hands it to
an ordinary `Recorder` (with its consumers, built in the child by a picklable factory).

If the loop's process dies, the child sees the pipe close and finishes the files with every
chunk it received. The child ignores SIGINT and SIGTERM: a Ctrl-C reaches the whole process
group, and the loop's controlled stop still has to be recorded. It can be kept off the loop's
CPU (`cpus`).
"""

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory

import numpy as np

from eleg_cli.store.recorder import Recorder, RecorderError, describe_os_error

RING_SLOTS = 4  # chunks in flight before `write` waits for the child (as the queue bound)
START_TIMEOUT_S = 60.0  # a spawned interpreter imports numpy, pyarrow and mcap first

ConsumerFactory = Callable[[], tuple[tuple[Callable[[np.ndarray], None], ...], Callable[[], dict]]]


def _no_consumers() -> tuple[tuple, Callable[[], dict]]:
    return (), dict


class RecorderProcess:
    """`Recorder`'s interface (write, add_events, close, rows_written) across a process
    boundary; `results` holds what the consumers' finisher returned, after `close`."""

    def __init__(
        self,
        slot_rows: int,
        n_columns: int,
        recorder_kwargs: dict,
        consumers: ConsumerFactory = _no_consumers,
        cpus: set[int] | None = None,
    ):
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self.slot_rows = slot_rows
        self.shm = SharedMemory(create=True, size=RING_SLOTS * slot_rows * n_columns * 8)
        self.ring = np.ndarray((RING_SLOTS, slot_rows, n_columns), np.float64, self.shm.buf)
        self.ring.fill(0.0)  # its pages faulted in now: a first copy into a slot costs 2 ms
        self.conn, child_end = ctx.Pipe()
        shape = self.ring.shape
        self.process = ctx.Process(
            target=_serve,
            args=(child_end, self.shm.name, shape, recorder_kwargs, consumers, cpus),
            name="eleg-recorder",
            daemon=True,
        )
        self.process.start()
        child_end.close()
        self.free = list(range(RING_SLOTS))
        self.rows_written = 0  # rows sent; the child's count once it has closed
        self.results: dict = {}
        self.error: str | None = None
        self._closed = False
        if not self.conn.poll(START_TIMEOUT_S):
            self._abandon()
            raise RecorderError("the recorder process did not start")
        self._take(self.conn.recv())
        if self.error is not None:
            self._closed = True
            self.process.join(timeout=10)
            self._abandon()
            self._raise_error()

    def write(self, rows: np.ndarray) -> None:
        """Copy `rows` into free slots (waiting only when every slot is still being read)."""
        self._drain()
        self._raise_error()
        for start in range(0, len(rows), self.slot_rows):
            piece = rows[start : start + self.slot_rows]
            while not self.free:
                self._take(self._recv())
                self._raise_error()
            slot = self.free.pop()
            self.ring[slot, : len(piece)] = piece
            self.conn.send(("rows", slot, len(piece)))
            self.rows_written += len(piece)

    def add_events(self, events: list[dict]) -> None:
        if events:
            self.conn.send(("events", events))

    def set_phase(self, phase: str) -> None:
        self.conn.send(("phase", phase))

    def close(self) -> None:
        """Write everything sent, finish the files, collect the results; RecorderError if
        writing failed on the way."""
        if self._closed:
            return
        self._closed = True
        try:
            self.conn.send(("close",))
            while True:
                msg = self._recv()
                self._take(msg)
                if msg[0] == "done":
                    break
        finally:
            self.process.join(timeout=10)
            self._abandon()
        self._raise_error()

    def _recv(self):
        try:
            return self.conn.recv()
        except EOFError:
            return ("done", self.rows_written, "the recorder process died", {})

    def _drain(self) -> None:
        while self.conn.poll():
            self._take(self._recv())

    def _take(self, msg) -> None:
        kind = msg[0]
        if kind == "free":
            self.free.append(msg[1])
        elif kind == "error":
            self.error = self.error or msg[1]
        elif kind == "done":
            _, self.rows_written, error, self.results = msg
            self.error = self.error or error

    def _raise_error(self) -> None:
        if self.error is not None:
            raise RecorderError(f"writing the run failed: {self.error}")

    def _abandon(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.conn.close()
        del self.ring  # the buffer is exported while an array views it
        self.shm.close()
        self.shm.unlink()


def yield_to_real_time() -> None:
    """Run this process only when its CPUs have nothing else to do (SCHED_IDLE): compressing
    a chunk takes a CPU for tens of milliseconds, and an emulator or a second loop sharing that
    CPU must answer within a period, so the writer waits for them, never they for it. Every
    thread already running (the policy is a thread's own; threads started later inherit it)."""
    for task in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else [0]:
        with contextlib.suppress(AttributeError, OSError):  # a thread may end meanwhile
            os.sched_setscheduler(int(task), os.SCHED_IDLE, os.sched_param(0))


def _serve(
    conn: Connection, shm_name: str, shape: tuple, recorder_kwargs: dict, factory, cpus
) -> None:
    """The child: receive chunks and events until "close" (or the pipe closes), on `cpus`
    (None: any)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    if cpus:
        os.sched_setaffinity(0, cpus)
    yield_to_real_time()
    shm = SharedMemory(shm_name)
    ring = np.ndarray(shape, np.float64, shm.buf)
    try:
        consumers, finish = factory()
        recorder = Recorder(**recorder_kwargs, consumers=consumers)
    except BaseException as e:  # noqa: BLE001 - reported to the loop's process
        conn.send(("error", describe_os_error(e)))
        return
    conn.send(("ready",))
    error, orphaned = None, False
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the loop's process is gone (killed): keep what arrived
            msg, orphaned = ("close",), True
        try:
            if msg[0] == "rows":
                _, slot, n = msg
                recorder.write(ring[slot, :n].copy())  # kept even if the loop's process is gone
                _tell(conn, ("free", slot))
            elif msg[0] == "events":
                recorder.add_events(msg[1])
            elif msg[0] == "phase":
                recorder.set_phase(msg[1])
            else:
                break
        except RecorderError as e:
            if error is None:
                error = str(e).removeprefix("writing the run failed: ")
                _tell(conn, ("error", error))
    try:
        recorder.close()
    except RecorderError as e:
        error = error or str(e).removeprefix("writing the run failed: ")
    results = finish() if error is None else {}
    del ring
    shm.close()
    if orphaned:  # nobody is left to free the ring
        with contextlib.suppress(OSError):
            shm.unlink()
    _tell(conn, ("done", recorder.rows_written, error, results))


def _tell(conn: Connection, msg: tuple) -> None:
    """Send to the loop's process; if it is gone, the next receive ends the serving loop and
    the files are finished all the same."""
    with contextlib.suppress(BrokenPipeError, OSError):
        conn.send(msg)
