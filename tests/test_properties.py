"""Property-based abuse (hypothesis): random `--set` values on every key of a real config, and
random corruptions of a real run directory, driven through the CLI.

Properties: no traceback, ever; a refusal is exit 2 with one line that names the file and the
key (or the run directory and file; or, when the model as a whole cannot be set up — no static
equilibrium, an overflow — the config); a run that starts ends `completed` or `failed` with its
cause, and `--json` prints exactly one JSON object; an analysis that succeeds on a corrupted
run reports the energy of the intact run (never a silently wrong number).

Every command that writes is confined: run from a working directory of its own beside a file
that exists already, it writes nothing but its `--out` (analyze: the run's `analysis/`) and
changes no file that was there.

The default suite tries 150 + 150 cases; `pytest -m slow tests/test_properties.py` 1 000 + 1 000.
"""

import contextlib
import json
import os
import re
import shutil
import tomllib
from pathlib import Path

import pandas as pd
import pytest
import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from eleg_cli.cli.main import cli
from eleg_cli.config.loader import load_config

DEFAULT, LARGE = 150, 1000
# "Error: <file, or profile on config mono>: <dotted key>: <what was expected>"
KEY = re.compile(r"(?:[a-z_]+\.[A-Za-z0-9_.\[\]]+|poses|leg): \S")


def names_key(message: str, key: str) -> bool:
    """Whether a refusal names `key` by its dotted path: the key, a key below it (a table
    given for a value), or the table that holds it (a rule across its keys)."""
    parts = key.split(".")
    paths = [".".join(parts[:i]) for i in range(len(parts), max(len(parts) - 2, 0), -1)]
    return any(re.search(rf"(?<![\w.]){re.escape(p)}(?![\w])", message) for p in paths)


def leaf_keys(table: dict, prefix: str = "") -> list[str]:
    keys = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        keys += leaf_keys(v, key + ".") if isinstance(v, dict) else [key]
    return keys


CONFIG = load_config("mono")[0]
KEYS = sorted(leaf_keys(CONFIG.model_dump(exclude={"name"})))
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-1e308, max_value=1e308),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.booleans(),
    st.text(max_size=12),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=4),
    st.just({"x": 1}),
)


def toml_literal(value) -> str:
    if isinstance(value, dict):  # an inline table (tomli_w writes a [table] section)
        return "{ " + ", ".join(f"{k} = {toml_literal(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list):  # on one line (tomli_w breaks arrays over lines)
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return tomli_w.dumps({"v": value}).split("=", 1)[1].strip()


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)


def check_no_traceback(res) -> None:
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output


