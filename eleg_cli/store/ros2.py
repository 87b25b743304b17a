"""ROS 2 standard messages for the MCAP log, so that rosbags, the ROS 2 toolchain and Foxglove's
panels read a run natively: `rcl_interfaces/msg/Log` (events on /rosout),
`sensor_msgs/msg/JointState`, `tf2_msgs/msg/TFMessage` and `std_msgs/msg/String`.

Messages are serialised by mcap_ros2's CDR encoder. Those sent every tick have a fixed layout
(fixed names and frame ids), so one template is encoded by the library with a distinct sentinel
in every numeric field; the sentinels' byte offsets then let NumPy write whole chunks of
messages at once, and a test checks every message against rosbags' own decoder.
"""

import struct
from dataclasses import dataclass

import numpy as np
from mcap_ros2._dynamic import serialize_dynamic  # the encoder behind mcap_ros2.writer.Writer

SEPARATOR = "\n" + "=" * 80 + "\n"
TIME = "int32 sec\nuint32 nanosec"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id"


def _definition(main: str, *deps: tuple[str, str]) -> str:
    """A `.msg` text with its dependencies, as ROS 2 bags store it (ros2msg encoding)."""
    return main + "".join(f"{SEPARATOR}MSG: {name}\n{text}" for name, text in deps)


LOG_TYPE = "rcl_interfaces/msg/Log"
LOG = _definition(
    "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n"
    "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\n"
    "string function\nuint32 line",
    ("builtin_interfaces/Time", TIME),
)
INFO, WARN, ERROR = 20, 30, 40

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
JOINT_STATE = _definition(
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort",
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
)

TF_TYPE = "tf2_msgs/msg/TFMessage"
TF = _definition(
    "geometry_msgs/TransformStamped[] transforms",
    (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform",
    ),
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
    (
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation",
    ),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z"),
    ("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1"),
)

STRING_TYPE = "std_msgs/msg/String"
STRING = "string data"


def encoder(type_name: str, definition: str):
    """The CDR encoder of a message type: dict → bytes."""
    return serialize_dynamic(type_name, definition)[type_name]


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def log_message(t_ns: int, level: int, name: str, text: str) -> bytes:
    """One rcl_interfaces/msg/Log (what Foxglove's Log panel and `ros2 bag` show)."""
    return _LOG(
        {
            "stamp": stamp(t_ns),
            "level": level,
            "name": name,
            "msg": text,
            "file": "",
            "function": "",
            "line": 0,
        }
    )


def string_message(text: str) -> bytes:
    return _STRING({"data": text})


_LOG = encoder(LOG_TYPE, LOG)
_STRING = encoder(STRING_TYPE, STRING)

# sentinels: distinct values no real field takes, found back in the encoded template
_SEC, _NANOSEC = 0x5EC0_0000, 0x7A50_0000


@dataclass
class BulkMessages:
    """Messages of one fixed layout, encoded a chunk at a time: `encode(times_ns, values)`
    with one float64 column of `values` per numeric field, in the order the template named
    them."""

    template: np.ndarray  # uint8, one encoded message
    stamp_offsets: list[tuple[int, int]]  # (sec, nanosec) byte offsets
    field_offsets: list[int]

    @classmethod
    def of(cls, type_name: str, definition: str, build, n_fields: int) -> "BulkMessages":
        """`build(sec, nanosec, values)` returns the message dict for a stamp and n_fields
        floats; it is called once with sentinels to find where each lands."""
        sentinels = [1.0e-300 * (1.0 + i / 1024.0) for i in range(n_fields)]
        data = encoder(type_name, definition)(build(_SEC, _NANOSEC, sentinels))
        field_offsets = [_find_once(data, struct.pack("<d", s)) for s in sentinels]
        secs = _find_all(data, struct.pack("<i", _SEC))
        nanos = _find_all(data, struct.pack("<I", _NANOSEC))
        return cls(
            np.frombuffer(data, np.uint8).copy(), list(zip(secs, nanos, strict=True)), field_offsets
        )

    def encode(self, times_ns: np.ndarray, values: np.ndarray) -> list[bytes]:
        """Messages for n stamps (int64 ns) and values (n, n_fields)."""
        n, width = len(times_ns), self.template.size
        buf = np.tile(self.template, (n, 1))
        sec = (times_ns // 1_000_000_000).astype("<i4").view(np.uint8).reshape(n, 4)
        nsec = (times_ns % 1_000_000_000).astype("<u4").view(np.uint8).reshape(n, 4)
        for s, ns in self.stamp_offsets:
            buf[:, s : s + 4] = sec
            buf[:, ns : ns + 4] = nsec
        v = np.ascontiguousarray(values, dtype="<f8")
        for i, off in enumerate(self.field_offsets):
            buf[:, off : off + 8] = v[:, i : i + 1].view(np.uint8)
        blob = buf.tobytes()
        return [blob[i : i + width] for i in range(0, len(blob), width)]


def _find_all(data: bytes, pattern: bytes) -> list[int]:
    out, at = [], data.find(pattern)
    while at >= 0:
        out.append(at)
        at = data.find(pattern, at + 1)
    return out


def _find_once(data: bytes, pattern: bytes) -> int:
    found = _find_all(data, pattern)
    if len(found) != 1:
        raise AssertionError(f"sentinel found {len(found)} times in the template")
    return found[0]


def joint_states(joints: tuple[str, ...]) -> BulkMessages:
    """sensor_msgs/JointState of these joints: position, velocity, effort per joint."""
    n = len(joints)

    def build(sec, nanosec, v):
        return {
            "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": ""},
            "name": list(joints),
            "position": v[:n],
            "velocity": v[n : 2 * n],
            "effort": v[2 * n :],
        }

    return BulkMessages.of(JOINT_STATE_TYPE, JOINT_STATE, build, 3 * n)


def transforms(frames: list[tuple[str, str]]) -> BulkMessages:
    """tf2_msgs/TFMessage of (parent, child) frames: translation xyz and rotation xyzw each."""

    def build(sec, nanosec, v):
        return {
            "transforms": [
                {
                    "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": parent},
                    "child_frame_id": child,
                    "transform": {
                        "translation": dict(zip("xyz", v[7 * i : 7 * i + 3], strict=True)),
                        "rotation": dict(zip("xyzw", v[7 * i + 3 : 7 * i + 7], strict=True)),
                    },
                }
                for i, (parent, child) in enumerate(frames)
            ]
        }

    return BulkMessages.of(TF_TYPE, TF, build, 7 * len(frames))
