"""`eleg identify`: the plant's parameters fitted to a measured run, end to end through the
command — a simulated leg heavier than its config, a hardware run of an emulated leg that
differs from its config (slow), a key the run cannot inform, and bad input."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import ELEG, serial_bridge

TRUNK, KNEE = "leg.trunk.mass_kg", "esb.knee.stiffness_N_per_m"


def eleg(*args, check=True) -> subprocess.CompletedProcess:
    done = subprocess.run([ELEG, *map(str, args)], capture_output=True, text=True)
    if check:
        assert done.returncode == 0, done.stderr
    return done


def simulated_run(out: Path, config: str, duration_s: float, *plant_sets: str) -> Path:
    args = ["simulate", "--config", config, "--duration", duration_s, "--out", out, "--json"]
    for p in plant_sets:
        args += ["--plant-set", p]
    return Path(json.loads(eleg(*args).stdout)["run_dir"])


def identified(run: Path, out: Path, *args) -> dict:
    return json.loads(eleg("identify", run, *args, "--out", out, "--json").stdout)


@pytest.fixture(scope="module")
def heavy_leg(tmp_path_factory):
    """A mono run whose simulated trunk is 22.5 kg while its config (and controller) says 20,
    and identify's fit of the trunk's mass to it."""
    tmp = tmp_path_factory.mktemp("identify")
    run = simulated_run(tmp / "runs", "mono", 4, f"{TRUNK}=22.5")
    return run, identified(run, tmp / "identify", "--fit", TRUNK), tmp


def test_a_trunk_heavier_than_the_config_says_is_found_from_the_runs_signals(heavy_leg):
    run, s, _ = heavy_leg
    p = s["parameters"][TRUNK]
    assert p["start"] == 20.0
    assert p["fitted"] == pytest.approx(22.5, rel=1e-4)  # the samples are stored as float32
    assert p["not_identifiable"] is None and p["sigma"] > 0
    for signal, r in s["residual_rms"].items():  # every compared signal is explained better
        assert r["fitted"] < r["start"], signal
    e = s["energy_consumed_J"]
    assert e["fitted_plant"] == pytest.approx(e["measured"], rel=1e-4)
    assert abs(e["run_config"] / e["measured"] - 1) > 0.05  # the shipped leg was well off
    assert s["window_s"] == [0.0, 4.0]


def test_the_identify_directory_holds_its_tables_figure_fitted_config_and_replay(heavy_leg):
    run, s, tmp = heavy_leg
    out = Path(s["run_dir"])
    assert out.name.endswith("_mono_identify")
    assert json.loads((out / "metadata.json").read_text())["status"] == "completed"
    table = pd.read_parquet(out / "parameters.parquet")
    assert (
        table.loc[0, "key"] == TRUNK and table.loc[0, "fitted"] == s["parameters"][TRUNK]["fitted"]
    )
    residuals = pd.read_parquet(out / "residuals.parquet")
    assert list(residuals.signal) == list(s["residual_rms"])
    assert (out / "figures" / "measured_vs_replayed.png").stat().st_size > 10_000
    replay = Path(s["replay_run"])
    assert replay.parent == out
    replay_summary = json.loads((replay / "summary.json").read_text())
    assert replay_summary["status"] == "completed"
    assert json.loads((replay / "metadata.json").read_text())["plant_differs"][TRUNK]["plant"] == (
        pytest.approx(s["parameters"][TRUNK]["fitted"])
    )
    # fitted.toml, the run's config corrected (controller included), is a config `eleg
    # simulate` takes: its controller, knowing the heavier trunk, tracks the profile better
    fitted = Path(s["fitted_config"])
    again = eleg("simulate", "--config", fitted, "--duration", 4, "--out", tmp / "a", "--json")
    again = json.loads(again.stdout)
    corrected = Path(again["run_dir"]) / "config.toml"
    assert f"mass_kg = {s['parameters'][TRUNK]['fitted']!r}" in corrected.read_text()
    measured = json.loads((run / "summary.json").read_text())
    assert sum(again["tracking_error_rms_rad"]) < sum(measured["tracking_error_rms_rad"])
    assert "eleg identify" not in eleg("analyze", replay).stderr  # the replay is a run like any


@pytest.mark.slow
def test_on_an_existing_dask_scheduler_the_fit_is_the_one_made_in_process(heavy_leg, tmp_path):
    """The Jacobian's replays on a cluster's workers give the same numbers as in the command's
    own process (heavy_leg's fit: one key, one local worker)."""
    from distributed import LocalCluster

    run, alone, _ = heavy_leg
    with LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster:
        s = identified(run, tmp_path, "--fit", TRUNK, "--scheduler", cluster.scheduler_address)
    assert s["parameters"][TRUNK] == alone["parameters"][TRUNK]
    assert s["solver"]["evaluations"] == alone["solver"]["evaluations"]


def test_a_key_the_run_cannot_inform_is_reported_not_identifiable(tmp_path):
    """A SEA-only leg has no ESB: its ESB motor's resistance changes nothing in the run."""
    run = simulated_run(tmp_path / "runs", "sea", 3)
    # --workers 1: in this process (the slow test below fits two keys on a local cluster)
    keys = ["--fit", "esb_motor.resistance_ohm", "--fit", TRUNK, "--workers", 1]
    text = eleg("identify", run, *keys, "--out", tmp_path / "out").stdout
    assert "not identifiable from this run: it does not change" in text
    out = Path(text.splitlines()[0].split()[1])  # "run  <identify directory>"
    s = json.loads((out / "summary.json").read_text())
    esb = s["parameters"]["esb_motor.resistance_ohm"]
    assert esb["fitted"] is None and esb["sigma"] is None
    assert "does not change" in esb["not_identifiable"]
    assert s["parameters"][TRUNK]["fitted"] == pytest.approx(20.0, rel=1e-4)
    fitted = Path(s["fitted_config"]).read_text()
    assert "resistance_ohm = 0.797" in fitted  # the start value kept, not a random one


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    return simulated_run(tmp_path_factory.mktemp("short") / "runs", "mono", 3)


def broken_config(run: Path, tmp: Path) -> Path:
    copy = tmp / "copy"
    shutil.copytree(run, copy)
    path = copy / "config.toml"
    path.write_text(path.read_text().replace("mass_kg = 20.0", 'mass_kg = "heavy"'))
    return copy


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (
            ["--fit", "leg.trunk.mas_kg"],
            "unknown key in this run's config (did you mean leg.trunk.mass_kg?)",
        ),
        (["--fit", "esb_motor.motor"], "not a number"),
        (["--fit", "leg.trunk"], "a table, not a number"),
        (["--fit", "control.pretension.gain"], "identify fits the plant"),
        ([], "name at least one plant key"),
        (["--fit", TRUNK, "--window", "1:9"], "--window 1:9: expected START:END"),
        (["--fit", TRUNK, "--window", "0.5:1.5"], "at least 2 s"),
        (["--fit", TRUNK, "--bounds", f"{TRUNK}=30:40"], "(the run's value)"),
        (["--fit", TRUNK, "--bounds", "leg.foot.mass_kg=1:2"], "with KEY one of --fit"),
        (["--fit", TRUNK, "--scheduler", "tcp://127.0.0.1:9"], "tcp://127.0.0.1:9: cannot connect"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_directory(short_run, tmp_path, args, says):
    done = eleg("identify", short_run, *args, "--out", tmp_path / "out", check=False)
    assert done.returncode == 2
    assert says in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "out").exists()


def test_a_run_too_short_or_whose_config_no_longer_loads_is_refused(short_run, tmp_path):
    one_second = simulated_run(tmp_path / "runs", "mono", 1)
    for run, says in (
        (one_second, "1.000 s of profile samples; identify needs at least 2 s"),
        (broken_config(short_run, tmp_path), "config.toml: leg.trunk.mass_kg"),
    ):
        done = eleg("identify", run, "--fit", TRUNK, "--out", tmp_path / "out", check=False)
        assert done.returncode == 2 and says in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_a_failed_run_ending_in_nan_is_fitted_only_before(short_run, tmp_path):
    copy = tmp_path / "failed"
    shutil.copytree(short_run, copy)
    meta = json.loads((copy / "metadata.json").read_text())
    (copy / "metadata.json").write_text(json.dumps(meta | {"status": "failed"}))
    part = sorted((copy / "samples.parquet").glob("part-*.parquet"))[-1]
    table = pq.read_table(part)
    i = table.column_names.index("q_knee_rad")
    values = table.column(i).to_numpy().copy()
    values[-10:] = np.nan
    pq.write_table(table.set_column(i, table.schema.field(i), pa.array(values)), part)
    done = eleg("identify", copy, "--fit", TRUNK, "--out", tmp_path / "out", check=False)
    assert done.returncode == 2 and "non-finite measured samples from t = 2.990 s" in done.stderr
    assert not (tmp_path / "out").exists()


def with_sensor_noise(run: Path, tmp: Path, seed: int = 7) -> Path:
    """A copy of `run` whose compared columns carry uniform noise of ±1 count of their sensor."""
    copy = tmp / "noisy"
    shutil.copytree(run, copy)
    counts = {"q_": 1 / 166886.0, "theta_m_": 1 / 834433.0, "i_": 1e-3, "p_": 1e-7}
    parts = sorted((copy / "samples.parquet").glob("part-*.parquet"))
    table = pa.concat_tables([pq.read_table(p) for p in parts])
    rng = np.random.default_rng(seed)
    for name in table.column_names:
        step = next((v for k, v in counts.items() if name.startswith(k)), None)
        if step is None or not name.endswith(("_rad", "_A", "_m")) or "ref" in name:
            continue
        i = table.column_names.index(name)
        noisy = table.column(i).to_numpy() + rng.uniform(-step, step, table.num_rows)
        table = table.set_column(i, table.schema.field(i), pa.array(noisy, table.column(i).type))
    for p in parts:
        p.unlink()
    pq.write_table(table, parts[0])
    return copy


@pytest.mark.slow
def test_a_hardware_run_of_a_leg_unlike_its_config_is_identified_within_1_percent(tmp_path):
    """The issue's acceptance: the emulated leg has a 22.5 kg trunk and a 7800 N/m knee tendon,
    the host's config 20 kg and 8600 N/m; 30 s step-locked over the serial bridge."""
    emulated = ("--set", f"{TRUNK}=22.5", "--set", f"{KNEE}=7800")
    with serial_bridge(tmp_path, emulated) as (_, hw):
        done = eleg(
            "run-hardware",
            "--config",
            "mono",
            "--hardware",
            hw,
            "--yes",
            "--step-locked",
            "--duration",
            30,
            "--out",
            tmp_path / "runs",
            "--json",
        )
    run = Path(json.loads(done.stdout)["run_dir"])
    s = identified(run, tmp_path / "identify", "--fit", TRUNK, "--fit", KNEE)
    trunk, knee = (s["parameters"][k]["fitted"] for k in (TRUNK, KNEE))
    assert trunk == pytest.approx(22.5, rel=0.01)
    assert knee == pytest.approx(7800, rel=0.01)
    measured = json.loads((run / "summary.json").read_text())["energy_consumed_J"]
    replay = eleg(
        "simulate",
        "--config",
        "mono",
        "--plant-set",
        f"{TRUNK}={trunk}",
        "--plant-set",
        f"{KNEE}={knee}",
        "--duration",
        30,
        "--out",
        tmp_path / "sim",
        "--json",
    )
    assert json.loads(replay.stdout)["energy_consumed_J"] == pytest.approx(measured, rel=0.01)
    noisy = with_sensor_noise(run, tmp_path)
    s = identified(noisy, tmp_path / "noisy-identify", "--fit", TRUNK, "--fit", KNEE)
    assert s["parameters"][TRUNK]["fitted"] == pytest.approx(22.5, rel=0.02)
    assert s["parameters"][KNEE]["fitted"] == pytest.approx(7800, rel=0.02)