def snapshot(root: Path) -> dict[Path, tuple[int, int]]:
    """Every file under root with its size and modification time (ns)."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


@contextlib.contextmanager
def confined(root: Path, out: Path):
    """Run a command from a working directory of its own inside `root`, beside a file that
    exists already; afterwards every new or changed file under root must be inside `out`."""
    cwd = root / "cwd"
    cwd.mkdir(exist_ok=True)
    (root / "existing.txt").write_text("a user's file\n")
    before = snapshot(root)
    previous = os.getcwd()
    os.chdir(cwd)
    try:
        yield
    finally:
        os.chdir(previous)
    after = snapshot(root)
    touched = [p for p, stamp in after.items() if before.get(p) != stamp]
    outside = [p for p in touched if not p.is_relative_to(out)]
    assert not outside, f"written outside --out: {outside}"
    assert all(after.get(p) == stamp for p, stamp in before.items() if not p.is_relative_to(out))


def abuse_settings(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


def set_values(tmp_path, key, value):
    out = tmp_path / "runs"
    shutil.rmtree(out, ignore_errors=True)
    with confined(tmp_path, out):
        res = invoke(
            "simulate", "--config", "mono", "--duration", "0.02", "--set",
            f"{key}={toml_literal(value)}", "--out", out, "--json",
        )  # fmt: skip
    check_no_traceback(res)
    if res.exit_code == 2:  # refused: one line naming the file and the key
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and "mono" in lines[0]
        said = lines[0].split("): ", 1)[-1]  # after the echo of the --set
        if said.startswith("Error: config mono: "):  # the model as a whole: no single key
            return
        assert names_key(said, key), res.output
        assert not out.exists() or not any(out.iterdir())  # nothing written
        return
    assert res.exit_code in (0, 1), res.output  # ran: completed, or failed with its cause
    first, *rest = res.output.strip().splitlines()
    summary = json.loads(first)
    (run,) = out.iterdir()
    meta = json.loads((run / "metadata.json").read_text())
    assert summary["status"] == meta["status"] in ("completed", "failed")
    if meta["status"] == "failed":
        assert meta["failure_reason"] and summary["failure_reason"] == meta["failure_reason"]
    json.loads((run / "summary.json").read_text())  # valid JSON, always
    assert not list(run.rglob("*.partial"))


@abuse_settings(DEFAULT)
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_value_on_any_key_is_run_or_refused_in_one_line(tmp_path, key, value):
    set_values(tmp_path, key, value)


@pytest.mark.slow
@abuse_settings(LARGE)
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_value_on_any_key_large(tmp_path, key, value):
    set_values(tmp_path, key, value)


@pytest.fixture(scope="module")
def intact_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("intact")
    res = invoke("simulate", "--config", "mono", "--duration", "3", "--out", out, "--json")
    run = Path(json.loads(res.output)["run_dir"])
    res = invoke("analyze", run, "--json")
    energy = json.loads(res.output)["runs"]["mono"]["energy"]["energy_consumed_J"]
    shutil.rmtree(run / "analysis")
    return run, energy


CORRUPTIONS = st.sampled_from(["truncate", "flip", "delete", "garbage", "empty"])


def corrupted_copy(tmp_path, source, kind, pick, where, byte) -> tuple[Path, Path]:
    """A copy of the run at `source` with one file corrupted: (run, the file)."""
    run = tmp_path / "run"
    shutil.rmtree(run, ignore_errors=True)
    shutil.copytree(source, run)
    files = sorted(p for p in run.rglob("*") if p.is_file())
    target = files[pick % len(files)]
    data = target.read_bytes()
    at = int(where * len(data)) if data else 0
    if kind == "truncate":
        target.write_bytes(data[:at])
    elif kind == "flip" and data:
        flipped = bytearray(data)
        flipped[min(at, len(data) - 1)] ^= byte or 1
        target.write_bytes(bytes(flipped))
    elif kind == "delete":
        target.unlink()
    elif kind == "garbage":
        target.write_bytes(os.urandom(64))
    else:
        target.write_bytes(b"")
    return run, target


def corrupt_and_analyze(tmp_path, intact, kind, pick, where, byte):
    source, energy = intact
    run, target = corrupted_copy(tmp_path, source, kind, pick, where, byte)
    with confined(tmp_path, run / "analysis"):  # analyze writes its tables there, nowhere else
        res = invoke("analyze", run, "--json")
    check_no_traceback(res)
    assert res.exit_code in (0, 2), res.output
    if res.exit_code == 2:
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and str(run) in lines[0], res.output
        return
    got = json.loads(res.output)["runs"]
    (only,) = got.values()
    if only["energy"]["energy_consumed_J"] != pytest.approx(energy, rel=1e-9):
        # a changed number must come from a changed input that is still valid: never from
        # the samples (checksummed), only from what a person may edit (config, metadata)
        assert target.suffix in (".toml", ".json"), (target.name, kind)


@abuse_settings(DEFAULT)
@given(
    kind=CORRUPTIONS,
    pick=st.integers(0, 10_000),
    where=st.floats(0, 1),
    byte=st.integers(0, 255),
)
def test_a_corrupted_run_is_refused_or_analysed_right(
    tmp_path, intact_run, kind, pick, where, byte
):
    corrupt_and_analyze(tmp_path, intact_run, kind, pick, where, byte)


@pytest.mark.slow
@abuse_settings(LARGE)
@given(
    kind=CORRUPTIONS,
    pick=st.integers(0, 10_000),
    where=st.floats(0, 1),
    byte=st.integers(0, 255),
)
def test_a_corrupted_run_large(tmp_path, intact_run, kind, pick, where, byte):
    corrupt_and_analyze(tmp_path, intact_run, kind, pick, where, byte)


def test_the_keys_cover_the_config():
    assert len(KEYS) > 60 and "simulation.control_period_s" in KEYS
    assert tomllib.loads(f"v = {toml_literal([1.0, float('nan')])}")["v"][0] == 1.0


PROFILE = tomllib.loads((Path(__file__).parent / "data" / "stand.toml").read_text())
ESB = {"esb": CONFIG.model_dump(exclude_none=True)["esb"]}
FILE_KEYS = st.one_of(
    st.tuples(st.just("profile"), st.sampled_from(["name", "start", "poses.stand",
              "segments.0.kind", "segments.0.duration_s", "segments.0.to"])),
    st.tuples(st.just("esb"), st.sampled_from(sorted(leaf_keys(ESB)))),
)  # fmt: skip


def with_value(table: dict, dotted: str, value) -> dict:
    out = json.loads(json.dumps(table))  # a deep copy
    node, *path = out, *dotted.split(".")
    for part in path[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = path[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return out


def file_abuse(tmp_path, which, key, value):
    table = PROFILE if which == "profile" else ESB
    path = tmp_path / f"{which}.toml"
    try:
        path.write_text(tomli_w.dumps(with_value(table, key, value)))
    except (TypeError, ValueError):
        return  # not expressible in TOML (e.g. a list of mixed types): no file to feed
    out = tmp_path / "runs"
    shutil.rmtree(out, ignore_errors=True)
    option = "--profile" if which == "profile" else "--esb"
    res = invoke("simulate", "--config", "mono", option, path, "--duration", "0.02",
                 "--out", out, "--json")  # fmt: skip
    check_no_traceback(res)
    if res.exit_code == 2:
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
        if "on config mono" in lines[0]:  # the profile against the config: no single key
            return
        assert lines[0].startswith(f"Error: {path}"), res.output
        assert names_key(lines[0].removeprefix(f"Error: {path}"), key), res.output
        return
    assert res.exit_code in (0, 1), res.output
    json.loads(res.output.strip().splitlines()[0])


@abuse_settings(DEFAULT // 3)
@given(which_key=FILE_KEYS, value=VALUES)
def test_any_value_in_a_profile_or_esb_file_is_run_or_refused(tmp_path, which_key, value):
    file_abuse(tmp_path, *which_key, value)


@pytest.mark.slow
@abuse_settings(LARGE // 2)
@given(which_key=FILE_KEYS, value=VALUES)
def test_any_value_in_a_profile_or_esb_file_large(tmp_path, which_key, value):
    file_abuse(tmp_path, *which_key, value)


OPTIMIZE_KEYS = sorted(k for k in KEYS if k.startswith(("optimize.", "esb.", "leg.")))


def optimize_abuse(tmp_path, key, value):
    out = tmp_path / "runs"
    shutil.rmtree(out, ignore_errors=True)
    with confined(tmp_path, out):
        res = invoke("optimize", "--config", "mono", "--set", f"{key}={toml_literal(value)}",
                     "--out", out, "--json")  # fmt: skip
    check_no_traceback(res)
    if res.exit_code == 2:
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: ") and "mono" in lines[0]
        assert not out.exists() or not any(out.iterdir())  # refused before any directory
        return
    assert res.exit_code == 0, res.output
    json.loads(res.output.strip().splitlines()[-1])


@abuse_settings(DEFAULT // 5)
@given(key=st.sampled_from(OPTIMIZE_KEYS), value=VALUES)
def test_any_value_on_an_optimize_key_is_designed_or_refused(tmp_path, key, value):
    optimize_abuse(tmp_path, key, value)


@pytest.mark.slow
@abuse_settings(LARGE // 10)
@given(key=st.sampled_from(OPTIMIZE_KEYS), value=VALUES)
def test_any_value_on_an_optimize_key_large(tmp_path, key, value):
    optimize_abuse(tmp_path, key, value)


@pytest.mark.slow
@abuse_settings(25)  # a report draws every figure: seconds per example
@given(
    kind=CORRUPTIONS,
    pick=st.integers(0, 10_000),
    where=st.floats(0, 1),
    byte=st.integers(0, 255),
)
def test_a_corrupted_run_is_reported_or_refused_in_one_line(
    tmp_path, intact_run, kind, pick, where, byte
):
    """`eleg report` meets the same corruptions as analyze: a report, or one line and exit 2,
    and never a half-written report directory."""
    run, _ = corrupted_copy(tmp_path, intact_run[0], kind, pick, where, byte)
    out = tmp_path / "report"
    shutil.rmtree(out, ignore_errors=True)
    with confined(tmp_path, out):
        res = invoke("report", run, "--out", out)
    check_no_traceback(res)
    assert res.exit_code in (0, 2), res.output
    if res.exit_code == 2:
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error:"), res.output
        assert not (out / "report.html").exists()
    else:
        assert (out / "report.html").stat().st_size > 10_000


# --- eleg sweep: any grid on any key ------------------------------------------------------------
def grid_specs():
    """Grid values as a user might type them: TOML lists, ranges, linspace/logspace, one value,
    or anything at all. Well-formed ones span at most 3 points (each starts a cluster)."""
    number = st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(10**6), 10**6)
    short = st.lists(VALUES, min_size=0, max_size=3)
    return st.one_of(
        short.map(toml_literal),
        VALUES.map(toml_literal),
        st.tuples(number, number, st.integers(-1, 3)).map(
            lambda t: f"{t[0]}:{t[0] + t[2] * t[1] if isinstance(t[1], int) else t[1]}:{t[1]}"
        ),
        st.tuples(
            st.sampled_from(["linspace", "logspace"]), number, number, st.integers(-1, 3)
        ).map(lambda t: f"{t[0]}({t[1]},{t[2]},{t[3]})"),
        st.text(max_size=20),
    )


def sweep_abuse(tmp_path, key, spec):
    out = tmp_path / "runs"
    shutil.rmtree(out, ignore_errors=True)
    with confined(tmp_path, out):
        res = invoke("sweep", "--config", "mono", "--grid", f"{key}={spec}", "--duration", "0.005",
                     "--workers", "1", "--out", out, "--json")  # fmt: skip
    event(f"exit {res.exit_code}")
    check_no_traceback(res)
    if res.exit_code == 2:  # refused before any point ran: one line, nothing written
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
        assert not out.exists() or not any(out.iterdir())
        return
    assert res.exit_code in (0, 1), res.output
    summary = json.loads(res.output.strip().splitlines()[-1])  # one JSON object, last
    (run,) = out.iterdir()
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["status"] == summary["status"] in ("completed", "failed")
    results = pd.read_parquet(run / "sweep.parquet")
    assert len(results) == summary["points"] and set(results["status"]) <= {"completed", "failed"}
    failed = results[results["status"] == "failed"]
    assert failed["failure_reason"].notna().all()  # a failed point says why


@abuse_settings(12)  # a well-formed grid starts a cluster: seconds per example
@given(key=st.sampled_from(KEYS), spec=grid_specs())
def test_any_grid_on_any_key_is_swept_or_refused_in_one_line(tmp_path, key, spec):
    sweep_abuse(tmp_path, key, spec)


@pytest.mark.slow
@abuse_settings(150)
@given(key=st.sampled_from(KEYS), spec=grid_specs())
def test_any_grid_on_any_key_large(tmp_path, key, spec):
    sweep_abuse(tmp_path, key, spec)
