"""The reference of every config key, generated from the schema so that it cannot drift: each
key's dotted name, type, unit, shipped value and allowed range come from the pydantic models;
what it means is the comment beside it in the shipped file that sets it (`configs/base.toml`,
a configuration, a hardware config). The docs site renders it (docs/hooks.py); a test checks
that no key lacks a meaning."""

import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel

from eleg_cli import names


@dataclass(frozen=True)
class Key:
    key: str  # dotted; `esb.<motor>.` and `nodes[].` for entries of a table or a list
    type: str
    unit: str
    shipped: str  # the value a shipped config gives it ("" if none does)
    allowed: str
    meaning: str


def comments_of(toml_text: str) -> dict[str, str]:
    """Dotted key → the comment on its line (or on the comment lines just above it) of a TOML
    file; array-of-tables entries are keyed `name[].key`."""
    out: dict[str, str] = {}
    table, above = "", []
    for raw in toml_text.splitlines():
        line = raw.strip()
        if m := re.match(r"^\[\[([\w.]+)\]\]", line):
            table, above = m.group(1) + "[]", []
        elif m := re.match(r"^\[([\w.]+)\]", line):
            table, above = m.group(1), []
        elif line.startswith("#"):
            above.append(line.lstrip("# ").strip())
        elif m := re.match(r"^([\w]+)\s*=\s*(.*)$", line):
            key = f"{table}.{m.group(1)}" if table else m.group(1)
            comment = m.group(2).split(" # ", 1)[1] if " # " in m.group(2) else ""
            out.setdefault(key, " ".join([*above, comment.strip()]).strip())
            above = []
        else:
            above = []
    return out


def field_comments(model: type[BaseModel]) -> dict[str, str]:
    """Field name → the comment beside it (or on the comment lines just above it) in the
    model's source: the schema's own words for a key no shipped file comments on."""
    import inspect

    out, above = {}, []
    for raw in inspect.getsource(model).splitlines()[1:]:
        line = raw.strip()
        if line.startswith("#"):
            above.append(line.lstrip("# ").strip())
        elif m := re.match(r"^(\w+):[^#]*(?:#\s*(.*))?$", line):
            out[m.group(1)] = " ".join([*above, (m.group(2) or "").strip()]).strip()
            above = []
        else:
            above = []
    return out


def _unit(key: str) -> str:
    try:
        return names.unit_of(key.rsplit(".", 1)[-1])
    except ValueError:
        return ""


def _allowed(field) -> str:
    parts = []
    for m in field.metadata:
        for attr, sign in (("ge", "≥"), ("gt", ">"), ("le", "≤"), ("lt", "<")):
            if isinstance(m, getattr(annotated_types, attr.capitalize())):
                parts.append(f"{sign} {getattr(m, attr):g}")
        if isinstance(m, annotated_types.MaxLen):
            parts.append(f"at most {m.max_length} characters")
    args = typing.get_args(field.annotation)
    if typing.get_origin(field.annotation) is Literal:
        parts.append(" or ".join(f"`{a}`" for a in args))
    return ", ".join(parts)


def _type_name(annotation) -> str:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Literal:
        return "string"
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args if a is not type(None))
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin is tuple:
        return f"[{', '.join(_type_name(a) for a in args)}]"
    if origin in (list, dict):
        return "table" if origin is dict else "list"
    return {float: "number", int: "integer", str: "string", bool: "boolean"}.get(
        annotation, getattr(annotation, "__name__", str(annotation))
    )


def _model_of(annotation) -> tuple[type[BaseModel] | None, str]:
    """The model a field holds (directly, optionally, or as the values of a table or list) and
    the suffix its keys get (`.<motor>` or `[]`)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, ""
    if origin in (typing.Union, types.UnionType):
        for a in args:
            model, suffix = _model_of(a)
            if model is not None:
                return model, suffix
    if origin is dict and _model_of(args[1])[0] is not None:
        keys = typing.get_args(args[0])
        return _model_of(args[1])[0], ".<" + "|".join(keys) + ">" if keys else ".<name>"
    if origin is list and _model_of(args[0])[0] is not None:
        return _model_of(args[0])[0], "[]"
    return None, ""


def _shipped(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return f'"{value}"' if len(value) <= 40 else f'"{value[:37]}..."'
    return str(value).replace("'", '"')


def keys_of(
    model: type[BaseModel], shipped: dict, comments: dict[str, str], prefix: str = ""
) -> list[Key]:
    """Every leaf key of `model`, with what `shipped` (a model_dump) sets and the `comments`
    (comments_of a shipped file) say of it."""
    out, own = [], field_comments(model)
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        sub, suffix = _model_of(field.annotation)
        value = shipped.get(name) if isinstance(shipped, dict) else None
        if sub is not None:
            if suffix == "[]":
                first = value[0] if isinstance(value, list) and value else {}
                out += keys_of(sub, first, comments, f"{key}[].")
            elif suffix:
                first = next(iter(value.values()), {}) if isinstance(value, dict) else {}
                out += keys_of(sub, first, comments, f"{key}{suffix}.")
            else:
                out += keys_of(sub, value or {}, comments, f"{key}.")
            continue
        lookup = re.sub(r"\.<[^>]+>", ".*", key)
        meaning = next(
            (c for k, c in comments.items() if re.fullmatch(re.escape(lookup).replace(
                r"\*", r"\w+"), k) and c),
            own.get(name, ""),
        )  # fmt: skip
        default = "" if field.is_required() else _shipped(field.default)
        out.append(
            Key(
                key,
                _type_name(field.annotation),
                _unit(key),
                _shipped(value) if value is not None else default,
                _allowed(field) + ("" if field.is_required() else f"; default {default or '—'}"),
                meaning,
            )
        )
    return out


def markdown_table(keys: list[Key]) -> str:
    """The keys as one Markdown table."""
    rows = ["| key | type | unit | shipped | allowed | what it is |", "|---|---|---|---|---|---|"]
    for k in keys:
        cells = [f"`{k.key}`", k.type, k.unit, f"`{k.shipped}`" if k.shipped else "", k.allowed,
                 k.meaning]  # fmt: skip
        rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(rows)


def config_keys(config_dir: Path) -> list[Key]:
    """The keys of a leg config: shipped values of mono (its ESBs included), meanings from
    base.toml and the configurations that extend it."""
    from eleg_cli.config.loader import load_config
    from eleg_cli.config.schema import Config

    comments: dict[str, str] = {}
    for name in ("base", "mono", "bi", "presets/knee-tendon"):
        path = config_dir / f"{name}.toml"
        if path.is_file():
            comments |= {k: v for k, v in comments_of(path.read_text()).items() if v}
    config, _ = load_config(str(config_dir / "mono.toml"))
    return keys_of(Config, config.model_dump(mode="json"), comments)


def hardware_keys(config_dir: Path) -> list[Key]:
    """The keys of a hardware config: shipped values and meanings of eleg-can.toml, and of
    eleg-serial.toml for the [serial] table."""
    from eleg_cli.config.hardware import Hardware
    from eleg_cli.config.loader import read_toml, validate

    comments: dict[str, str] = {}
    dumps = {}
    for name in ("eleg-serial", "eleg-can"):
        path = config_dir / "hardware" / f"{name}.toml"
        comments |= {k: v for k, v in comments_of(path.read_text()).items() if v}
        dumps[name] = validate(Hardware, read_toml(path), str(path)).model_dump(mode="json")
    shipped = dumps["eleg-can"] | {"serial": dumps["eleg-serial"]["serial"]}
    return keys_of(Hardware, shipped, comments)
