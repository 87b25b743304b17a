"""Property-based abuse of the hardware config: any value on any key of the shipped virtual-bus
config, then `eleg run-hardware --dry-run` against an emulated leg built from the same file.

Properties: no traceback, ever; the file is refused in one line naming it and the key, or the
leg is commissioned (nothing enabled: a dry run), or commissioning is refused in one line with
one of run-hardware's documented exit codes.
"""

import copy
import shutil
import threading
import tomllib
import uuid
from pathlib import Path

import pytest
import tomli_w
from click.testing import CliRunner
from conftest import config_and_profile
from hypothesis import given
from hypothesis import strategies as st
from test_properties import VALUES, abuse_settings, check_no_traceback

from eleg_cli.cli.main import cli
from eleg_cli.config.loader import load_hardware, shipped_config_dir
from eleg_cli.errors import ElegError
from eleg_cli.pipelines.emulate import build_emulator

SHIPPED = shipped_config_dir() / "hardware" / "eleg-virtual.toml"
DATA = tomllib.loads(SHIPPED.read_text())
EXIT_CODES = (0, 2, 3, 4, 5)  # run-hardware's: done, refused, safety, communication, drive


def leaf_paths(node, prefix=()) -> list[tuple]:
    """Every scalar's path in the TOML data: keys and list indexes."""
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in leaf_paths(v, (*prefix, k))]
    if isinstance(node, list) and node and isinstance(node[0], dict):
        return [p for i, v in enumerate(node) for p in leaf_paths(v, (*prefix, i))]
    return [prefix]


PATHS = leaf_paths(DATA)


def mutated_file(tmp_path: Path, path: tuple, value) -> Path:
    data = copy.deepcopy(DATA)
    tag = uuid.uuid4().hex[:8]
    for bus in data["buses"]:  # channels of their own: examples never hear each other
        bus["channel"] = f"{bus['channel']}-{tag}"
    node = data
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    directory = tmp_path / tag
    directory.mkdir()
    shutil.copy(SHIPPED.parent / "eleg-drive.eds", directory)
    (directory / "hw.toml").write_text(tomli_w.dumps(data))
    return directory / "hw.toml"


def commission(tmp_path: Path, path: tuple, value) -> None:
    try:
        file = mutated_file(tmp_path, path, value)
    except (TypeError, ValueError):  # a value TOML cannot hold (NaN keys and the like)
        return
    try:
        hw, _ = load_hardware(str(file))
    except ElegError as e:  # refused: the file and the key are named
        assert str(file) in str(e) and "\n" not in str(e), str(e)
        return
    config, profile = config_and_profile("mono")
    try:
        emulator = build_emulator(config, profile, hw, file, step_locked=True)
    except ElegError:  # the emulator refuses what the host will refuse too
        emulator = None
    done = threading.Event()
    thread = None
    if emulator is not None:
        thread = threading.Thread(target=emulator.run, args=(done.is_set,), daemon=True)
        thread.start()
    try:
        res = CliRunner().invoke(
            cli,
            ["run-hardware", "--config", "mono", "--hardware", str(file), "--dry-run",
             "--step-locked", "--duration", "0.05", "--out", str(file.parent / "runs")],
        )  # fmt: skip
    finally:
        done.set()
        if thread is not None:
            thread.join(timeout=5)
    check_no_traceback(res)
    assert res.exit_code in EXIT_CODES, res.output
    if res.exit_code != 0:
        lines = res.output.strip().splitlines()
        assert lines[-1].startswith("Error: ") and len(lines[-1]) > 10, res.output


@abuse_settings(12)  # a dry run commissions five drives: seconds per example
@given(path=st.sampled_from(PATHS), value=VALUES)
def test_any_value_in_the_hardware_config_is_commissioned_or_refused(tmp_path, path, value):
    commission(tmp_path, path, value)


@pytest.mark.slow
@abuse_settings(150)
@given(path=st.sampled_from(PATHS), value=VALUES)
def test_any_value_in_the_hardware_config_large(tmp_path, path, value):
    commission(tmp_path, path, value)
