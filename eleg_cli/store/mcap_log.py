"""The run's MCAP log, written while the run goes, every message ROS 2 (CDR): one zstd chunk
per chunk of samples (≤ 2 s), flushed to the OS at once so a killed run loses at most the chunk
being filled.

* `/eleg/<group>` (`eleg_msgs/msg/<Group>`): each signal group at SIGNALS_RATE_HZ (every n-th
  row, exactly as the Parquet keeps it; every tick if asked), a flat list of fields named like
  the Parquet columns with the unit spelled out in lowercase, as ROS 2 field
  names must be lowercase (`tau_net_knee_Nm` → `tau_net_knee_newton_metre`; the unit is also
  in the `.msg` comment): `float64 t_s` first, then float32 signals (as in the Parquet). That
  layout needs no padding, so a message is the 4-byte CDR header followed by the row's bytes:
  whole columns are encoded with NumPy instead of one field at a time.
* `/eleg/energy` (`eleg_msgs/msg/Energy`): the electrical energy consumed since the run's
  start (J; each motor's positive power summed over the ticks, as the summary counts it),
  in total and per branch, at ENERGY_RATE_HZ: what a plot of the run's cost follows.
* `/rosout` (`rcl_interfaces/msg/Log`): the run's events (profile segments, faults, the final
  status), which Foxglove's Log panel and `ros2 bag` show.
* `/joint_states` (`sensor_msgs/msg/JointState`: position, velocity, effort = net joint torque)
  and `/tf` (`tf2_msgs/msg/TFMessage`: world → foot → shank → thigh → trunk) at ROBOT_RATE_HZ,
  and the URDF once on `/robot_description` (`std_msgs/msg/String`, also attached as
  `robot.urdf`): Foxglove's 3D panel animates the leg from these.
"""

import bisect
import contextlib
import errno
import logging
import os
import re
import resource
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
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
from eleg_cli.store import ros2
from eleg_cli.store.layout import SIGNALS_RATE_HZ
from eleg_cli.store.resolution import FLOAT32, quanta, quantize

MAGIC = b"\x89MCAP0\r\n"  # opens and closes every MCAP file
FULL_MARGIN_BYTES = 1 << 20  # a write failed this close to a limit: that limit is the cause
CDR_LE_HEADER = b"\x00\x01\x00\x00"
SCHEMA_PACKAGE = "eleg_msgs"
EVENTS_TOPIC = "/rosout"
LEVELS = {"fault": ros2.ERROR, "failed": ros2.ERROR, "aborted": ros2.WARN}  # else INFO
ROBOT_RATE_HZ = 100.0  # /joint_states and /tf: enough to watch
WORLD = "world"
ENERGY = ("energy_consumed_J", "energy_consumed_pb_J", "energy_consumed_esb_J")
ENERGY_RATE_HZ = 2.0  # in the log: a cumulative sum is smooth, and a 140 s run's directory
# is at its 25 MB budget (at 100 Hz these messages were 0.4 MB; a live view has them at its rate)
# ROS 2 field names are lowercase: each unit suffix spelled out so that none reads as another
# (`_Nm` lowercased would be nanometres)
ROS2_UNITS = {
    "_rad": "_rad",
    "_radps": "_rad_per_s",
    "_Nm": "_newton_metre",
    "_N": "_newton",
    "_m": "_metre",
    "_mps": "_metre_per_s",
    "_A": "_ampere",
    "_V": "_volt",
    "_W": "_watt",
    "_J": "_joule",
    "_s": "_s",
}


@dataclass(frozen=True)
class Robot:
    """What /tf and /robot_description need: the URDF and the joint offsets it puts the
    frames at (m)."""

    urdf: str
    ankle_behind_foot_m: float  # the ankle behind the foot's CoM along the sole (r1)
    shank_m: float  # ankle to knee (l2)
    thigh_m: float  # knee to hip (l3)


def ros2_type_name(group: str) -> str:
    """`power_branch` → `eleg_msgs/msg/PowerBranch`."""
    return f"{SCHEMA_PACKAGE}/msg/" + "".join(part.capitalize() for part in group.split("_"))


def ros2_field_name(column: str) -> str:
    """`tau_net_knee_Nm` → `tau_net_knee_newton_metre`: lowercase, the unit spelled out."""
    stem, _, unit = column.rpartition("_")
    return (stem + ROS2_UNITS["_" + unit]).lower()


def ros2_field_names(columns: list[str]) -> list[str]:
    """ROS 2 field names for Parquet column names; refuses names that collide."""
    fields = [ros2_field_name(c) for c in columns]
    if len(set(fields)) != len(fields):
        raise ValueError(f"columns collide as ROS 2 field names: {columns}")
    return fields


