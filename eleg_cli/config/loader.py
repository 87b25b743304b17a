"""TOML → validated config: named files in configs/, `extends`, `--set` overrides, dumps."""

import os
import tomllib
from collections.abc import Iterable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, ValidationError

from eleg_cli.config.schema import Config, EsbTables, Profile
from eleg_cli.errors import ConfigError

CONFIG_PATH_ENV = "ELEG_CONFIG_PATH"
SOURCE_CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"  # a source checkout


def shipped_config_dir() -> Path:
    """The configs that come with eleg: package data in an installed wheel (`eleg_cli/configs`),
    or the repository's `configs/` when running from a checkout (an editable install)."""
    packaged = Path(str(resources.files("eleg_cli"))) / "configs"
    return packaged if packaged.is_dir() else SOURCE_CONFIG_DIR


def config_dirs(extra: Sequence[Path] = ()) -> list[Path]:
    """Where named configs are looked up, first match wins: `--config-dir` directories, then
    those of $ELEG_CONFIG_PATH (separated like PATH), ./configs, and the shipped configs."""
    env = [Path(p) for p in os.environ.get(CONFIG_PATH_ENV, "").split(os.pathsep) if p]
    dirs = [*map(Path, extra), *env, Path.cwd() / "configs", shipped_config_dir()]
    seen, out = set(), []
    for d in dirs:
        if d.is_dir() and d.resolve() not in seen:
            seen.add(d.resolve())
            out.append(d)
    return out


