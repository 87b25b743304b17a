"""What a sweep is: its points (every config a grid of values gives, validated before any
runs) and the sweep run directory's definition (`sweep.toml`, the resolved base configs and
profiles), from which `--resume` rebuilds the same plan."""

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from eleg_cli.config.grid import Axis, parse_axis, plan_points
from eleg_cli.config.loader import (
    dump_toml,
    load_config_data,
    load_profile,
    plant_source,
    read_toml,
    resolve_profile_path,
    validate,
    validate_config,
    with_plant,
    with_values,
)
from eleg_cli.config.schema import Config, Profile
from eleg_cli.errors import ConfigError, ElegError
from eleg_cli.store import layout
from eleg_cli.store.layout import write_atomic
from eleg_cli.store.rundir import RunDir

SWEEP = "sweep.toml"
CONFIGS_DIR = "configs"
PROFILES_DIR = "profiles"
UNSWEPT = ("name", "simulation.profile")  # a name or profile per point is one sweep per value


class SweepError(ElegError):
    """A sweep that cannot start or go on (a scheduler out of reach, a bad --resume)."""

    exit_code = 2


@dataclass(frozen=True)
class Point:
    """One point: which base config and the swept values it sets (its Config is built when it
    is submitted, `SweepPlan.config`: 100 000 validated configs held at once take GiBs)."""

    index: int
    config_name: str
    values: dict[str, Any]


@dataclass
class SweepPlan:
    """Every point validated, the bases they vary and the schema of their results."""

    configs: list[str]  # config names, in the order given
    grid: list[Axis]
    zipped: list[Axis]
    duration_s: float | None
    bases: dict[str, dict]  # config name → merged config data
    profiles: dict[str, Profile]
    sources: dict[str, str] = field(default_factory=dict)  # config name → what errors name
    points: list[Point] = field(default_factory=list)
    plant_set: list[str] = field(default_factory=list)  # --plant-set: every point's plant

    @property
    def keys(self) -> list[str]:
        return [a.key for a in (*self.grid, *self.zipped)]

    @property
    def name(self) -> str:
        return "-".join(self.configs)[:80]

    def _data(self, point: Point) -> tuple[dict, str]:
        """The merged config data of `point` and the source its errors name."""
        shown = ", ".join(f"{k}={v}" for k, v in point.values.items())
        source = f"{self.sources.get(point.config_name, point.config_name)} (sweep point {shown})"
        return with_values(self.bases[point.config_name], point.values, source), source

    def config(self, point: Point) -> Config:
        """The validated config of `point` (the plan validated it once already)."""
        return validate_config(*self._data(point))

    def plant(self, point: Point) -> Config | None:
        """The simulated leg of `point` where it differs from its config (`--plant-set`, applied
        after the point's values), else None."""
        if not self.plant_set:
            return None
        data, source = self._data(point)
        return validate_config(
            with_plant(data, self.plant_set), plant_source(source, self.plant_set)
        )


def _points(plan: SweepPlan) -> list[Point]:
    grid_points = plan_points(plan.grid, plan.zipped)
    for key in plan.keys:
        if key in UNSWEPT:
            raise ConfigError(f"--grid {key}", "cannot be swept: run one sweep per value")
    points = []
    for name in plan.configs:
        for values in grid_points:
            point = Point(len(points), name, values)
            plan.config(point)  # every point is refused up front, not when it runs
            plan.plant(point)
            points.append(point)
    return points


def plan_sweep(
    config_names: list[str],
    grid: list[str],
    zipped: list[str],
    overrides: list[str] = (),
    esb_file: str | None = None,
    profile: str | None = None,
    duration_s: float | None = None,
    search: list[Path] = (),
    plant_set: list[str] = (),
) -> SweepPlan:
    """Every point of the sweep, validated before any runs (a bad key or value is a ConfigError
    naming the point)."""
    if not grid and not zipped:
        raise ConfigError("eleg sweep", "nothing to sweep: give --grid KEY=SPEC or --zip KEY=SPEC")
    bases, profiles, sources, configs = {}, {}, {}, []
    for name_or_path in config_names:
        data, path, source = load_config_data(name_or_path, overrides, esb_file, search)
        base = validate_config(data, source)
        if base.name in bases:
            raise ConfigError(name_or_path, f"config {base.name} is given twice")
        profile_path = resolve_profile_path(base, path, profile, search)
        bases[base.name], sources[base.name] = data, source
        profiles[base.name] = load_profile(profile_path)
        configs.append(base.name)
    plan = SweepPlan(
        configs,
        [parse_axis(t, "--grid") for t in grid],
        [parse_axis(t, "--zip") for t in zipped],
        duration_s,
        bases,
        profiles,
        sources,
        plant_set=list(plant_set),
    )
    plan.points = _points(plan)
    return plan