def ros2_schema(columns: list[str]) -> bytes:
    """`float64 t_s`, then a float32 per signal (the precision the Parquet columns keep), each
    with its unit as a comment."""
    time, *signals = ros2_field_names(columns)
    lines = [f"float64 {time}  # s"] + [
        f"float32 {f}  # {names.unit_of(c)}" for f, c in zip(signals, columns[1:], strict=True)
    ]
    return "\n".join(lines).encode()


def cdr_messages(values: np.ndarray, quantum: np.ndarray) -> list[bytes]:
    """CDR payloads per row of `values` (ticks, fields): the time as float64 at offset 0, then
    float32 signals at 8, 12, … rounded to their `quantum` as in the Parquet (resolution.py);
    every field is at its natural alignment, so no padding."""
    n, width = values.shape[0], 4 + 8 + 4 * (values.shape[1] - 1)
    buf = np.empty((n, width), dtype=np.uint8)
    buf[:, :4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    buf[:, 4:12] = np.ascontiguousarray(values[:, :1], dtype="<f8").view(np.uint8)
    # beyond float32 reads as inf: the run has diverged, and the samples writer fails it
    # (OutOfRange) on the same rows
    buf[:, 12:] = quantize(values[:, 1:], quantum).view(np.uint8)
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


def _raw_log(channel: Channel):
    """`channel.log` without its Python wrapper, called (CDR bytes, log time ns, None): the
    wrapper's type checks cost a third of writing a message (420 000 in a 140 s run)."""
    return channel.base.log


class Topics:
    """The run's topics in one foxglove context, whatever its sinks (the MCAP file, a live
    WebSocket server): `write(rows)` logs the messages due in a chunk of rows, each signal
    group at `signals_rate_hz` and /joint_states, /tf at `robot_rate_hz`, with the events
    (`add_events`) in time order among them. Both sinks hold the same names, schemas and
    encodings because they are built here once."""

    def __init__(
        self,
        context: foxglove.Context,
        start_ns: int,
        columns: list[str],
        groups: list[Group],
        robot: Robot | None,
        signals_rate_hz: float,
        robot_rate_hz: float,
        period_s: float | None = None,
        energy_rate_hz: float = ENERGY_RATE_HZ,
    ):
        self.context = context
        self.start_ns = start_ns
        self.signals_rate_hz = signals_rate_hz
        self.robot_rate_hz = robot_rate_hz
        index = {c: i for i, c in enumerate(columns)}
        self.signal_quanta = quanta(columns[1:])
        self.channels = []
        for g in groups:
            fields = [names.TIME, *g.columns]
            schema = Schema(
                name=ros2_type_name(g.name), encoding="ros2msg", data=ros2_schema(fields)
            )
            channel = Channel(
                f"/eleg/{g.name}", schema=schema, message_encoding="cdr", context=context
            )
            self.channels.append((channel, [index[c] for c in fields], quanta(g.columns)))
        self.events_channel = self._channel(EVENTS_TOPIC, ros2.LOG_TYPE, ros2.LOG)
        self.period_s = period_s  # of the ticks, to sum power into energy (None: no energy)
        self.energy_rate_hz = energy_rate_hz
        if period_s is not None:
            branch = {b: [i for c, i in index.items() if c.startswith(f"power_{b}_")]
                      for b in ("pb", "esb")}  # fmt: skip
            self.power_columns = branch["pb"], branch["esb"]
            self.consumed_J = np.zeros(2)  # PB, ESB: so far
            data = ros2_schema([names.TIME, *ENERGY])
            schema = Schema(name=ros2_type_name("energy"), encoding="ros2msg", data=data)
            self.energy_channel = Channel(
                "/eleg/energy", schema=schema, message_encoding="cdr", context=context
            )
        self.robot = robot
        if robot is not None:
            self._robot_channels(robot, index)
        self.pending: list[tuple[int, dict]] = []  # (log time ns, event), sorted
        self.last_t = -np.inf  # time of the last row written (s)

    def _channel(self, topic: str, type_name: str, definition: str) -> Channel:
        schema = Schema(name=type_name, encoding="ros2msg", data=definition.encode())
        return Channel(topic, schema=schema, message_encoding="cdr", context=self.context)

    def _robot_channels(self, robot: Robot, index: dict[str, int]) -> None:
        """/joint_states and /tf from the joint columns and the base pose (the plant's, or a
        foot at the origin pitched as the controller believes it on hardware), and the URDF's
        /robot_description."""
        self.joint_states = ros2.joint_states(names.JOINTS)
        self.joint_columns = [
            index[name(j)] for name in (names.q, names.qd, names.tau_net) for j in names.JOINTS
        ]
        links = ["foot", "shank", "thigh", "trunk"]
        self.tf = ros2.transforms([(WORLD, "foot"), *zip(links, links[1:], strict=False)])
        base = names.BASE[:3]
        self.base_columns = [index[c] for c in base] if all(c in index for c in base) else None
        self.pitch_column = index[names.FOOT_PITCH]
        self.q_columns = [index[names.q(j)] for j in names.JOINTS]
        self.joint_states_channel = self._channel(
            "/joint_states", ros2.JOINT_STATE_TYPE, ros2.JOINT_STATE
        )
        self.tf_channel = self._channel("/tf", ros2.TF_TYPE, ros2.TF)
        self.description_channel = self._channel(
            "/robot_description", ros2.STRING_TYPE, ros2.STRING
        )

    def describe_robot(self) -> None:
        """The URDF on /robot_description, stamped at the run's start."""
        message = ros2.string_message(self.robot.urdf)
        self.description_channel.log(message, log_time=self.start_ns)

    def _due(self, t: np.ndarray, rate_hz: float) -> np.ndarray:
        """Indexes of the rows `t` (s) that start a new period of `rate_hz` (every row above
        1 GHz, the log times' ns), counting on from the last row written."""
        if rate_hz > 1e9:
            return np.arange(len(t))
        periods = np.floor(np.r_[self.last_t, t] * rate_hz + 1e-6)
        return np.flatnonzero(periods[1:] > periods[:-1])

    def _robot_messages(self, rows: np.ndarray, due: np.ndarray, times: np.ndarray) -> list:
        """[(log, message), ...] of /joint_states and /tf for each row in `due`."""
        if due.size == 0:
            return []
        r = self.robot
        sub = rows[due]
        sub[:, 1:] = quantize(sub[:, 1:], self.signal_quanta)  # the values the samples keep
        if self.base_columns is not None:
            x, z, pitch = (sub[:, c] for c in self.base_columns)
        else:
            x, z, pitch = np.zeros(len(sub)), np.zeros(len(sub)), sub[:, self.pitch_column]
        angles = [pitch] + [sub[:, c] for c in self.q_columns]
        offsets = [(x, z), (-r.ankle_behind_foot_m, 0.0), (0.0, r.shank_m), (0.0, r.thigh_m)]
        values = np.zeros((len(sub), 28))
        for i, ((ox, oz), a) in enumerate(zip(offsets, angles, strict=True)):
            values[:, 7 * i] = ox
            values[:, 7 * i + 2] = oz
            values[:, 7 * i + 4] = -np.sin(a / 2)  # about −y: the model's counter-clockwise
            values[:, 7 * i + 6] = np.cos(a / 2)
        values = values.astype(np.float32).astype(np.float64)  # float32's digits, as the samples
        stamps = times[due]
        joints = self.joint_states.encode(stamps, sub[:, self.joint_columns])
        tfs = self.tf.encode(stamps, values)
        return [
            [(_raw_log(self.joint_states_channel), js), (_raw_log(self.tf_channel), tf)]
            for js, tf in zip(joints, tfs, strict=True)
        ]

    def _time_ns(self, t_s: float) -> int:
        return self.start_ns + round(t_s * 1e9)

    def _energy_messages(self, rows: np.ndarray, due: np.ndarray) -> list[bytes]:
        """/eleg/energy for each row in `due`: consumed energy up to and including that row."""
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's inf stays inf
            per_tick = [
                np.clip(rows[:, cols], 0.0, None).sum(axis=1) * self.period_s
                for cols in self.power_columns
            ]
            pb, esb = (c + np.cumsum(p) for c, p in zip(self.consumed_J, per_tick, strict=True))
        self.consumed_J = np.array([pb[-1], esb[-1]])
        values = np.column_stack([rows[:, 0], pb + esb, pb, esb])[due]
        return cdr_messages(values, np.full(len(ENERGY), FLOAT32))

    def add_events(self, events: list[dict]) -> None:
        """Events {t_s, kind, message}; each is written in time order among the samples."""
        for ev in events:
            t = float(ev["t_s"])  # an event without a time is a bug: fail here, not at the end
            bisect.insort(self.pending, (self._time_ns(t), {**ev, "t_s": t}), key=lambda x: x[0])

    def write_events_until(self, t_ns: int | None) -> None:
        """The events pending up to `t_ns` (all of them: None)."""
        while self.pending and (t_ns is None or self.pending[0][0] <= t_ns):
            t, ev = self.pending.pop(0)
            level = LEVELS.get(ev["kind"], LEVELS.get(ev["message"], ros2.INFO))
            message = ros2.log_message(t, level, f"eleg.{ev['kind']}", ev["message"])
            self.events_channel.log(message, log_time=t)

    def write(self, rows: np.ndarray) -> None:
        """The messages due in these rows, with the events up to each row's time."""
        if len(rows) == 0:
            return
        t = rows[:, 0]
        times_ns = self.start_ns + np.round(t * 1e9).astype(np.int64)
        due = self._due(t, self.signals_rate_hz)
        sub = rows[due]
        messages = [[] for _ in range(len(rows))]  # (log, message) per row, in writing order
        for channel, cols, quantum in self.channels:
            log = _raw_log(channel)
            for k, m in zip(due.tolist(), cdr_messages(sub[:, cols], quantum), strict=True):
                messages[k].append((log, m))
        if self.period_s is not None:
            log, energy_due = _raw_log(self.energy_channel), self._due(t, self.energy_rate_hz)
            energy = self._energy_messages(rows, energy_due)
            for k, m in zip(energy_due.tolist(), energy, strict=True):
                messages[k].append((log, m))
        if self.robot is not None:
            robot_due = self._due(t, self.robot_rate_hz)
            robot = self._robot_messages(rows, robot_due, times_ns)
            for k, ms in zip(robot_due.tolist(), robot, strict=True):
                messages[k].extend(ms)
        self.last_t = float(t[-1])
        for time_ns, row in zip(times_ns.tolist(), messages, strict=True):
            if row:
                if self.pending and self.pending[0][0] <= time_ns:
                    self.write_events_until(time_ns)
                for log, message in row:
                    log(message, time_ns, None)


class McapLog:
    """An open log: `write_chunk` per chunk of rows, `add_events` any time, `close` once.

    Written with the foxglove SDK's MCAP writer (Rust), which takes much less time per message
    than the pure-Python writer (README, "Speed"). Each log has a context of its own, so runs
    in one process (tests, sweeps) never write into each other's logs.
    """

    def __init__(
        self,
        path: Path,
        start: datetime,
        columns: list[str],
        groups: list[Group],
        metadata: dict[str, dict[str, str]],
        attachments: dict[str, str],
        robot: Robot | None = None,
        signals_rate_hz: float = SIGNALS_RATE_HZ,
        period_s: float | None = None,
    ):
        self.path = path
        self.start_ns = int(start.timestamp() * 1e9)
        self.context = foxglove.Context()
        # chunks end at flush(); zstd level 1 in the writer's thread: 20 % faster than the
        # default level on several threads, the same size (float32 noise does not compress)
        options = MCAPWriteOptions(
            profile="ros2", chunk_size=None, compression_level=1, compression_threads=0
        )
        self.writer = foxglove.open_mcap(path, context=self.context, writer_options=options)
        self.topics = Topics(
            self.context, self.start_ns, columns, groups, robot, signals_rate_hz, ROBOT_RATE_HZ,
            period_s,
        )  # fmt: skip
        # the config goes in first, so that a log cut short still says what ran
        for name, record in metadata.items():
            self.writer.write_metadata(name, record)
        for name, text in attachments.items():
            self._attach(name, "application/toml", text)
        if robot is not None:
            self._attach("robot.urdf", "application/xml", robot.urdf)
            self.topics.describe_robot()
        self._flush()

    def _attach(self, name: str, media_type: str, text: str) -> None:
        t = self.start_ns
        self.writer.attach(
            log_time=t, create_time=t, name=name, media_type=media_type, data=text.encode()
        )

    def _flush(self) -> None:
        _sdk_errors.message = None
        try:
            self.writer.flush()
        except RuntimeError as e:
            raise _write_error(self.path, e) from None

    def add_events(self, events: list[dict]) -> None:
        """Events {t_s, kind, message}; each is written in time order among the samples."""
        self.topics.add_events(events)

    def write_chunk(self, rows: np.ndarray) -> None:
        """The messages due in these rows (each group at the signals' rate, /joint_states and
        /tf at ROBOT_RATE_HZ), closed as one chunk and flushed."""
        if len(rows):
            self.topics.write(rows)
            self._flush()

    def close(self) -> None:
        """Write the remaining events and the summary section (indexes, statistics)."""
        self.topics.write_events_until(None)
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


def read_events(path: Path) -> list[dict]:
    """The run's events from /rosout: {log_time_ns, level, kind, message}, in log order."""
    from mcap_ros2.decoder import DecoderFactory

    factory, decode = DecoderFactory(), None
    events = []
    for schema, channel, message in read_messages(path, [EVENTS_TOPIC]):
        decode = decode or factory.decoder_for(channel.message_encoding, schema)
        msg = decode(message.data)
        events.append(
            {
                "log_time_ns": message.log_time,
                "level": msg.level,
                "kind": msg.name.removeprefix("eleg."),
                "message": msg.msg,
            }
        )
    return sorted(events, key=lambda e: e["log_time_ns"])
