"""The streaming recorder: chunks of samples rows go through bounded queues to two writer
threads, one appending them to `samples.parquet/` (one part per chunk, then the consumers), the
other to `log.mcap` (one chunk each, with the events in time order); a third serves them live
(`--live`, store/live.py). Chunks smaller than `part_rows` (a live or paced run hands the
recorder a chunk per frame a person sees) are gathered into parts of at least `part_rows`, so
the files are the same whatever the loop's chunks.

The loop never touches files and never waits on them unless a writer falls more than
`max_queued` chunks behind, so memory stays flat in the run's length and writing overlaps
running; the two files are written side by side (pyarrow compresses without the GIL). A
killed run loses at most the chunks still queued (≤ 2 s each); an error on a writer thread (a
full disk) is raised to the loop at its next `write`, and by `close`.
"""

import contextlib
import queue
import threading
from collections.abc import Callable
from datetime import datetime
from functools import partial
from pathlib import Path

import numpy as np

from eleg_cli.errors import ElegError
from eleg_cli.names import Group
from eleg_cli.store import layout
from eleg_cli.store.layout import SIGNALS_RATE_HZ
from eleg_cli.store.live import LiveAddress, LiveView
from eleg_cli.store.mcap_log import McapLog, Robot
from eleg_cli.store.tables import OutOfRange, samples_schema, write_part


class RecorderError(ElegError):
    """Writing the run's samples failed; the cause is the original error."""

    exit_code = 1


def describe_os_error(e: BaseException) -> str:
    """The cause of a failed write in a few words: "disk full" rather than a traceback."""
    return str(e) if isinstance(e, OutOfRange) else layout.describe_os_error(e)


class Recorder:
    """Open on a run directory; `write(rows)` per chunk, `add_events`, then `close()` once."""

    def __init__(
        self,
        run_path: Path,
        columns: list[str],
        groups: list[Group],
        started: datetime,
        file_metadata: dict[str, str],
        log_metadata: dict[str, dict[str, str]],
        attachments: dict[str, str],
        consumers: tuple[Callable[[np.ndarray], None], ...] = (),
        max_queued: int = 4,
        robot: Robot | None = None,
        signals_rate_hz: float = SIGNALS_RATE_HZ,
        live: LiveAddress | None = None,
        part_rows: int = 1,
        period_s: float | None = None,
    ):
        self.part_rows = part_rows
        self.held: list[np.ndarray] = []  # rows not yet a part (fewer than part_rows)
        self.start_ns = int(started.timestamp() * 1e9)
        # first: an address that cannot be served (LiveError) leaves nothing behind
        view = LiveView(live, self.start_ns, columns, groups, robot, period_s) if live else None
        self.samples_dir = run_path / layout.SAMPLES
        self.samples_dir.mkdir()
        self.schema = samples_schema(columns, file_metadata)
        self.log = McapLog(
            run_path / layout.LOG,
            started,
            columns,
            groups,
            log_metadata,
            attachments,
            robot,
            signals_rate_hz,
            period_s,
        )
        self.consumers = consumers
        self.parts = 0
        self.rows_written = 0
        self.error: BaseException | None = None
        self._closed = False
        self._samples = _Writer("eleg-samples", max_queued, self._write_samples, self)
        self._log = _Writer("eleg-log", max_queued, self._write_log, self)
        self._live = None
        if view is not None:  # its own thread: a viewer never waits on the files, or they on it
            self._live = _Writer("eleg-live", LIVE_QUEUED, partial(_serve_live, view), self)

    def write(self, rows: np.ndarray) -> None:
        """Queue one chunk of rows (the recorder keeps the array: do not reuse it)."""
        self._raise_error()
        if len(rows):
            if self._live is not None:
                self._live.offer("rows", rows)
            self.held.append(rows)
            if sum(len(r) for r in self.held) >= self.part_rows:
                self._release()

    def _release(self) -> None:
        """The rows held, to the files as one part."""
        if self.held:
            rows = self.held[0] if len(self.held) == 1 else np.concatenate(self.held)
            self.held = []
            self._samples.put("rows", rows)
            self._log.put("rows", rows)

    def add_events(self, events: list[dict]) -> None:
        """Events {t_s, kind, message} for the log, in order with the rows queued so far."""
        self._log.put("events", events)
        if self._live is not None:
            self._live.put("events", events)

    def set_phase(self, phase: str) -> None:
        """The rows queued from now on belong to `phase` (a consumer with `set_phase` is told,
        in order with the rows): a hardware run's start ramp, profile, controlled stop."""
        self._release()
        self._samples.put("phase", phase)

    def close(self) -> None:
        """Write everything queued, finish the log, and raise what went wrong on the way."""
        self._shut_down()
        self._raise_error()

    def _shut_down(self) -> None:
        """Let both writers finish what is queued (written, or dropped after an error) and end;
        the log is closed, or abandoned after an error. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.error is None:
            self._release()
        if self._live is not None:
            self._live.put("finish", None)
            self._live.close()
        self._samples.close()
        self._log.put("finish", None)
        self._log.close()

    def _raise_error(self) -> None:
        if self.error is not None:
            self._shut_down()  # nothing is written after the error is reported: counts hold
            raise RecorderError(
                f"writing the run failed: {describe_os_error(self.error)}"
            ) from self.error

    def _write_samples(self, kind: str, rows: np.ndarray) -> None:
        if kind == "phase":
            for consumer in self.consumers:
                if hasattr(consumer, "set_phase"):
                    consumer.set_phase(rows)
            return
        # rows_written counts what the samples hold
        write_part(self.samples_dir, self.parts, rows, self.schema, self.start_ns)
        self.parts += 1
        self.rows_written += len(rows)
        for consume in self.consumers:
            consume(rows)

    def _write_log(self, kind: str, item) -> None:
        if kind == "rows":
            self.log.write_chunk(item)
        elif kind == "events":
            self.log.add_events(item)
        elif self.error is None:  # finish
            self.log.close()
        else:
            self.log.abandon()


LIVE_QUEUED = 64  # chunks for the live view; beyond that it misses some rather than wait


def _serve_live(view: LiveView, kind: str, item) -> None:
    if kind == "rows":
        view.write(item)
    elif kind == "events":
        view.add_events(item)
    else:  # finish: whatever happened to the files
        view.close()


class _Writer:
    """One writer thread fed by a bounded queue; its first error becomes the recorder's. After
    an error of either writer it drains its queue without writing (but still finishes), so
    that the loop never blocks on a dead writer."""

    def __init__(self, name: str, max_queued: int, handle, recorder: Recorder) -> None:
        self.handle = handle
        self.recorder = recorder
        self._queue: queue.Queue = queue.Queue(maxsize=max_queued)
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def put(self, kind: str, item) -> None:
        self._queue.put((kind, item))

    def offer(self, kind: str, item) -> None:
        """`put` unless the queue is full, then nothing: for what may be missed."""
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait((kind, item))

    def close(self) -> None:
        """Handle everything queued, then end the thread."""
        self._queue.put(("close", None))
        self._thread.join()

    def _work(self) -> None:
        while True:
            kind, item = self._queue.get()
            if kind == "close":
                return
            if self.recorder.error is not None and kind != "finish":
                continue
            try:
                self.handle(kind, item)
            except BaseException as e:  # noqa: BLE001 - handed to the loop thread
                if self.recorder.error is None:
                    self.recorder.error = e