def write_definition(run: RunDir, plan: SweepPlan) -> None:
    import tomli_w

    (run.path / CONFIGS_DIR).mkdir()
    (run.path / PROFILES_DIR).mkdir()
    for name in plan.configs:
        run.write(f"{CONFIGS_DIR}/{name}.toml", dump_toml(validate_config(plan.bases[name], name)))
        run.write(f"{PROFILES_DIR}/{name}.toml", dump_toml(plan.profiles[name]))
    definition = {
        "configs": plan.configs,
        "grid": [{"key": a.key, "values": list(a.values)} for a in plan.grid],
        "zip": [{"key": a.key, "values": list(a.values)} for a in plan.zipped],
    }
    if plan.duration_s is not None:
        definition["duration_s"] = plan.duration_s
    if plan.plant_set:
        definition["plant_set"] = plan.plant_set
    run.write(SWEEP, tomli_w.dumps(definition))


def load_plan(sweep_dir: Path) -> SweepPlan:
    """The plan of an existing sweep run directory (for --resume and the report)."""
    try:
        definition = read_toml(sweep_dir / SWEEP)
        configs = list(definition["configs"])
        axes = {
            k: [Axis(a["key"], tuple(a["values"])) for a in definition.get(k, [])]
            for k in ("grid", "zip")
        }
    except ConfigError as e:
        raise SweepError(f"{sweep_dir}: not a sweep run directory ({e})") from None
    except (KeyError, TypeError) as e:
        raise SweepError(f"{sweep_dir / SWEEP}: malformed sweep definition ({e})") from None
    bases, profiles = {}, {}
    for name in configs:
        bases[name] = read_toml(sweep_dir / CONFIGS_DIR / f"{name}.toml")
        path = sweep_dir / PROFILES_DIR / f"{name}.toml"
        profiles[name] = validate(Profile, read_toml(path), str(path))
    sources = {n: str(sweep_dir / CONFIGS_DIR / f"{n}.toml") for n in configs}
    plan = SweepPlan(
        configs, axes["grid"], axes["zip"], definition.get("duration_s"), bases, profiles, sources,
        plant_set=list(definition.get("plant_set", [])),
    )  # fmt: skip
    plan.points = _points(plan)
    return plan


def write_best_config(plan: SweepPlan, index: int, path: Path) -> None:
    """The full config of point `index`, loadable with `eleg simulate --config PATH`."""
    try:
        write_atomic(path, dump_toml(plan.config(plan.points[index])))
    except OSError as e:
        raise SweepError(f"--best-config {path}: cannot be written ({e.strerror})") from None


def is_sweep(path: Path) -> bool:
    """Whether `path` is a sweep run directory (by its definition file)."""
    return (Path(path) / SWEEP).is_file()


def read_metadata(path: Path, allow_running: bool = False) -> dict:
    try:
        metadata = json.loads(layout.read_text(path / layout.METADATA))
    except (OSError, ValueError, layout.FormatError) as e:
        raise SweepError(f"{path}: not a sweep run directory ({e})") from None
    if not isinstance(metadata, dict) or metadata.get("backend") != "sweep":
        raise SweepError(f"{path}: not a sweep run directory (backend is not 'sweep')")
    if metadata.get("status") == "running" and not allow_running:
        raise SweepError(
            f"{path}: says it is still running: another eleg may be working on it (if none is, "
            "it crashed: set its metadata status to 'aborted' and resume)"
        )
    return metadata
