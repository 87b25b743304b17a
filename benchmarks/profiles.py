"""Long profiles for memory and soak checks: a profile's segments repeated back to back."""

import tomllib
from pathlib import Path

import tomli_w


def repeated_profile(source: Path, times: int, target: Path) -> Path:
    """Write `source`'s profile with its segments repeated `times` times (it must end where it
    starts, as the 140 s profile does) and return the new file."""
    data = tomllib.loads(source.read_text())
    data["name"] = f"{data['name']}x{times}"
    data["segments"] = data["segments"] * times
    target.write_text(tomli_w.dumps(data))
    return target
