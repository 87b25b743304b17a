"""Run directories: `runs/<UTC time>_<name>_<backend>/`, created once, finished once.

metadata.json says `running` from the moment the directory exists and `completed`, `failed` or
`aborted` at the end, so a half-written run never looks complete. Files are written under a
temporary name and renamed, so a file that exists is whole. A hidden reserve file holds the
space that the final metadata and summary need, so that a run that fills the disk can still
say so: it is given back when the run finishes.
"""

import contextlib
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from eleg_cli import __version__
from eleg_cli.errors import ElegError, RunFailed
from eleg_cli.store.layout import FORMAT_VERSION, METADATA, describe_os_error, write_atomic

STATUSES = ("running", "completed", "failed", "aborted")


class OutputError(ElegError):
    """The output directory cannot be used; nothing was written."""

    exit_code = 2


RESERVE = ".reserve"  # hidden: Parquet readers and `ls` skip it
RESERVE_BYTES = 256 * 1024  # the final metadata.json and summary.json are a few KiB


def git_revision() -> str:
    """The commit of the eleg source tree that is running, `+dirty` if it has local changes."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return rev + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def utc_now() -> datetime:
    return datetime.now(UTC)


@dataclass
class RunDir:
    path: Path
    metadata: dict[str, Any]

    @classmethod
    def create(
        cls, root: Path, name: str, backend: str, command: list[str], label: str | None = None
    ) -> "RunDir":
        """A new run directory with status `running`; never reuses an existing one. `label`:
        how tables and figures name the run (None: by its config)."""
        started = utc_now()
        stamp = f"{started:%Y%m%dT%H%M%S}.{started.microsecond // 1000:03d}Z"
        metadata = {  # all of it first: the version and git lookups take tens of ms, and the
            # directory must not stand without its metadata for that long (a signal may end the
            # command in between)
            "format_version": FORMAT_VERSION,
            "eleg_version": __version__,
            "git_revision": git_revision(),
            "backend": backend,
            "name": name,
            "label": label,
            "command": command,
            "status": "running",
            "started_utc": started.isoformat(),
            "ended_utc": None,
            "failure_reason": None,
        }
        try:
            root.mkdir(parents=True, exist_ok=True)  # a file there: FileExistsError
        except OSError as e:
            why = "a symbolic link that leads nowhere" if os.path.islink(root) else e.strerror
            raise OutputError(f"--out {root}: cannot hold run directories ({why})") from None
        for attempt in range(1000):
            suffix = f"-{attempt}" if attempt else ""
            path = root / f"{stamp}_{name}_{backend}{suffix}"
            try:
                path.mkdir()
                break
            except FileExistsError:
                continue
        else:
            raise FileExistsError(f"could not create a new run directory under {root}")
        run = cls(path, metadata)
        try:
            run.save_metadata()
            (path / RESERVE).write_bytes(bytes(RESERVE_BYTES))  # real blocks, not a sparse file
        except OSError as e:  # no room even to start: nothing to keep
            shutil.rmtree(path, ignore_errors=True)
            raise OutputError(f"--out {root}: cannot hold a run ({e.strerror})") from None
        return run

    @property
    def started(self) -> datetime:
        return datetime.fromisoformat(self.metadata["started_utc"])

    def save_metadata(self) -> None:
        write_atomic(self.path / METADATA, json.dumps(self.metadata, indent=2) + "\n")

    def write(self, name: str, data: bytes | str) -> Path:
        path = self.path / name
        write_atomic(path, data)
        return path

    def write_json(self, name: str, obj: Any) -> Path:
        return self.write(name, json.dumps(obj, indent=2, allow_nan=False) + "\n")

    def release_reserve(self) -> None:
        """Give back the reserved space, for the run's last files (idempotent)."""
        (self.path / RESERVE).unlink(missing_ok=True)

    def fail_writing(self, error: OSError, summary: bool = True) -> RunFailed:
        """End the run `failed` because writing it failed (a full disk): the reserve released,
        `summary.json` (with `summary`) saying so, the status written. Returns the error the
        command reports (exit 1)."""
        reason = f"writing the run failed: {describe_os_error(error)}"
        self.release_reserve()
        if summary:
            with contextlib.suppress(OSError):
                self.write_json("summary.json", {"status": "failed", "failure_reason": reason})
        with contextlib.suppress(OSError):
            self.finish("failed", reason)
        return RunFailed(f"{self.path}: {reason}")

    def finish(self, status: str, reason: str | None = None, **extra: Any) -> None:
        """Record how the run ended; the last write of a run."""
        if status not in STATUSES[1:]:
            raise ValueError(f"status must be one of {STATUSES[1:]}, got {status!r}")
        self.release_reserve()
        self.metadata.update(extra)
        self.metadata.update(status=status, failure_reason=reason, ended_utc=utc_now().isoformat())
        self.save_metadata()
