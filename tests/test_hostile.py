"""A hostile user's inputs (issue 23's classes), each driven the way a user meets it: through
the command, with the refusal one line naming the source, and nothing left behind."""

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner
from conftest import wait_until

import eleg_cli.config.loader as loader
from eleg_cli.cli.main import cli

ELEG = [str(Path(sys.executable).with_name("eleg"))]
GAIN = "control.pretension.gain"
MONO = Path(loader.shipped_config_dir()) / "mono.toml"


def refused(args, out: Path, words: str):
    """`eleg ARGS --out OUT` exits 2 with one line holding `words`, and creates nothing."""
    res = CliRunner().invoke(cli, [*args, "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], res.output
    assert "Traceback" not in res.output and not out.exists()
    return lines[0]


def simulated(out: Path, duration_s: str) -> Path:
    """The run directory of `eleg simulate --config mono --duration DURATION_S --out OUT`."""
    res = CliRunner().invoke(cli, ["simulate", "--config", "mono", "--duration", duration_s,
                                   "--out", str(out), "--json"])  # fmt: skip
    assert res.exit_code == 0, res.output
    return Path(json.loads(res.output)["run_dir"])


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """A 0.3 s mono run directory, written by the command."""
    return simulated(tmp_path_factory.mktemp("runs"), "0.3")


def copy_of(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / run.name, symlinks=True))


# --- 1: hostile config structure ------------------------------------------------------------
@pytest.mark.parametrize(
    "text", ["x = " + "[" * 5000 + "]" * 5000, "x = " + "{a = " * 3000 + "1" + "}" * 3000]
)
def test_deeply_nested_toml_is_one_line_not_a_recursion_error(tmp_path, text):
    bad = tmp_path / "deep.toml"
    bad.write_text(f'extends = "{MONO}"\n{text}\n')
    line = refused(["simulate", "--config", str(bad)], tmp_path / "runs", "nest more than 16")
    assert line.startswith(f"Error: {bad}:")


def test_deep_set_and_grid_values_are_one_line(tmp_path):
    deep = "[" * 3000 + "]" * 3000
    refused(["simulate", "--config", "mono", "--set", f"a={deep}"], tmp_path / "r", "--set a:")
    line = refused(["sweep", "--grid", f"{GAIN}={deep}"], tmp_path / "r", "nest more than 16")
    assert len(line) < 300  # the spec is shortened in the message, not echoed whole


def test_a_long_extends_chain_is_refused_and_a_fan_out_reads_each_file_once(tmp_path, monkeypatch):
    for i in range(40):
        (tmp_path / f"c{i}.toml").write_text(f'extends = "c{i + 1}.toml"\n')
    (tmp_path / "c40.toml").write_text(f'extends = "{MONO}"\n')
    refused(["simulate", "--config", str(tmp_path / "c0.toml")], tmp_path / "r", "extends")

    # 30 files at each of 4 levels, each extending all 30 of the next: 810 000 paths
    for level in range(4):
        for i in range(30):
            parents = [f"l{level + 1}_{j}.toml" for j in range(30)] if level < 3 else [str(MONO)]
            (tmp_path / f"l{level}_{i}.toml").write_text(f"extends = {json.dumps(parents)}\n")
    (tmp_path / "top.toml").write_text(
        f"extends = {json.dumps([f'l0_{j}.toml' for j in range(30)])}\n"
    )
    reads = []
    original = loader.read_toml
    monkeypatch.setattr(loader, "read_toml", lambda p: reads.append(p) or original(p))
    config, _ = loader.load_config(str(tmp_path / "top.toml"))
    assert config.name == "mono" and len(reads) == len(set(reads)) <= 4 * 30 + 5


# --- 4: --scheduler addresses and grid ranges -----------------------------------------------
@pytest.mark.parametrize(
    "address", ["", "garbage", "inproc://x", "foo://127.0.0.1:1", "tcp://", "tcp://h:99999"]
)
def test_a_scheduler_address_that_is_not_one_is_refused_before_planning(tmp_path, address):
    args = ["sweep", "--grid", f"{GAIN}=[1e-7]", "--scheduler", address]
    refused(args, tmp_path / "r", "expected SCHEME://HOST:PORT")


@pytest.mark.parametrize(
    "spec, words",
    [
        ("1:1e308:1e-300", "more than 100000 values"),
        ("0:1:5e-324", "more than 100000 values"),  # a subnormal step
        ("-1e308:1e308:1e304", "beyond the float range"),
        ("1:1.0000000000001:1e-14", "below the 12 digits"),
    ],
)
def test_ranges_that_overflow_or_repeat_are_refused(tmp_path, spec, words):
    refused(["sweep", "--grid", f"{GAIN}={spec}"], tmp_path / "r", words)


# --- 9: a planted symlink never redirects a write -------------------------------------------
def test_analyze_never_writes_through_a_planted_symlink(short_run, tmp_path):
    run = copy_of(short_run, tmp_path)
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (run / "analysis").mkdir(exist_ok=True)
    for name in ("energy.parquet", ".energy.parquet.partial"):
        (run / "analysis" / name).unlink(missing_ok=True)
        (run / "analysis" / name).symlink_to(victim)
    res = CliRunner().invoke(cli, ["analyze", str(run)])
    assert res.exit_code == 0, res.output
    assert victim.read_text() == "precious"
    written = run / "analysis" / "energy.parquet"
    assert not written.is_symlink() and pd.read_parquet(written).shape[0] > 0


# --- 11: free text is bounded -----------------------------------------------------------------
def test_a_config_description_beyond_a_paragraph_is_refused(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text(f'extends = "{MONO}"\ndescription = "{"d" * 100_000}"\n')
    refused(["simulate", "--config", str(big)], tmp_path / "r", "description")


# --- 14: labels are text, and a report is whole or absent -----------------------------------
def test_a_label_that_is_mathtext_to_matplotlib_is_drawn_as_text(short_run, tmp_path):
    run = copy_of(short_run, tmp_path)
    meta = json.loads((run / "metadata.json").read_text())
    (run / "metadata.json").write_text(json.dumps(meta | {"label": r"$\frac{a}$"}))
    out = tmp_path / "report"
    res = CliRunner().invoke(cli, ["report", str(run), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert r"$\frac{a}$" in (out / "report.html").read_text()


def test_a_report_that_fails_midway_leaves_nothing(short_run, tmp_path, monkeypatch):
    from eleg_cli.report import figures

    def broken(*args, **kwargs):
        raise RuntimeError("a figure that cannot be drawn")

    monkeypatch.setattr(figures, "cumulative_energy_figure", broken)  # after four figures
    out = tmp_path / "report"
    res = CliRunner().invoke(cli, ["report", str(short_run), "--out", str(out)])
    assert res.exit_code != 0
    assert not out.exists() and not list(tmp_path.glob(".*"))  # no staging directory either


# --- 16: optimize refuses what makes its result meaningless ---------------------------------
@pytest.mark.parametrize(
    "override, words",
    [
        ("optimize.area_element=1e-30", "optimize.area_element"),
        ("optimize.area_element=1e-200", "optimize.area_element"),
        ("optimize.joint_weights=[0, 0]", "weighs nothing"),
        ("optimize.joint_weights=[-1, 1]", "optimize.joint_weights"),
        ("optimize.max_poses=10000000", "optimize.max_poses"),
    ],
)
def test_optimize_inputs_that_make_the_design_arbitrary_are_refused(tmp_path, override, words):
    refused(["optimize", "--config", "mono", "--set", override], tmp_path / "r", words)


@pytest.mark.slow
def test_the_designed_tendons_do_not_depend_on_the_objective_scale(tmp_path):
    """area_element and a common factor of the weights scale the objective, not its optimum."""

    def design(*overrides):
        sets = [a for o in overrides for a in ("--set", o)]
        res = CliRunner().invoke(
            cli, ["optimize", "--config", "mono", *sets, "--out", str(tmp_path), "--json"]
        )
        assert res.exit_code == 0, res.output
        return json.loads(res.output)["optimised"]["parameters"]

    base = design()
    scaled = design("optimize.area_element=500.0", "optimize.joint_weights=[1e3, 1e3]")
    for tendon in base:
        for key in ("stiffness_N_per_m", "pretension_m"):
            assert scaled[tendon][key] == pytest.approx(base[tendon][key], rel=1e-6, abs=1e-9)


# --- 17: resources from one value -----------------------------------------------------------
def test_local_workers_are_capped_by_points_and_cores():
    from eleg_cli.pipelines.sweep import capped_workers, default_workers

    cores = default_workers()
    assert capped_workers(48, 2) == min(2, cores) and capped_workers(None, 1) == 1
    assert capped_workers(None, 10_000) == cores and capped_workers(1, 10_000) == 1


@pytest.mark.slow
def test_workers_are_capped_by_points_and_cores_and_it_is_said(tmp_path):
    res = subprocess.run(
        [
            *ELEG,
            "sweep",
            "--grid",
            f"{GAIN}=[1e-7, 1e-6]",
            "--duration",
            "0.01",
            "--workers",
            "48",
            "--out",
            str(tmp_path),
            "--json",
        ],  # fmt: skip
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    used = min(2, len(os.sched_getaffinity(0)))
    assert f"--workers 48: starting {used}" in res.stderr
    run = Path(json.loads(res.stdout)["run_dir"])
    assert pd.read_parquet(run / "sweep.parquet")["worker"].nunique() <= used


def test_a_huge_file_in_a_run_directory_is_refused_unread(short_run, tmp_path):
    run = copy_of(short_run, tmp_path)
    with (run / "config.toml").open("r+b") as f:
        f.truncate(2 << 30)  # 2 GiB, sparse: reading it would cost 4 GiB of memory
    res = CliRunner().invoke(cli, ["analyze", str(run)])
    assert res.exit_code == 2 and "config.toml: larger than 1 MiB" in res.output, res.output


# --- 18: terminal escapes in run data are shown, not obeyed ----------------------------------
def test_analyze_escapes_control_characters_of_a_label(short_run, tmp_path):
    run = copy_of(short_run, tmp_path)
    meta = json.loads((run / "metadata.json").read_text())
    (run / "metadata.json").write_text(json.dumps(meta | {"label": "a\x1b[2Jb"}))
    res = CliRunner().invoke(cli, ["analyze", str(run)])
    assert res.exit_code == 0, res.output
    assert "\x1b" not in res.output and r"a\x1b[2Jb" in res.output


# --- 12: points a lost scheduler took are not called completed -------------------------------
@pytest.mark.slow
def test_a_sweep_that_loses_its_scheduler_fails_and_resume_runs_the_lost_points(tmp_path):
    dask = Path(sys.executable).with_name("dask")
    port = 20000 + os.getpid() % 20000
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen(
        [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [dask, "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        sweep = subprocess.Popen(
            [
                *ELEG,
                "sweep",
                "--grid",
                f"{GAIN}=logspace(-8, -5, 40)",
                "--duration",
                "2",
                "--scheduler",
                address,
                "--out",
                str(tmp_path),
                "--json",
            ],  # fmt: skip
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_until(
            lambda: bool(list(tmp_path.glob("*/sweep.parquet/part-*.parquet"))), sweep, "a result"
        )
        scheduler.send_signal(signal.SIGKILL)
        out, err = sweep.communicate(timeout=120)
    finally:
        for p in (scheduler, worker):
            p.kill()
            p.wait()
    assert sweep.returncode == 1, err
    (run,) = tmp_path.iterdir()
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["status"] == "failed" and "--resume runs them" in meta["failure_reason"]
    kept = pd.read_parquet(run / "sweep.parquet")
    assert (kept["status"] == "completed").all()  # no lost point recorded as a result
    assert 0 < len(kept) < 40 and meta["points_missing"] == 40 - len(kept)
    resumed = subprocess.run(
        [*ELEG, "sweep", "--resume", str(run), "--workers", "2", "--json"],
        capture_output=True,
        text=True,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert sorted(pd.read_parquet(run / "sweep.parquet")["point"]) == list(range(40))


def test_a_sweep_keeps_its_base_config_as_given():
    """Setting a point's value once wrote into the base's shared tables: the sweep's
    configs/<name>.toml then held the last point's value, not the base's."""
    from eleg_cli.pipelines.sweep import plan_sweep

    plan = plan_sweep(["mono"], [f"{GAIN}=[1e-7, 5e-7]"], [])
    base = loader.load_config("mono")[0].control.pretension.gain
    assert plan.bases["mono"]["control"]["pretension"]["gain"] == base
    assert [plan.config(p).control.pretension.gain for p in plan.points] == [1e-7, 5e-7]


# --- 15: edited or mixed run data is refused, not analysed ----------------------------------
@pytest.fixture(scope="module")
def three_part_run(tmp_path_factory):
    """A 5 s mono run: three samples parts of at most 2 s."""
    run = simulated(tmp_path_factory.mktemp("parts"), "5")
    assert len(list((run / "samples.parquet").glob("part-*.parquet"))) == 3
    return run


@pytest.mark.parametrize("edit", ["duplicated", "swapped", "reversed", "foreign"])
def test_parts_out_of_order_or_from_another_run_are_refused(
    three_part_run, short_run, tmp_path, edit
):
    import pyarrow.parquet as pq

    run = copy_of(three_part_run, tmp_path)
    parts = sorted((run / "samples.parquet").glob("part-*.parquet"))
    if edit == "duplicated":
        shutil.copy(parts[0], parts[1])
    elif edit == "swapped":
        parts[0].rename(tmp_path / "p0")
        parts[1].rename(parts[0])
        (tmp_path / "p0").rename(parts[1])
    elif edit == "reversed":
        table = pq.read_table(parts[1])
        pq.write_table(table.take(list(range(len(table)))[::-1]), parts[1])
    else:
        other = sorted((short_run / "samples.parquet").glob("part-*.parquet"))[0]
        table = pq.read_table(other)
        shifted = table.set_column(0, "t_s", pq.read_table(parts[1]).column("t_s")[: len(table)])
        pq.write_table(shifted.replace_schema_metadata(table.schema.metadata), parts[1])
    res = CliRunner().invoke(cli, ["analyze", str(run)])
    assert res.exit_code == 2, res.output
    words = "another run" if edit == "foreign" else ("within" if edit == "reversed" else "order")
    assert parts[1].name in res.output and words in res.output


# --- 13: a fault that would do nothing, or crash the emulator, is refused -------------------
@pytest.mark.parametrize(
    "fault, words",
    [
        ("silent:imu@100", "'imu' is not a node"),  # the shipped CAN configs have no IMU
        ("refuse-enable:imu", "'imu' is not a node"),
        ("identity:bridge=5", "'bridge' is not a node"),
        ("drop-every:-3", "from 1 to"),
        ("corrupt-every:0", "from 1 to"),
        ("late:-1", "from 1e-06 to 1"),
        ("late:nan", "from 1e-06 to 1"),
        ("late:1e308", "from 1e-06 to 1"),
        ("spike:knee_pb@300=nan", "from -10 to 10"),
        ("silent:knee_pb@-5", "from 0 to"),
        ("identity:knee_pb=0x1ffffffff", "from 0 to"),
    ],
)
def test_emulator_faults_that_do_nothing_or_crash_it_are_refused(fault, words):
    res = CliRunner().invoke(cli, ["emulate", "--hardware", "eleg-slcan", "--fault", fault])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "--fault" in lines[0] and words in lines[0], res.output


# --- 2 and 8: hardware config values, refused in one line and blamed on the config ----------
def hardware_with(tmp_path: Path, edit) -> Path:
    """A copy of the shipped eleg-slcan.toml (and its EDS) with `edit(table)` applied."""
    import tomli_w

    shipped = Path(loader.shipped_config_dir()) / "hardware"
    table = loader.read_toml(shipped / "eleg-slcan.toml")
    edit(table)
    shutil.copy(shipped / "eleg-drive.eds", tmp_path)
    path = tmp_path / "hw.toml"
    path.write_text(tomli_w.dumps(table))
    return path


def set_in(*path_and_value):
    *path, value = path_and_value

    def edit(table):
        node = table
        for p in path[:-1]:
            node = node[p]
        node[path[-1]] = value

    return edit


@pytest.mark.parametrize(
    "edit, words",
    [
        (set_in("buses", 0, "options", "interface", "virtual"), "options repeats"),
        (set_in("buses", 0, "options", "bitrate", 500000), "bitrate (set bitrate_bps)"),
        (set_in("buses", 0, "options", "channel", "x"), "options repeats"),
        (set_in("timing", "commissioning_timeout_s", 1e9), "commissioning_timeout_s"),
        (set_in("timing", "commissioning_timeout_s", 1e-9), "commissioning_timeout_s"),
        (set_in("safety", "stop_ramp_s", 1e5), "safety.stop_ramp_s"),
        (set_in("safety", "stop_ramp_s", 1e308), "safety.stop_ramp_s"),
        (set_in("timing", "rate_Hz", 1e9), "timing.rate_Hz"),
        (set_in("timing", "feedback_timeout_s", 1e6), "timing.feedback_timeout_s"),
        (set_in("nodes", 3, "eds", "\x00"), "nodes.3.eds"),  # found by hypothesis in CI
        (set_in("buses", 0, "channel", "can\x000"), "buses.0.channel"),
    ],
)
def test_hardware_values_that_crash_or_mislead_are_refused(tmp_path, edit, words):
    hw = hardware_with(tmp_path, edit)
    line = refused(["run-hardware", "--hardware", str(hw), "--dry-run"], tmp_path / "r", words)
    assert str(hw) in line


@pytest.mark.parametrize("content", [b"", b"[FileInfo]\nFileName=x.eds\n", b"\x00" * 5_000_000])
def test_an_eds_that_is_not_a_drives_is_one_line_without_canopen_logging(tmp_path, content):
    hw = hardware_with(tmp_path, set_in("nodes", 0, "eds", "odd.eds"))
    (tmp_path / "odd.eds").write_bytes(content)
    res = subprocess.run(
        [*ELEG, "run-hardware", "--hardware", str(hw), "--dry-run"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr  # nothing else said
    assert "nodes.0.eds" in res.stderr and "odd.eds" in res.stderr
    assert "does not answer" not in res.stderr  # a config problem is not blamed on the wiring


def test_a_drive_that_aborts_a_read_is_a_commissioning_error_naming_the_object():
    from types import SimpleNamespace

    from canopen.sdo import SdoAbortedError

    from eleg_cli.hardware.canopen_backend import CanopenBackend
    from eleg_cli.hardware.cyclic import CommissioningError

    def aborting_upload(index, sub):
        raise SdoAbortedError(0x06020000)  # "object does not exist in the object dictionary"

    drive = SimpleNamespace(
        role="knee_pb", node_id=2, bus="a", remote=SimpleNamespace(sdo=SimpleNamespace(
            upload=aborting_upload))
    )  # fmt: skip
    with pytest.raises(
        CommissioningError, match=r"knee_pb \(node 2 on bus a\) refused to read 0x6061:0"
    ):
        CanopenBackend._read(None, drive, 0x6061, 0, signed=True)


# --- 5: memory limits ---------------------------------------------------------------------
@pytest.mark.parametrize("command", [["simulate", "--config", "mono"], ["optimize"], ["--help"]])
def test_an_address_space_too_small_for_eleg_is_one_line(tmp_path, command):
    """Under RLIMIT_AS of 600 MB, commands died with a MemoryError traceback, an ImportError,
    std::bad_alloc, or NumPy's import spinning in OpenBLAS: refused before any of it."""
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (600 << 20, resource.RLIM_INFINITY))

    res = subprocess.run(
        [*ELEG, *command],
        capture_output=True,
        text=True,
        preexec_fn=limit,
        cwd=tmp_path,
        timeout=60,
    )
    assert res.returncode == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "ulimit -v is 600 MiB" in res.stderr and "1280 MiB" in res.stderr


# --- 20: the emulated leg starts only where a leg can stand ---------------------------------
@pytest.mark.parametrize("offset", [["10", "0", "0"], ["0", "29", "0"]])
def test_a_start_offset_where_no_leg_stands_is_refused_saying_why(offset):
    res = CliRunner().invoke(
        cli, ["emulate", "--hardware", "eleg-slcan", "--start-offset-deg", *offset]
    )
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"Error: --start-offset-deg {' '.join(offset)}")
    assert "cannot stand there" in lines[0] and "+9°/−12° at the ankle" in lines[0]
