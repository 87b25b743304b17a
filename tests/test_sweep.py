"""`eleg sweep`: grids, validation before anything runs, Dask results equal to running the
points one by one, a worker killed mid-sweep, Ctrl-C then --resume, the report's Fig. 13 and
--best-config."""

import gc
import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner
from conftest import wait_until

from eleg_cli.cli.main import cli
from eleg_cli.config.grid import Axis, parse_axis, plan_points
from eleg_cli.errors import ConfigError
from eleg_cli.pipelines import sweep as S
from eleg_cli.pipelines.recording import RunSettings

ELEG = [str(Path(sys.executable).with_name("eleg"))]
GAIN = "control.pretension.gain"


# --- grids --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text, values",
    [
        ("a.b=[1, 2.5, 4]", (1, 2.5, 4)),
        ("a.b=10:30:5", (10, 15, 20, 25, 30)),  # inclusive, integers stay integers
        ("a.b=0.1:0.3:0.1", (0.1, 0.2, 0.3)),  # no 0.30000000000000004, STOP included
        ("a.b=30:10:-10", (30, 20, 10)),
        ("a.b=linspace(0, 1, 3)", (0.0, 0.5, 1.0)),
        ("a.b=logspace(-8, -4, 3)", (1e-8, 1e-6, 1e-4)),
        ("a.b = 'rk4'", ("rk4",)),
        ('a.b=["rk4", "semi-implicit"]', ("rk4", "semi-implicit")),
        ("a.b=7", (7,)),
        ("a.b=0:1e19:1e19", (0.0, 1e19)),  # beyond 2^53 a range is floats (found by hypothesis)
    ],
)
def test_grid_specs(text, values):
    axis = parse_axis(text)
    assert axis.key == "a.b"
    assert axis.values == pytest.approx(values) if isinstance(values[0], float) else values
    assert axis.values == values or axis.values == pytest.approx(values, rel=1e-12)


@pytest.mark.parametrize(
    "text, words",
    [
        ("nokey", "dotted.key=SPEC"),
        ("a..b=1", "dotted.key=SPEC"),
        ("a=[]", "empty list"),
        ("a=1:5:0", "STEP must move"),
        ("a=5:1:1", "STEP must move"),
        ("a=logspace(1, 2)", "logspace(A, B, N)"),
        ("a=linspace(0, 1, 2.5)", "whole number"),
        ("a=linspace(0, nan, 3)", "finite"),
        ("a=logspace(0, 400, 3)", "beyond the float range"),
        ("a=0:1e9:1", "more than"),
        ("a=[[1], [2]]", "plain values"),
        ("a=(1, 2)", "expected [a, b, ...]"),
    ],
)
def test_bad_grid_specs_name_the_option_and_what_was_expected(text, words):
    with pytest.raises(ConfigError) as e:
        parse_axis(text)
    assert words in str(e.value) and text.split("=")[0] in str(e.value)


def test_points_are_a_product_of_grids_times_the_zipped_axis():
    grid = [Axis("a", (1, 2)), Axis("b", (3, 4, 5))]
    zipped = [Axis("c", (6, 7)), Axis("d", (8, 9))]
    points = plan_points(grid, zipped)
    assert len(points) == 2 * 3 * 2
    assert points[0] == {"a": 1, "b": 3, "c": 6, "d": 8}
    assert points[1] == {"a": 1, "b": 3, "c": 7, "d": 9}  # zipped: c and d move together
    assert {(p["c"], p["d"]) for p in points} == {(6, 8), (7, 9)}
    with pytest.raises(ConfigError, match="same number of values"):
        plan_points([], [Axis("c", (1, 2)), Axis("d", (1,))])
    with pytest.raises(ConfigError, match="swept twice"):
        plan_points([Axis("a", (1,))], [Axis("a", (2,))])
    with pytest.raises(ConfigError, match="split the sweep"):
        plan_points([Axis("a", tuple(range(1000))), Axis("b", tuple(range(1000)))], [])


