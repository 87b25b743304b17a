"""The run directory's layout: file names, the format version, and the one atomic write.

Format 2 (this one): `samples.parquet` is a directory of Parquet parts, one per chunk of at most
2 s, written while the run goes (the Spark/Hive dataset layout: pyarrow, pandas, polars and
DuckDB read it as one table); ESB torque columns are `tau_esb_total_on_<joint>_Nm` and
`tau_<slot>_esb_on_<joint>_Nm`. Format 1 (eleg 0.1 before the backend seam) wrote one Parquet
file with the old column names; it is still read.
"""

import errno
import os
import secrets
from pathlib import Path
from typing import Any

from eleg_cli.errors import ElegError

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)

METADATA = "metadata.json"
CONFIG = "config.toml"
PROFILE = "profile.toml"
SAMPLES = "samples.parquet"
LOG = "log.mcap"
SUMMARY = "summary.json"
URDF = "robot.urdf"  # the simulated leg, for ROS tools, Foxglove and Pinocchio
PLANT = "plant.toml"  # the simulated leg's resolved config, where it differs (--plant-set)
PART_GLOB = "part-*.parquet"
# the log's /eleg/* topics: every 10th tick of 1 kHz unless --log-rate says otherwise, like
# /joint_states and /tf (a 140 s log of 6 MB instead of 33 MB); samples.parquet holds every tick
SIGNALS_RATE_HZ = 100.0


def describe_os_error(e: BaseException) -> str:
    """The cause of a failed write in a few words: "disk full" rather than a traceback."""
    if isinstance(e, OSError) and e.errno is not None:
        if e.errno == errno.ENOSPC:
            return f"disk full ({e.strerror}: {e.filename or ''})".replace(": )", ")")
        if e.errno == errno.EFBIG:
            return f"file too large ({e.strerror})"
        return f"{e.strerror} (errno {e.errno}) writing {e.filename or 'the run'}"
    return f"{type(e).__name__}: {e}"


class FormatError(ElegError):
    """A run directory written in a format this eleg cannot read."""

    exit_code = 2


def part_name(index: int) -> str:
    """The file name of samples part `index` (zero-padded so names sort in time order)."""
    return f"part-{index:06d}.parquet"


def temporary_name(path: Path) -> Path:
    """Where `path` is written before it is renamed into place: hidden (a leading dot, which
    Parquet dataset readers skip), marked `.partial`, and unique (a random infix)."""
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}.partial")


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write a file so that it either exists whole or not at all. The temporary file is
    created exclusively and a link is never followed: a symlink planted at its name (or at
    `path`) cannot redirect the write to another file."""
    payload = data.encode() if isinstance(data, str) else data
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
    tmp = temporary_name(path)
    fd = os.open(tmp, flags, 0o666)  # the umask applies, as for any file a user writes
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
        os.replace(tmp, path)  # replaces a symlink at `path` itself, not its target
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


MAX_TEXT_BYTES = 1 << 20  # metadata.json, config.toml, profile.toml: eleg writes a few KiB


def read_text(path: Path, limit: int = MAX_TEXT_BYTES) -> str:
    """A small text file of a run directory, read only if it is at most `limit` bytes (a 2 GB
    config.toml must be refused, not read). FormatError if it is larger or not UTF-8."""
    with path.open("rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise FormatError(f"{path}: larger than {limit >> 20} MiB: not a file eleg wrote")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None


def check_format_version(metadata: dict[str, Any], where: Path) -> int:
    """The run's format version, refused with a clear reason if this eleg cannot read it."""
    version = metadata.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise FormatError(f"{where}: format_version is {version!r}, expected an integer")
    if version not in READABLE_VERSIONS:
        newest = max(READABLE_VERSIONS)
        hint = " (written by a newer eleg: upgrade eleg)" if version > newest else ""
        raise FormatError(
            f"{where}: run format {version} is not supported; this eleg reads formats "
            f"{', '.join(map(str, READABLE_VERSIONS))}{hint}"
        )
    return version
