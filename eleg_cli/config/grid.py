"""Sweep grids: `KEY=SPEC` axes and the points they span.

A SPEC is a TOML list (`[4000, 8600]`, `["rk4", "semi-implicit"]`), an inclusive range
`START:STOP:STEP` (`10:30:5` is 10, 15, 20, 25, 30), `linspace(A, B, N)`, `logspace(A, B, N)`
(10^A … 10^B, as NumPy's), or one TOML value. `--grid` axes span a full product; `--zip` axes,
all of one length, advance together as one axis of that product.
"""

import itertools
import math
import re
import tomllib
from dataclasses import dataclass
from typing import Any

import numpy as np

from eleg_cli.config.loader import one_line, parse_toml
from eleg_cli.errors import ConfigError

MAX_POINTS = 100_000  # each point is validated up front; a typo of 1e7 points would hang
MAX_AXIS = MAX_POINTS
_SPACE = re.compile(r"^(linspace|logspace)\((.*)\)$")
_RANGE = re.compile(r"^([^:\[\]]+):([^:\[\]]+):([^:\[\]]+)$")


@dataclass(frozen=True)
class Axis:
    key: str  # a dotted config key
    values: tuple[Any, ...]


def _number(text: str, what: str, source: str) -> float:
    try:
        value = float(text.strip())
    except ValueError:
        raise ConfigError(source, f"{what}: expected a number, got '{text.strip()}'") from None
    if not math.isfinite(value):
        raise ConfigError(source, f"{what}: expected a finite number, got '{text.strip()}'")
    return value


def _count(text: str, source: str) -> int:
    n = _number(text, "N", source)
    if n != int(n) or not 1 <= n <= MAX_AXIS:
        raise ConfigError(source, f"N: expected a whole number from 1 to {MAX_AXIS}, got {text}")
    return int(n)


def _values(spec: str, source: str) -> tuple[Any, ...]:
    if m := _SPACE.match(spec):
        kind, args = m.groups()
        parts = args.split(",")
        if len(parts) != 3:
            raise ConfigError(source, f"expected {kind}(A, B, N), got '{spec}'")
        a, b = (_number(p, name, source) for p, name in zip(parts[:2], "AB", strict=True))
        n = _count(parts[2], source)
        space = np.logspace if kind == "logspace" else np.linspace
        with np.errstate(over="ignore"):
            values = space(a, b, n)
        if not np.isfinite(values).all():
            raise ConfigError(source, f"'{spec}' reaches values beyond the float range")
        return tuple(float(v) for v in values)
    if m := _RANGE.match(spec):
        start, stop, step = (_number(p, w, source) for p, w in zip(m.groups(), "ABC", strict=True))
        if step == 0 or (stop - start) / step < 0:
            raise ConfigError(
                source, f"START:STOP:STEP: STEP must move START towards STOP in '{spec}'"
            )
        with np.errstate(over="ignore"):
            steps = np.float64(stop) / step - np.float64(start) / step  # inf: a subnormal step
        if not steps < MAX_AXIS:
            raise ConfigError(source, f"'{spec}' has more than {MAX_AXIS} values")
        n = math.floor(steps * (1 + 1e-12) + 1e-9) + 1
        exact = max(abs(start), abs(stop)) <= 2**53  # beyond, floats skip integers
        if exact and start == int(start) and step == int(step):
            return tuple(int(start) + i * int(step) for i in range(n))
        values = tuple(float(f"{start + i * step:.12g}") for i in range(n))  # not 0.300…04
        if not all(map(math.isfinite, values)):
            raise ConfigError(source, f"'{spec}' reaches values beyond the float range")
        if len(set(values)) < n:
            raise ConfigError(source, f"'{spec}': STEP is below the 12 digits a value keeps")
        return values
    try:
        value = parse_toml(f"v = {spec}", source)["v"]
    except tomllib.TOMLDecodeError:
        raise ConfigError(
            source,
            f"expected [a, b, ...], START:STOP:STEP, linspace(A, B, N), logspace(A, B, N) or "
            f"one value, got '{spec}'",
        ) from None
    values = value if isinstance(value, list) else [value]
    if not values:
        raise ConfigError(source, "an empty list: give at least one value")
    if any(isinstance(v, list | dict) for v in values):
        raise ConfigError(
            source, f"expected plain values (numbers, strings, booleans), got '{spec}'"
        )
    return tuple(values)


def parse_axis(text: str, option: str = "--grid") -> Axis:
    """`a.b.c=SPEC` → Axis('a.b.c', values)."""
    key, sep, spec = text.partition("=")
    key = key.strip()
    source = f"{option} {one_line(text)}"
    if not sep or not key or any(not p.strip() for p in key.split(".")):
        raise ConfigError(source, "expected dotted.key=SPEC")
    return Axis(key, _values(spec.strip(), source))


def plan_points(grid: list[Axis], zipped: list[Axis]) -> list[dict[str, Any]]:
    """Every point, {key: value}, the last --grid axis varying fastest; the zipped axes move
    together as one axis after the grid axes."""
    keys = [a.key for a in (*grid, *zipped)]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ConfigError(f"--grid/--zip {dup}", "this key is swept twice")
    if zipped and len({len(a.values) for a in zipped}) > 1:
        lengths = ", ".join(f"{a.key} {len(a.values)}" for a in zipped)
        raise ConfigError("--zip", f"zipped axes need the same number of values, got {lengths}")
    n = math.prod(len(a.values) for a in grid) * (len(zipped[0].values) if zipped else 1)
    if n > MAX_POINTS:
        raise ConfigError("--grid/--zip", f"{n} points, more than {MAX_POINTS}: split the sweep")
    dims = [[((a.key, v),) for v in a.values] for a in grid]
    if zipped:
        dims.append(list(zip(*[[(a.key, v) for v in a.values] for a in zipped], strict=True)))
    return [dict(itertools.chain.from_iterable(combo)) for combo in itertools.product(*dims)]