# --- validation before anything runs ----------------------------------------------------------
@pytest.mark.parametrize(
    "args, words",
    [
        (["--grid", "control.pretension.gian=[1e-7]"], ["gian", "unknown key"]),
        (["--grid", f"{GAIN}=[1e-7, -1]"], ["sweep point", f"{GAIN}=-1", "greater than"]),
        (["--grid", "leg.trunk.mass_kg=['heavy']"], ["mass_kg", "heavy"]),
        (["--grid", "simulation.profile=['a.toml']"], ["cannot be swept"]),
        ([], ["nothing to sweep"]),
        (["--config", "mono", "--config", "mono", "--grid", f"{GAIN}=[1e-7]"], ["twice"]),
        (["--config", "nosuch", "--grid", f"{GAIN}=[1e-7]"], ["no config of that name"]),
        (["--grid", f"{GAIN}=[1e-7]", "--set", "leg.nokey=1"], ["nokey", "unknown key"]),
    ],
)
def test_a_bad_sweep_is_refused_whole_before_any_point_runs(tmp_path, args, words):
    out = tmp_path / "runs"
    result = CliRunner().invoke(cli, ["sweep", *args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    message = result.output.strip().splitlines()
    assert len(message) == 1 and message[0].startswith("Error:"), result.output
    for w in words:
        assert w in message[0]
    assert not out.exists()  # nothing written


@pytest.mark.parametrize(
    "grid", ["contact.coulomb_N=0:9.3e18:9.3e18", "leg.trunk.mass_kg=[20, 1180591620717411303424]"]
)
def test_swept_numbers_beyond_int64_are_stored_as_floats(tmp_path, grid):
    """Found by the property suite: an integer beyond int64 crashed writing the results."""
    out = tmp_path / "runs"
    res = CliRunner().invoke(cli, ["sweep", "--grid", grid, "--duration", "0.005", "--workers",
                                   "1", "--out", str(out), "--json"])  # fmt: skip
    assert res.exit_code in (0, 1), res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    (run,) = out.iterdir()
    values = pd.read_parquet(run / "sweep.parquet")[grid.split("=")[0]]
    assert values.dtype == "float64" and values.max() > 2**63


def test_resume_takes_no_new_grid(tmp_path):
    result = CliRunner().invoke(cli, ["sweep", "--resume", str(tmp_path), "--grid", f"{GAIN}=[1]"])
    assert result.exit_code == 2 and "give only --resume" in result.output
    result = CliRunner().invoke(cli, ["sweep", "--resume", str(tmp_path)])
    assert result.exit_code == 2 and "not a sweep run directory" in result.output


# --- on Dask ------------------------------------------------------------------------------------
METRICS = ["energy_consumed_J", "energy_net_J", "peak_electrical_power_instantaneous_W"]


def test_a_two_worker_sweep_equals_running_its_points_one_by_one(tmp_path):
    plan = S.plan_sweep(["sea", "bi"], [f"{GAIN}=[1e-7, 3e-6]"], [], duration_s=0.3)
    outcome = S.run_sweep(plan, RunSettings(tmp_path, ["test"]), S.SweepOptions(workers=2))
    assert (outcome.status, outcome.total, outcome.completed) == ("completed", 4, 4)
    df = pd.read_parquet(outcome.run.path / S.RESULTS).set_index("point").sort_index()
    assert list(df.index) == [0, 1, 2, 3]
    assert df["worker"].str.startswith("tcp://").all()
    assert df["worker"].nunique() == 2  # both workers ran points
    for p in plan.points:
        alone = S.run_point(plan.config(p), plan.profiles[p.config_name], plan.duration_s)
        row = df.loc[p.index]
        assert (row["config"], row[GAIN]) == (p.config_name, p.values[GAIN])
        for m in METRICS:
            assert row[m] == alone[m]  # bit for bit: the same computation
    assert pd.isna(df.loc[0, "energy_consumed_knee_esb_J"])  # sea has no ESB motor
    assert df.loc[2, "energy_consumed_knee_esb_J"] > 0  # bi has
    meta = json.loads((outcome.run.path / "metadata.json").read_text())
    assert meta["status"] == "completed" and meta["points_completed"] == 4
    best = min(alone_energy for alone_energy in df[df.config == "bi"]["energy_consumed_J"])
    assert outcome.best["bi"]["energy_consumed_J"] == best


def test_a_worker_killed_mid_sweep_costs_nothing(tmp_path):
    """SIGKILL one of two workers after the first result: Dask reruns its points elsewhere
    (or on the restarted worker) and every point completes once."""
    from distributed import Client, LocalCluster

    plan = S.plan_sweep(["mono"], [f"{GAIN}=logspace(-8, -5, 10)"], [], duration_s=8.0)
    with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            pids = list(client.run(os.getpid).values())
            killed = []

            def kill_one(row):
                if not killed:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])

            outcome = S.run_sweep(
                plan,
                RunSettings(tmp_path, ["test"]),
                S.SweepOptions(scheduler=cluster.scheduler_address),
                on_result=kill_one,
            )
    assert killed
    df = pd.read_parquet(outcome.run.path / S.RESULTS)
    assert sorted(df["point"]) == list(range(10)), outcome.reason  # each point once
    assert (df["status"] == "completed").all(), df["failure_reason"].dropna().tolist()
    alone = S.run_point(plan.config(plan.points[7]), plan.profiles["mono"], plan.duration_s)
    assert df.set_index("point").loc[7, "energy_consumed_J"] == alone["energy_consumed_J"]


