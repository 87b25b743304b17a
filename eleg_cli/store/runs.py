"""Reading finished run directories back: metadata, resolved config, profile and samples."""

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from eleg_cli.config.schema import EsbMotor
from eleg_cli.errors import ElegError


class RunError(ElegError):
    """A path that is not a usable run directory for this command."""

    exit_code = 2


@dataclass
class Run:
    path: Path
    metadata: dict[str, Any]
    config: dict[str, Any]
    profile_text: str | None

    @property
    def name(self) -> str:
        return self.metadata.get("name", self.path.name)

    @property
    def backend(self) -> str:
        return self.metadata.get("backend", "?")

    def samples(self) -> pd.DataFrame:
        return pd.read_parquet(self.path / "samples.parquet")

    def tendons(self) -> dict[str, tuple]:
        """ESB name → (topology row, stiffness N/m) from the resolved config."""
        esb = self.config.get("esb", {})
        return {
            name: (tuple(esb[name]["topology_m_per_rad"]), float(esb[name]["stiffness_N_per_m"]))
            for name in sorted(esb)
        }

    def motor_constants(self) -> dict[str, tuple[float, float, str]]:
        """Motor name → (R Ω, back-EMF per unit rate, rate column) from the resolved config."""
        pb, em = self.config["power_branch"], self.config["esb_motor"]
        out = {
            f"{j}_pb": (
                pb["resistance_ohm"],
                pb["torque_constant_Nm_per_A"] * pb["gear_ratio"],
                f"thetad_m_{j}_radps",
            )
            for j in ("ankle", "knee", "hip")
        }
        ratio = EsbMotor.model_validate(em).ratio_rad_per_m
        for e in self.config.get("esb", {}):
            out[f"{e}_esb"] = (
                em["resistance_ohm"],
                em["torque_constant_Nm_per_A"] * ratio,
                f"pd_{e}_mps",
            )
        return out


def open_run(path: Path, kind: str | None = "sim", require_completed: bool = True) -> Run:
    """A run directory of `kind`: 'sim' (simulate or run-hardware samples), 'optimize', or
    None for either."""
    path = Path(path)
    meta_path = path / "metadata.json"
    if not meta_path.is_file():
        raise RunError(f"{path}: not a run directory (no metadata.json)")
    try:
        metadata = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise RunError(f"{meta_path}: unreadable metadata ({e})") from None
    status = metadata.get("status")
    if require_completed and status != "completed":
        reason = metadata.get("failure_reason") or "no reason recorded"
        raise RunError(f"{path}: the run is {status} ({reason}); only completed runs are analysed")
    is_optimize = metadata.get("backend") == "optimize"
    if kind is not None and (kind == "optimize") != is_optimize:
        want = "an optimize run" if kind == "optimize" else "a simulate or run-hardware run"
        raise RunError(f"{path}: expected {want}, this one's backend is {metadata.get('backend')}")
    needed = ["config.toml"] + (["workspace.parquet"] if is_optimize else ["samples.parquet"])
    for name in needed:
        if not (path / name).is_file():
            raise RunError(f"{path}: {name} is missing")
    config = tomllib.loads((path / "config.toml").read_text())
    profile = path / "profile.toml"
    return Run(path, metadata, config, profile.read_text() if profile.is_file() else None)
