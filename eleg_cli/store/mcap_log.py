"""The run's MCAP log, written while the run goes: signal groups as fixed-layout ROS 2 messages,
events as JSON, one zstd chunk per chunk of samples (≤ 2 s), flushed to the OS at once so a
killed run loses at most the chunk being filled.

Each signal group is one topic `/eleg/<group>` whose `.msg` schema is a flat list of fields
named like the Parquet columns but lowercased, as ROS 2 requires (`tau_net_knee_Nm` →
`tau_net_knee_nm`): `float64 t_s` first, then float32 signals (as in the Parquet), CDR-encoded
(little endian). That layout needs no padding, so a message is the 4-byte CDR header followed
by the row's bytes: whole columns are encoded with NumPy instead of one field at a time.
"""

import bisect
import contextlib
import errno
import json
import logging
import os
import re
import resource
import shutil
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import foxglove
import numpy as np
from foxglove import Channel, Schema
from foxglove.mcap import MCAPWriteOptions
from mcap.reader import NonSeekingReader
from mcap.stream_reader import CRCValidationError

from eleg_cli import names
from eleg_cli.errors import ElegError
from eleg_cli.names import Group

MAGIC = b"\x89MCAP0\r\n"  # opens and closes every MCAP file
FULL_MARGIN_BYTES = 1 << 20  # a write failed this close to a limit: that limit is the cause
CDR_LE_HEADER = b"\x00\x01\x00\x00"
SCHEMA_PACKAGE = "eleg_msgs"
EVENTS_TOPIC = "/eleg/events"
EVENT_SCHEMA = {
    "type": "object",
    "title": "eleg event",
    "properties": {
        "t_s": {"type": "number", "description": "time since the start of the run (s)"},
        "kind": {"type": "string", "description": "segment | fault | status"},
        "message": {"type": "string"},
    },
    "required": ["t_s", "kind", "message"],
}


def ros2_type_name(group: str) -> str:
    """`power_branch` → `eleg_msgs/msg/PowerBranch`."""
    return f"{SCHEMA_PACKAGE}/msg/" + "".join(part.capitalize() for part in group.split("_"))


def ros2_field_names(columns: list[str]) -> list[str]:
    """ROS 2 field names (lowercase) for Parquet column names; refuses names that collide."""
    lowered = [c.lower() for c in columns]
    if len(set(lowered)) != len(lowered):
        raise ValueError(f"columns collide when lowercased for ROS 2: {columns}")
    return lowered


def ros2_schema(fields: list[str]) -> bytes:
    """`float64 t_s`, then a float32 per signal (the precision the Parquet columns keep)."""
    time, *signals = ros2_field_names(fields)
    return "\n".join([f"float64 {time}"] + [f"float32 {f}" for f in signals]).encode()