@pytest.mark.parametrize("unfetchable_times", [1, 3])
def test_a_finished_point_whose_result_cannot_be_fetched_is_run_again(
    tmp_path, monkeypatch, unfetchable_times
):
    """What Dask can do after a worker dies (the CI hang of 2026-12-23): a point it says has
    finished, whose result never comes. The point runs again under a new key; after
    FETCH_ATTEMPTS runs without a result it counts as lost, for --resume, and the sweep ends."""
    from eleg_cli.pipelines.sweep import run as sweep_run

    fetch = sweep_run._fetch
    refused = []

    def fetch_or_not(client, future):
        if future.key.split("-point-")[1].startswith("1") and len(refused) < unfetchable_times:
            refused.append(future.key)
            return None, False
        return fetch(client, future)

    monkeypatch.setattr(sweep_run, "_fetch", fetch_or_not)
    plan = S.plan_sweep(["mono"], [f"{GAIN}=[1e-7, 2e-7, 3e-7]"], [], duration_s=0.2)
    outcome = S.run_sweep(plan, RunSettings(tmp_path, ["test"]), S.SweepOptions(workers=1))
    df = pd.read_parquet(outcome.run.path / S.RESULTS)
    suffixes = [key.split("-point-")[1] for key in refused]
    if unfetchable_times < sweep_run.FETCH_ATTEMPTS:
        assert suffixes == ["1"]
        assert outcome.status == "completed" and sorted(df["point"]) == [0, 1, 2]
    else:
        assert suffixes == ["1", "1-attempt-2", "1-attempt-3"]
        assert outcome.status == "failed" and "--resume runs them" in outcome.reason
        assert 1 not in set(df["point"])


def test_a_failed_point_is_recorded_with_its_reason_and_the_sweep_goes_on(tmp_path):
    plan = S.plan_sweep(["mono"], ["leg.trunk.mass_kg=[20, 2000]"], [], duration_s=0.5)
    outcome = S.run_sweep(plan, RunSettings(tmp_path, ["test"]), S.SweepOptions(workers=1))
    df = pd.read_parquet(outcome.run.path / S.RESULTS).set_index("point")
    assert outcome.status == "completed" and (outcome.completed, outcome.failed) == (1, 1)
    assert df.loc[1, "status"] == "failed" and "limits" in df.loc[1, "failure_reason"]
    assert pd.isna(df.loc[1, "energy_consumed_J"])  # a cut-short run must not look cheap
    assert 0 < df.loc[1, "duration_s"] < 0.5  # but how far it got is kept
    assert outcome.best["mono"]["point"] == 0


# --- the command, end to end ------------------------------------------------------------------
def _results(run_dir: Path) -> pd.DataFrame:
    return pd.read_parquet(run_dir / S.RESULTS)