def find_config(name_or_path: str, search: Sequence[Path] = ()) -> Path:
    """A config given as a path, or as a name of a file in a configs directory (`mono`)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.parent != Path("."):
        if not path.is_file():
            raise ConfigError(str(path), "no such config file")
        return path
    dirs = config_dirs(search)
    for d in dirs:
        candidate = d / f"{name_or_path}.toml"
        if candidate.is_file():
            return candidate
    known = sorted({p.stem for d in dirs for p in d.glob("*.toml") if p.stem != "base"})
    raise ConfigError(
        name_or_path,
        f"no config of that name; known: {', '.join(known) or 'none'} (or give a path)",
    )


MAX_TOML_BYTES = 1 << 20  # the largest shipped config is a few KiB
MAX_NESTING = 16  # tables and arrays within each other; the schema's deepest key is 4 levels
MAX_EXTENDS_DEPTH = 16  # files extending files; the shipped chains are 2 deep


def nesting_depth(value: Any) -> int:
    """How deeply tables and arrays nest in a parsed TOML value (0 for a plain value); walked
    without recursion so that a hostile file cannot exhaust the stack here either."""
    deepest, stack = 0, [(value, 0)] if isinstance(value, dict | list) else []
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node
        for child in children:
            if isinstance(child, dict | list):
                deepest = max(deepest, depth + 1)
                stack.append((child, depth + 1))
    return deepest


def parse_toml(text: str, source: str) -> dict[str, Any]:
    """TOML text → dict, refusing nesting deeper than MAX_NESTING (Python's parser recurses,
    so a few thousand brackets would otherwise end in a RecursionError traceback)."""
    try:
        data = tomllib.loads(text)
    except RecursionError:
        data = None
    if data is None or nesting_depth(data) > MAX_NESTING:
        raise ConfigError(source, f"tables or arrays nest more than {MAX_NESTING} levels deep")
    return data


def read_toml(path: Path) -> dict[str, Any]:
    """Parse one TOML file, with the file and line in the error. Only a regular file of at
    most MAX_TOML_BYTES is read: a FIFO would hang, /dev/zero would fill the memory."""
    try:
        if path.exists() and not path.is_file():
            kind = "a directory" if path.is_dir() else "not a regular file"
            raise ConfigError(str(path), f"is {kind}: expected a TOML file")
        with path.open("rb") as f:
            data = f.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError(str(path), "no such file") from None
    except OSError as e:
        raise ConfigError(str(path), f"cannot be read ({e.strerror})") from None
    if len(data) > MAX_TOML_BYTES:
        raise ConfigError(str(path), f"is larger than {MAX_TOML_BYTES >> 20} MiB: not a config")
    try:
        return parse_toml(data.decode("utf-8"), str(path))
    except UnicodeDecodeError as e:
        raise ConfigError(str(path), f"is not UTF-8 text ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), f"malformed TOML: {e}") from None


def deep_merge(base: dict, top: dict) -> dict:
    """Tables merge key by key; any other value in `top` replaces the one in `base`."""
    out = dict(base)
    for k, v in top.items():
        out[k] = (
            deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        )
    return out


def read_with_extends(
    path: Path, _seen: tuple[Path, ...] = (), _merged: dict[Path, dict] | None = None
) -> dict[str, Any]:
    """A TOML file merged on top of the files its `extends` names (relative to it). Each file
    is read and merged once however often the chains name it (a fan-out of 30 files over 4
    levels names 810 000 paths), and chains end after MAX_EXTENDS_DEPTH files."""
    key = path.resolve()
    if key in _seen:
        raise ConfigError(str(path), "extends itself (a cycle)", key="extends")
    if len(_seen) >= MAX_EXTENDS_DEPTH:
        raise ConfigError(
            str(path), f"more than {MAX_EXTENDS_DEPTH} files extend each other", key="extends"
        )
    _merged = {} if _merged is None else _merged
    if key not in _merged:
        data = read_toml(path)
        parents = data.pop("extends", [])
        if isinstance(parents, str):
            parents = [parents]
        if not isinstance(parents, list) or not all(isinstance(p, str) for p in parents):
            raise ConfigError(
                str(path), "expected a file name or a list of file names", key="extends"
            )
        merged: dict[str, Any] = {}
        for parent in parents:
            below = read_with_extends(path.parent / parent, (*_seen, key), _merged)
            merged = deep_merge(merged, below)
        _merged[key] = deep_merge(merged, data)
    return deep_merge({}, _merged[key])


def one_line(text: str, width: int = 80) -> str:
    """`text` on one line (however it was typed) and at most `width` characters, for a message."""
    text = " ".join(text.split())
    return text if len(text) <= width else text[: width - 3] + "..."


def parse_override(text: str, option: str = "--set") -> tuple[list[str], Any]:
    """`a.b.c=value` → (['a','b','c'], value); the value is read as TOML, else as a string."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise ConfigError(option, f"expected dotted.key=value, got '{text}'")
    try:
        value = parse_toml(f"v = {raw.strip()}", f"{option} {key}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def set_key(data: dict, parts: list[str], value: Any, source: str = "--set") -> None:
    """Set one dotted key of `data`; intermediate tables are created so the schema can name
    bad keys, and copied, so that a table `data` shares with another (a sweep's base) is
    not changed."""
    node = data
    for p in parts[:-1]:
        nxt = node.get(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(source, f"'{p}' is a value, not a table", key=".".join(parts))
        node[p] = nxt = dict(nxt)  # copied on the way down: the tables it came from stay
        node = nxt
    node[parts[-1]] = value


def apply_overrides(data: dict, overrides: Iterable[str]) -> dict:
    """A copy of `data` with each `--set dotted.key=value` applied."""
    data = deep_merge({}, data)
    for text in overrides:
        parts, value = parse_override(text)
        set_key(data, parts, value)
    return data


def with_values(data: dict, values: dict[str, Any], source: str) -> dict:
    """A copy of `data` with each dotted key of `values` set (a sweep point)."""
    data = deep_merge({}, data)
    for key, value in values.items():
        set_key(data, key.split("."), value, source)
    return data


def validate(model: type[BaseModel], data: dict, source: str):
    """Build a schema object; the first problem becomes a ConfigError naming file and key."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or None
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "required key is missing"
        elif "input" in err and not isinstance(err["input"], dict):
            msg = f"{msg} (got {err['input']!r})"
        more = f" (+{e.error_count() - 1} more problems)" if e.error_count() > 1 else ""
        raise ConfigError(source, msg + more, key=key) from None


def load_config_data(
    name_or_path: str,
    overrides: Iterable[str] = (),
    esb_file: str | None = None,
    search: Sequence[Path] = (),
) -> tuple[dict, Path, str]:
    """The merged, not yet validated config data, its file, and the source its errors name."""
    path = find_config(name_or_path, search)
    data = read_with_extends(path)
    data.setdefault("name", path.stem)
    if esb_file is not None:
        esb_data = read_toml(Path(esb_file))
        if not isinstance(esb_data.get("esb"), dict) or not esb_data["esb"]:
            raise ConfigError(esb_file, "expected an [esb.<motor>] table", key="esb")
        validate(EsbTables, {"esb": esb_data["esb"]}, esb_file)  # its problems are its own
        data["esb"] = esb_data["esb"]
    overrides = list(overrides)
    data = apply_overrides(data, overrides)
    shown = ", ".join(map(one_line, overrides))
    source = str(path) + (f" (with --set {shown})" if overrides else "")
    return data, path, source


def validate_config(data: dict, source: str) -> Config:
    """The validated config of merged data (an empty [esb] is refused: it names no tendon)."""
    if "esb" in data and not data["esb"]:
        raise ConfigError(source, "an empty [esb] table: name a tendon, or leave [esb] out", "esb")
    return validate(Config, data, source)


def load_config(
    name_or_path: str,
    overrides: Iterable[str] = (),
    esb_file: str | None = None,
    search: Sequence[Path] = (),
) -> tuple[Config, Path]:
    """The validated config and its file; an `esb_file` (from `eleg optimize`) replaces [esb].
    `search`: extra directories for named configs (`--config-dir`)."""
    data, path, source = load_config_data(name_or_path, overrides, esb_file, search)
    return validate_config(data, source), path


def dotted_values(config: Config) -> dict[str, Any]:
    """Every value of `config` under its dotted key (`leg.trunk.mass_kg` → 20.0), as JSON."""

    def flat(data: dict, prefix: str) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in data.items():
            out |= flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v}
        return out

    return flat(config.model_dump(mode="json"), "")


PLANT_TABLES = ("leg", "contact", "power_branch", "esb_motor", "tendon", "esb")


def with_plant(data: dict, plant_overrides: Iterable[str]) -> dict:
    """A copy of config `data` with each `--plant-set KEY=VALUE` applied: the simulated leg,
    where it differs from what the controller believes. Only the physical tables can differ
    (PLANT_TABLES), and the plant has the config's tendons."""
    slots = set(data.get("esb", {}))
    data = deep_merge({}, data)
    for text in plant_overrides:
        parts, value = parse_override(text, "--plant-set")
        if parts[0] not in PLANT_TABLES:
            raise ConfigError(
                "--plant-set",
                f"the plant is the leg, its contact and actuators ({', '.join(PLANT_TABLES)}); "
                "this key is the controller's or the run's: use --set",
                key=".".join(parts),
            )
        set_key(data, parts, value, "--plant-set")
    if set(data.get("esb", {})) != slots:
        raise ConfigError(
            "--plant-set", "the plant has the config's tendons: it cannot add one", key="esb"
        )
    return data


def plant_source(source: str, plant_overrides: Sequence[str]) -> str:
    """What errors in a plant's config name: the config's source and the --plant-sets."""
    return f"{source} (with --plant-set {', '.join(map(one_line, plant_overrides))})"


def load_plant(
    name_or_path: str,
    overrides: Iterable[str],
    plant_overrides: Iterable[str],
    esb_file: str | None = None,
    search: Sequence[Path] = (),
) -> Config | None:
    """The simulated plant's config: the config with its `--set`s, then `with_plant` (None
    without any --plant-set)."""
    plant_overrides = list(plant_overrides)
    if not plant_overrides:
        return None
    data, path, _ = load_config_data(name_or_path, overrides, esb_file, search)
    plant = with_plant(data, plant_overrides)
    return validate_config(plant, plant_source(str(path), plant_overrides))


def resolve_profile_path(
    config: Config, config_path: Path, profile: str | None, search: Sequence[Path] = ()
) -> Path:
    """--profile (a path or a name in configs/profiles), else the config's simulation.profile."""
    if profile is not None:
        p = Path(profile)
        if p.is_file():
            return p
        for d in config_dirs(search):
            for candidate in (d / "profiles" / f"{profile}.toml", d / "profiles" / profile):
                if candidate.is_file():
                    return candidate
        raise ConfigError(profile, "no such profile file (or name in configs/profiles)")
    # beside the config first, then in the search path (a lab's config that extends a shipped
    # one inherits its `profiles/eleg140.toml`, which lives with the shipped configs)
    relative = config.simulation.profile
    candidates = [config_path.parent / relative] + [d / relative for d in config_dirs(search)]
    for p in candidates:
        if p.is_file():
            return p
    searched = ", ".join(map(str, config_dirs(search)))
    raise ConfigError(
        str(config_path),
        f"profile file {relative} is neither beside it nor in {searched}",
        "simulation.profile",
    )


def load_profile(path: Path) -> Profile:
    """The validated motion profile in `path`."""
    return validate(Profile, read_toml(path), str(path))


def dump_toml(model: BaseModel) -> str:
    """The object as TOML with every default applied (for the run directory's config.toml)."""
    return tomli_w.dumps(model.model_dump(mode="json", exclude_none=True))


def load_hardware(name_or_path: str, search: Sequence[Path] = ()):
    """The validated hardware config: a path, or a name in a configs directory's hardware/."""
    from eleg_cli.config.hardware import Hardware

    path = Path(name_or_path)
    if not path.is_file() and path.suffix != ".toml":
        for d in config_dirs(search):
            candidate = d / "hardware" / f"{name_or_path}.toml"
            if candidate.is_file():
                path = candidate
                break
    hw = validate(Hardware, read_toml(path), str(path))
    check_eds_files(hw, path)
    return hw, path


MAX_EDS_BYTES = 4 << 20  # the shipped EDS files are 10 KiB; vendors' are at most a few 100
EDS_OBJECTS = {  # what eleg reads or writes on each kind of node
    "drive": (0x1018, 0x1017, 0x1016, 0x1006, 0x1400, 0x1600, 0x1800, 0x1A00, 0x6040, 0x6041,
              0x6060, 0x6061, 0x6071),
    "imu": (0x1018, 0x1017, 0x1800, 0x1A00, 0x2100),
}  # fmt: skip


def check_eds_files(hw, path: Path) -> None:
    """Every node's EDS is a file canopen reads, with the objects eleg uses on it (refused
    here, naming the node's key, rather than deep in commissioning as a drive that does not
    answer)."""
    import logging

    import canopen  # only where a hardware config is loaded

    from eleg_cli.config.hardware import IMU, eds_path

    logging.getLogger("canopen").addHandler(logging.NullHandler())  # eleg says what went wrong
    logging.getLogger("canopen").propagate = False
    for i, node in enumerate(hw.nodes):
        eds = eds_path(path, node)
        key = f"nodes.{i}.eds"
        if not eds.is_file():
            raise ConfigError(str(path), f"{eds}: no such EDS file", key=key)
        if eds.stat().st_size > MAX_EDS_BYTES:
            raise ConfigError(str(path), f"{eds}: larger than {MAX_EDS_BYTES >> 20} MiB", key=key)
        try:
            od = canopen.import_od(str(eds))
        except Exception as e:  # canopen's parsers raise many kinds
            detail = " ".join(str(e).split())
            raise ConfigError(str(path), f"{eds}: not a readable EDS ({detail})", key=key) from None
        missing = [f"0x{o:04X}" for o in EDS_OBJECTS["imu" if node.role == IMU else "drive"]]
        missing = [o for o in missing if int(o, 16) not in od]
        if missing:
            raise ConfigError(
                str(path),
                f"{eds}: has no object {', '.join(missing)}: not the EDS of a "
                f"{'foot IMU' if node.role == IMU else 'CiA 402 drive'} eleg can run",
                key=key,
            )
