"""MCAP logs that Foxglove opens: signal groups as fixed-layout ROS 2 messages, events as JSON.

Each signal group is one topic `/eleg/<group>` whose `.msg` schema is a flat list of float64
fields named like the Parquet columns but lowercased, as ROS 2 requires (`tau_net_knee_Nm` →
`tau_net_knee_nm`), t_s first, CDR-encoded (little endian). All-float64
layouts need no padding, so a message is the 4-byte CDR header followed by the row's bytes:
we encode whole columns with NumPy instead of one field at a time.
"""

import json
from datetime import datetime
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from eleg_cli import __version__

CDR_LE_HEADER = b"\x00\x01\x00\x00"
SCHEMA_PACKAGE = "eleg_msgs"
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
    names = [c.lower() for c in columns]
    if len(set(names)) != len(names):
        raise ValueError(f"columns collide when lowercased for ROS 2: {columns}")
    return names


def ros2_schema(fields: list[str]) -> bytes:
    return "\n".join(f"float64 {f}" for f in ros2_field_names(fields)).encode()


def cdr_messages(values: np.ndarray) -> list[bytes]:
    """CDR payloads of an all-float64 message per row of `values` (ticks, fields)."""
    rows = np.ascontiguousarray(values, dtype="<f8")
    width = 4 + 8 * rows.shape[1]
    buf = np.empty((rows.shape[0], width), dtype=np.uint8)
    buf[:, :4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    buf[:, 4:] = rows.view(np.uint8).reshape(rows.shape[0], -1)
    blob = buf.tobytes()
    return [blob[i : i + width] for i in range(0, len(blob), width)]


def write_mcap(
    path: Path,
    start: datetime,
    columns: list[str],
    data: np.ndarray,
    groups: list[tuple[str, list[str]]],
    events: list[dict],
    metadata: dict[str, dict[str, str]],
    attachments: dict[str, str],
) -> None:
    """Write the run log. Log times are the run's start (UTC) plus the sample time t_s."""
    start_ns = int(start.timestamp() * 1e9)
    index = {c: i for i, c in enumerate(columns)}
    t_ns = start_ns + np.round(data[:, index["t_s"]] * 1e9).astype(np.int64)
    tmp = path.with_name(path.name + ".partial")
    with tmp.open("wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD, chunk_size=4 * 1024 * 1024)
        writer.start(profile="ros2", library=f"eleg {__version__}")
        channels = []
        for group, fields in groups:
            fields = ["t_s", *fields]
            sid = writer.register_schema(
                name=ros2_type_name(group), encoding="ros2msg", data=ros2_schema(fields)
            )
            cid = writer.register_channel(
                topic=f"/eleg/{group}", message_encoding="cdr", schema_id=sid
            )
            channels.append((cid, cdr_messages(data[:, [index[c] for c in fields]])))
        ev_sid = writer.register_schema(
            name="eleg.Event", encoding="jsonschema", data=json.dumps(EVENT_SCHEMA).encode()
        )
        ev_cid = writer.register_channel(
            topic="/eleg/events", message_encoding="json", schema_id=ev_sid
        )
        pending = sorted(events, key=lambda e: e["t_s"])
        ev_i = 0
        times = t_ns.tolist()
        for k, t in enumerate(times):
            while ev_i < len(pending) and start_ns + round(pending[ev_i]["t_s"] * 1e9) <= t:
                _write_event(writer, ev_cid, start_ns, pending[ev_i])
                ev_i += 1
            for cid, messages in channels:
                writer.add_message(channel_id=cid, log_time=t, publish_time=t, data=messages[k])
        for ev in pending[ev_i:]:
            _write_event(writer, ev_cid, start_ns, ev)
        for name, record in metadata.items():
            writer.add_metadata(name=name, data=record)
        for name, text in attachments.items():
            writer.add_attachment(
                create_time=start_ns,
                log_time=start_ns,
                name=name,
                media_type="application/toml",
                data=text.encode(),
            )
        writer.finish()
    tmp.replace(path)


def _write_event(writer: Writer, channel_id: int, start_ns: int, event: dict) -> None:
    t = start_ns + round(event["t_s"] * 1e9)
    writer.add_message(
        channel_id=channel_id, log_time=t, publish_time=t, data=json.dumps(event).encode()
    )