@pytest.mark.slow
def test_ctrl_c_keeps_finished_points_and_resume_finishes_the_rest(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it: the sweep ends
    `aborted` with exit 130 and no worker traceback; --resume runs only the missing points."""
    args = ["sweep", "--grid", f"{GAIN}=logspace(-8, -5, 16)", "--duration", "60"]
    proc = subprocess.Popen(
        [*ELEG, *args, "--out", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    wait_until(lambda: bool(list(tmp_path.glob(f"*/{S.RESULTS}/part-*.parquet"))), proc, "a result")
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    (run_dir,) = tmp_path.iterdir()
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["status"] == "aborted" and "SIGINT" in meta["failure_reason"]
    kept = _results(run_dir)
    assert 0 < len(kept) < 16, "the signal came too late to test anything"
    assert not list(run_dir.rglob("*.partial"))

    resumed = subprocess.run(
        [*ELEG, "sweep", "--resume", str(run_dir), "--json"], capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    line = json.loads(resumed.stdout)
    assert (line["status"], line["completed"]) == ("completed", 16)
    df = _results(run_dir)
    assert sorted(df["point"]) == list(range(16))  # each once: nothing lost, nothing twice
    kept_rows = df.set_index("point").loc[kept["point"]]
    assert (kept_rows["worker"].to_numpy() == kept["worker"].to_numpy()).all()  # not rerun


def test_a_worker_that_took_ctrl_c_neither_dies_nor_logs():
    """A local-cluster worker, set up as eleg preloads it, takes the terminal's SIGINT: it
    lives on (the sweep decides), and Dask's error logs from then on (a heartbeat to a
    scheduler that closed first, as the fresh-clone CI met) stay off the user's terminal."""
    script = (
        "import logging, os, signal\n"
        "from distributed import Worker\n"  # Dask's own loggers exist, as in a worker
        "from eleg_cli.pipelines.sweep_worker import dask_setup\n"
        "logging.basicConfig()\n"
        "log = logging.getLogger('distributed.worker')\n"
        "dask_setup(None)\n"
        "log.error('before the signal')\n"
        "os.kill(os.getpid(), signal.SIGINT)\n"
        "log.error('Failed to communicate with scheduler during heartbeat.')\n"
        "logging.getLogger('distributed').critical('after it')\n"
        "print('alive')\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert (done.returncode, done.stdout) == (0, "alive\n"), done.stderr
    assert "before the signal" in done.stderr  # errors were shown until then
    assert "heartbeat" not in done.stderr and "after it" not in done.stderr, done.stderr


@pytest.fixture(scope="module")
def cli_sweep(tmp_path_factory):
    """A small two-config sweep through the command, with --best-config, while another
    program holds Dask's default dashboard port, as a lab's own cluster would."""
    out = tmp_path_factory.mktemp("sweep")
    best = out / "best.toml"
    args = ["--config", "mono", "--config", "bi", "--grid", f"{GAIN}=[1e-7, 1e-6, 1e-5]"]
    with socket.socket() as other:
        try:
            other.bind(("127.0.0.1", 8787))
            other.listen()
        except OSError:  # held already: what the fixture needs
            pass
        result = subprocess.run(
            [
                *ELEG,
                "sweep",
                *args,
                "--duration",
                "1",
                "--out",
                str(out / "runs"),
                "--best-config",
                str(best),
            ],
            capture_output=True,
            text=True,
        )
    assert result.returncode == 0, result.stderr
    return out, result.stdout, result.stderr


def test_a_sweep_prints_nothing_on_stderr_when_dasks_default_port_is_taken(cli_sweep):
    """The local cluster's HTTP routes take a free port, so Dask has no port clash to warn of."""
    *_, stderr = cli_sweep
    assert [line for line in stderr.splitlines() if not line.startswith("eleg: compiling")] == []


def test_the_best_point_is_printed_and_written_as_a_config_simulate_reproduces(cli_sweep):
    out, stdout, _ = cli_sweep
    (run_dir,) = (out / "runs").iterdir()
    df = _results(run_dir)
    for config in ("mono", "bi"):
        best = df[df.config == config].sort_values("energy_consumed_J").iloc[0]
        assert f"best      {config}: {GAIN}={best[GAIN]:.4g}" in stdout
        path = out / f"best-{config}.toml"
        result = CliRunner().invoke(
            cli,
            [
                "simulate",
                "--config",
                str(path),
                "--duration",
                "1",
                "--json",
                "--out",
                str(out / f"check-{config}"),
            ],
        )
        assert result.exit_code == 0, result.output
        assert json.loads(result.output)["energy_consumed_J"] == pytest.approx(
            best["energy_consumed_J"], rel=1e-12
        )


def test_report_on_a_sweep_draws_fig_13_and_the_best_points(cli_sweep, tmp_path):
    out, *_ = cli_sweep
    (run_dir,) = (out / "runs").iterdir()
    result = CliRunner().invoke(cli, ["report", str(run_dir), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    page = (tmp_path / "r" / "report.html").read_text()
    assert "Fig. 13" in page and "best points" in page
    assert (tmp_path / "r" / "figures" / f"sweep_{run_dir.name}.png").stat().st_size > 10_000


def test_report_heat_map_over_two_keys(tmp_path):
    plan = S.plan_sweep(
        ["mono"],
        [f"{GAIN}=[1e-7, 1e-6]", "esb.knee.stiffness_N_per_m=[6000, 8600]"],
        [],
        duration_s=0.2,
    )
    outcome = S.run_sweep(plan, RunSettings(tmp_path / "runs", ["test"]), S.SweepOptions(workers=1))
    result = CliRunner().invoke(
        cli, ["report", str(outcome.run.path), "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 0, result.output
    assert "stiffness_N_per_m" in (tmp_path / "r" / "report.html").read_text()


def test_a_scheduler_out_of_reach_is_one_line_and_leaves_nothing(tmp_path):
    out = tmp_path / "runs"
    result = CliRunner().invoke(
        cli,
        [
            "sweep",
            "--grid",
            f"{GAIN}=[1e-7]",
            "--duration",
            "0.1",
            "--scheduler",
            "tcp://127.0.0.1:9",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 2, result.output
    assert "--scheduler tcp://127.0.0.1:9: cannot connect" in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not out.exists()


def test_a_corrupted_results_part_is_named_by_resume_and_report(cli_sweep, tmp_path):
    import shutil

    out, *_ = cli_sweep
    (source,) = (out / "runs").iterdir()
    run = tmp_path / source.name
    shutil.copytree(source, run)
    part = sorted((run / S.RESULTS).glob("part-*.parquet"))[0]
    data = bytearray(part.read_bytes())
    data[len(data) // 3] ^= 0xFF
    part.write_bytes(bytes(data))
    for args in (
        ["sweep", "--resume", str(run)],
        ["report", str(run), "--out", str(tmp_path / "r")],
    ):
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == 2, result.output
        assert str(part) in result.output and len(result.output.strip().splitlines()) == 1


@pytest.mark.slow
def test_a_sweeps_memory_is_flat_in_its_point_count(tmp_path):
    """Points build their config when submitted and only a few per worker are in flight: the
    client's live memory after 10 000 points is within 20 MiB of its live memory after 4 000 (it
    grew by 85 KB a point, 500 MiB over these 6 000, when every config and future was held at
    once). Live: measured after a full garbage collection, since the scheduler's deserialised
    task graphs are reference cycles that Python's oldest generation frees only now and then
    (without it, +26 MiB over these 6 000 points on one CI run; with it, +6.4 MiB). The first few
    thousand points are left out: Dask's in-memory logs of the in-process scheduler fill to
    their fixed lengths over them (+42 MiB from 1 000 to 4 000 points)."""

    def live_rss_mib() -> float:
        gc.collect()
        status = Path("/proc/self/status").read_text()
        return int(status.split("VmRSS:")[1].split()[0]) / 1024

    seen = {}

    def watch(row):
        seen["n"] = seen.get("n", 0) + 1
        if seen["n"] % 1000 == 0:
            seen[seen["n"]] = live_rss_mib()

    plan = S.plan_sweep(["mono"], [f"{GAIN}=linspace(1e-8, 1e-6, 10000)"], [], duration_s=0.002)
    outcome = S.run_sweep(plan, RunSettings(tmp_path, ["test"]), S.SweepOptions(workers=2), watch)
    assert outcome.completed == 10000
    assert seen[10000] - seen[4000] < 20, seen