def cdr_messages(values: np.ndarray) -> list[bytes]:
    """CDR payloads per row of `values` (ticks, fields): the time as float64 at offset 0, then
    float32 signals at 8, 12, …; every field is at its natural alignment, so no padding."""
    n, width = values.shape[0], 4 + 8 + 4 * (values.shape[1] - 1)
    buf = np.empty((n, width), dtype=np.uint8)
    buf[:, :4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    buf[:, 4:12] = np.ascontiguousarray(values[:, :1], dtype="<f8").view(np.uint8)
    buf[:, 12:] = np.ascontiguousarray(values[:, 1:], dtype="<f4").view(np.uint8)
    blob = buf.tobytes()
    return [blob[i : i + width] for i in range(0, len(blob), width)]


class _LastError(logging.Handler):
    """Keeps the SDK's last error line instead of printing it: the SDK logs one line per
    message it could not write, and says why (the OS error) only there."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.message: str | None = None

    def emit(self, record: logging.LogRecord) -> None:
        self.message = record.getMessage()


_sdk_errors = _LastError()
_sdk_log = logging.getLogger("foxglove")
_sdk_log.addHandler(_sdk_errors)
_sdk_log.propagate = False


def _write_error(path: Path, error: Exception) -> OSError:
    """The OSError behind a failed write of the SDK, which says only "I/O error": from its last
    log line when it gave the OS error, else from the state of the file and its disk, so that
    a full disk reads "disk full" like everywhere else."""
    found = re.search(r"os error (\d+)", _sdk_errors.message or "")
    code = int(found.group(1)) if found else None
    if code is None:
        limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
        size = path.stat().st_size if path.exists() else 0
        if limit != resource.RLIM_INFINITY and size + FULL_MARGIN_BYTES >= limit:
            code = errno.EFBIG
        elif shutil.disk_usage(path.parent).free < FULL_MARGIN_BYTES:
            code = errno.ENOSPC
    if code is None:
        return OSError(errno.EIO, f"{error}", str(path))
    return OSError(code, os.strerror(code), str(path))


class McapLog:
    """An open log: `write_chunk` per chunk of rows, `add_events` any time, `close` once.

    Written with the foxglove SDK's MCAP writer (Rust): 3.6× less time per message than the
    pure-Python writer, measured side by side (0.9 against 3.4 µs), which is what a whole
    `eleg simulate` waited for. Each log has a context of its own, so runs in one process
    (tests, sweeps) never write into each other's logs.
    """

    def __init__(
        self,
        path: Path,
        start: datetime,
        columns: list[str],
        groups: list[Group],
        metadata: dict[str, dict[str, str]],
        attachments: dict[str, str],
    ):
        self.path = path
        self.start_ns = int(start.timestamp() * 1e9)
        self.context = foxglove.Context()
        options = MCAPWriteOptions(profile="ros2", chunk_size=None)  # chunks end at flush()
        self.writer = foxglove.open_mcap(path, context=self.context, writer_options=options)
        index = {c: i for i, c in enumerate(columns)}
        self.channels = []
        for g in groups:
            fields = [names.TIME, *g.columns]
            schema = Schema(
                name=ros2_type_name(g.name), encoding="ros2msg", data=ros2_schema(fields)
            )
            channel = Channel(
                f"/eleg/{g.name}", schema=schema, message_encoding="cdr", context=self.context
            )
            self.channels.append((channel, [index[c] for c in fields]))
        event_schema = Schema(
            name="eleg.Event", encoding="jsonschema", data=json.dumps(EVENT_SCHEMA).encode()
        )
        self.events_channel = Channel(
            EVENTS_TOPIC, schema=event_schema, message_encoding="json", context=self.context
        )
        # the config goes in first, so that a log cut short still says what ran
        for name, record in metadata.items():
            self.writer.write_metadata(name, record)
        for name, text in attachments.items():
            self.writer.attach(
                log_time=self.start_ns,
                create_time=self.start_ns,
                name=name,
                media_type="application/toml",
                data=text.encode(),
            )
        self._flush()
        self.pending: list[tuple[int, dict]] = []  # (log time ns, event), sorted

    def _time_ns(self, t_s: float) -> int:
        return self.start_ns + round(t_s * 1e9)

    def _flush(self) -> None:
        _sdk_errors.message = None
        try:
            self.writer.flush()
        except RuntimeError as e:
            raise _write_error(self.path, e) from None

    def add_events(self, events: list[dict]) -> None:
        """Events {t_s, kind, message}; each is written in time order among the samples."""
        for ev in events:
            t = float(ev["t_s"])  # an event without a time is a bug: fail here, not at the end
            bisect.insort(self.pending, (self._time_ns(t), {**ev, "t_s": t}), key=lambda x: x[0])

    def _write_events_until(self, t_ns: int | None) -> None:
        while self.pending and (t_ns is None or self.pending[0][0] <= t_ns):
            t, ev = self.pending.pop(0)
            self.events_channel.log(json.dumps(ev).encode(), log_time=t)

    def write_chunk(self, rows: np.ndarray) -> None:
        """The messages of every group for these rows, closed as one chunk and flushed."""
        if len(rows) == 0:
            return
        times = (self.start_ns + np.round(rows[:, 0] * 1e9).astype(np.int64)).tolist()
        channels = [(ch.log, cdr_messages(rows[:, cols])) for ch, cols in self.channels]
        for k, t in enumerate(times):
            if self.pending and self.pending[0][0] <= t:
                self._write_events_until(t)
            for log, messages in channels:
                log(messages[k], log_time=t)
        self._flush()

    def close(self) -> None:
        """Write the remaining events and the summary section (indexes, statistics)."""
        self._write_events_until(None)
        self._flush()
        try:
            self.writer.close()
        except RuntimeError as e:
            raise _write_error(self.path, e) from None

    def abandon(self) -> None:
        """Close after a failed write: keep what is on disk, raise nothing."""
        with contextlib.suppress(RuntimeError):
            self.writer.close()


class LogCorrupted(ElegError):
    """A log whose chunk fails its CRC: its bytes changed after they were written."""

    exit_code = 2


def read_messages(path: Path, topics: list[str] | None = None) -> Iterator[tuple]:
    """(schema, channel, message) of every whole chunk of a log, also of one a crash cut short
    (no summary section, a torn last record): what was flushed is read, the torn end ignored.
    Every chunk's CRC is checked: a mismatch, or any unreadable record in a log that was
    finished (it ends with the closing magic), is LogCorrupted, never a silently shorter log."""
    path = Path(path)
    with path.open("rb") as f:
        f.seek(max(0, path.stat().st_size - len(MAGIC)))
        finished = f.read() == MAGIC
        f.seek(0)
        reader = NonSeekingReader(f, validate_crcs=True)
        try:
            yield from reader.iter_messages(topics=topics, log_time_order=False)
        except CRCValidationError as e:
            raise LogCorrupted(f"{path}: {e}: the log is corrupted") from None
        except Exception as e:  # the mcap reader and its decompressors raise many kinds
            if finished:
                raise LogCorrupted(
                    f"{path}: unreadable record ({e}): the log is corrupted"
                ) from None
