"""Reading run directories back: metadata (format checked), resolved config, profile, samples.

A run that did not complete (status running, failed or aborted) is read like any other, and
says so: `Run.incomplete` is the sentence a command shows beside its results.
"""

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from eleg_cli import names
from eleg_cli.config.loader import parse_toml, validate
from eleg_cli.config.schema import Config
from eleg_cli.errors import ElegError
from eleg_cli.model.params import esb_slots
from eleg_cli.store import layout
from eleg_cli.store.rundir import STATUSES
from eleg_cli.store.tables import missing_columns, read_samples


class RunError(ElegError):
    """A path that is not a usable run directory for this command."""

    exit_code = 2


@dataclass
class Run:
    path: Path
    metadata: dict[str, Any]
    config: Config
    profile_text: str | None

    @property
    def name(self) -> str:
        return self.metadata.get("name", self.path.name)

    @property
    def backend(self) -> str:
        return self.metadata.get("backend", "?")

    @property
    def status(self) -> str:
        return self.metadata.get("status", "?")

    @property
    def plant_differs(self) -> dict[str, dict]:
        """{key: {"plant", "config"}} where the simulated leg differed from its controller's
        config (`--plant-set`); empty for most runs."""
        differs = self.metadata.get("plant_differs") or {}
        return differs if isinstance(differs, dict) else {}

    def describe_plant(self) -> str | None:
        """One line saying how the simulated leg differed from its config, or None."""
        if not self.plant_differs:
            return None
        parts = []
        for key, v in self.plant_differs.items():
            if isinstance(v, dict):
                parts.append(f"{key} = {v.get('plant')!r} (config {v.get('config')!r})")
        return "the plant differs from its controller's config: " + ", ".join(parts)

    @property
    def incomplete(self) -> str | None:
        """None for a completed run, else what happened to it."""
        if self.status == "completed":
            return None
        reason = self.metadata.get("failure_reason")
        if self.status == "running":
            reason = "it never finished: killed, or still running"
        return f"{self.path} is {self.status} ({reason or 'no reason recorded'})"

    def expected_columns(self) -> list[str]:
        """The columns a run of this config and backend records (truth only in simulations)."""
        cols = names.columns(esb_slots(self.config), with_truth=self.backend == "sim")
        if self.metadata.get("format_version") == 1:  # before the foot pitch was measured
            cols.remove(names.FOOT_PITCH)
        return cols

    def samples(self, columns: list[str] | None = None) -> pd.DataFrame:
        """The samples, refused (RunError naming them) when a column the run should have is
        missing, or when a completed run holds non-finite values: an analysis of either would
        be a wrong number, not an error. A run that failed may end non-finite (its cause)."""
        where = self.path / layout.SAMPLES
        expected = self.expected_columns()
        df = read_samples(where, expected=expected)
        missing = [c for c in expected if c not in df.columns]
        if missing:  # a format-1 file, or a directory without parts
            raise RunError(f"{where}: {missing_columns(missing)}")
        ticks = self.metadata.get("ticks")
        if self.status != "running" and isinstance(ticks, int) and len(df) != ticks:
            raise RunError(
                f"{where}: {len(df)} rows, but metadata.json records ticks = {ticks}: "
                "a part is missing or was added"
            )
        if self.status == "completed" and len(df):  # column by column: no float64 copy
            bad = [c for c in expected if not np.isfinite(df[c].to_numpy()).all()]
            if bad:
                first = min(int(np.argmin(np.isfinite(df[c].to_numpy()))) for c in bad)
                raise RunError(
                    f"{where}: non-finite values in {', '.join(bad[:5])} (first at t = "
                    f"{df[names.TIME].iloc[first]:.3f} s) in a run marked completed"
                )
        return df[columns] if columns else df


def open_run(path: Path, kind: str | None = "sim") -> Run:
    """A run directory of `kind`: 'sim' (simulate or run-hardware samples), 'optimize', or
    None for either. Any status is opened; see `Run.incomplete`."""
    path = Path(path)
    meta_path = path / layout.METADATA
    if not meta_path.is_file():
        raise RunError(f"{path}: not a run directory (no {layout.METADATA})")
    try:
        metadata = json.loads(layout.read_text(meta_path))
    except json.JSONDecodeError as e:
        raise RunError(f"{meta_path}: unreadable metadata ({e})") from None
    if not isinstance(metadata, dict):
        raise RunError(f"{meta_path}: expected a JSON object, found {type(metadata).__name__}")
    layout.check_format_version(metadata, meta_path)
    if metadata.get("status") not in STATUSES:
        raise RunError(
            f"{meta_path}: status: expected one of {', '.join(STATUSES)}, "
            f"found {metadata.get('status')!r}"
        )
    is_optimize = metadata.get("backend") == "optimize"
    if kind is not None and (kind == "optimize") != is_optimize:
        want = "an optimize run" if kind == "optimize" else "a simulate or run-hardware run"
        raise RunError(f"{path}: expected {want}, this one's backend is {metadata.get('backend')}")
    needed = [layout.CONFIG] + (["workspace.parquet"] if is_optimize else [layout.SAMPLES])
    for name in needed:
        if not (path / name).exists():
            raise RunError(f"{path}: {name} is missing")
    config_path = path / layout.CONFIG
    try:
        data = parse_toml(layout.read_text(config_path), str(config_path))
    except tomllib.TOMLDecodeError as e:
        raise RunError(f"{config_path}: malformed TOML ({e})") from None
    config = validate(Config, data, str(config_path))
    profile = path / layout.PROFILE
    profile_text = layout.read_text(profile) if profile.is_file() else None
    return Run(path, metadata, config, profile_text)
