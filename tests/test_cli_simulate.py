"""`eleg simulate` end to end: run directories, Parquet, MCAP, JSON, failures and bad input."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from eleg_cli import names
from eleg_cli.cli.main import cli
from eleg_cli.store.mcap_log import read_events

SUMMARY_KEYS = {
    "duration_s",
    "energy_consumed_J",
    "energy_consumed_pb_J",
    "energy_consumed_esb_J",
    "energy_net_J",
    "energy_consumed_by_motor_J",
    "peak_electrical_power_W",
    "mean_electrical_power_squat_W",
    "sea_torque_mean_Nm",
    "sea_torque_peak_Nm",
    "tracking_error_rms_rad",
}


def run(args, out: Path):
    return CliRunner().invoke(cli, ["simulate", *args, "--out", str(out)])


def only_run_dir(out: Path) -> Path:
    dirs = list(out.iterdir())
    assert len(dirs) == 1, dirs
    return dirs[0]


@pytest.mark.parametrize(
    "name, motors",
    [
        ("sea", {"ankle_pb", "knee_pb", "hip_pb"}),
        ("mono", {"ankle_pb", "knee_pb", "hip_pb", "ankle_esb", "knee_esb"}),
        ("bi", {"ankle_pb", "knee_pb", "hip_pb", "ankle_esb", "knee_esb"}),
    ],
)
def test_simulate_writes_a_complete_run_directory(tmp_path, name, motors):
    res = run(["--config", name, "--duration", "3", "--json"], tmp_path)
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    run_dir = Path(out["run_dir"])
    assert run_dir == only_run_dir(tmp_path)
    assert run_dir.name.endswith(f"_{name}_sim")
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["status"] == "completed" and meta["backend"] == "sim" and meta["ticks"] == 3000
    assert {"format_version", "eleg_version", "git_revision", "started_utc", "ended_utc"} <= set(
        meta
    )
    assert "[leg.shank]" in (run_dir / "config.toml").read_text()

    summary = json.loads((run_dir / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert set(summary["energy_consumed_by_motor_J"]) == motors
    assert summary["duration_s"] == pytest.approx(3.0)
    assert summary["mean_electrical_power_squat_W"] is None  # 3 s do not reach 80–120 s

    df = pd.read_parquet(run_dir / "samples.parquet")
    assert len(df) == 3000
    for col in ("t_s", "q_knee_rad", "base_x_m", "tau_net_knee_Nm", "i_pb_knee_A", "v_pb_hip_V"):
        assert col in df.columns
    assert df["t_s"].dtype == np.float64  # time keeps float64; every signal is float32
    assert set(df.drop(columns=["t_s", "time_utc"]).dtypes) == {np.dtype(np.float32)}
    # the absolute time beside it: the run's UTC start plus t_s, to the nanosecond
    started = pd.Timestamp(json.loads((run_dir / "metadata.json").read_text())["started_utc"])
    offset = (df["time_utc"] - started).dt.total_seconds().to_numpy()
    assert np.allclose(offset, df["t_s"].to_numpy(), atol=1e-6)
    kv = pq.read_schema(next((run_dir / "samples.parquet").glob("part-*.parquet"))).metadata
    for key in ("format_version", "eleg_version", "git_revision", "started_utc", "config"):
        assert kv[f"eleg.{key}".encode()]
    assert kv[b"eleg.config.toml"].decode() == (run_dir / "config.toml").read_text()
    # every column carries its unit in the field's metadata, as the dataset is read
    fields = pq.read_table(run_dir / "samples.parquet").schema
    units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in fields}
    assert {c: units[c] for c in df.columns if c != "time_utc"} == {
        c: names.unit_of(c) for c in df.columns if c != "time_utc"
    }
    assert units["time_utc"] == "ns since 1970 UTC"
    if name != "sea":
        assert {"v_esb_ankle_V", "force_knee_N", "p_ref_ankle_m"} <= set(df.columns)
    # consumed energy is the integral of the positive power of the logged columns
    power = [c for c in df.columns if c.startswith(("power_pb_", "power_esb_"))]
    assert len(power) == len(motors)
    energy = 1e-3 * np.clip(df[power].to_numpy(), 0, None).sum()
    assert summary["energy_consumed_J"] == pytest.approx(energy)
    volts = [c.replace("power_", "v_").replace("_W", "_V") for c in power]
    amps = [c.replace("power_", "i_").replace("_W", "_A") for c in power]
    assert np.allclose(df[power].to_numpy(), df[volts].to_numpy() * df[amps].to_numpy())

    with (run_dir / "log.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary_rec = reader.get_summary()
        topics = {c.topic: c for c in summary_rec.channels.values()}
        assert {"/eleg/joints", "/eleg/base", "/eleg/actuators", "/rosout"} <= set(topics)
        counts = summary_rec.statistics.channel_message_counts
        assert counts[topics["/eleg/joints"].id] == 300  # every 10th tick: 100 Hz by default
        schema = summary_rec.schemas[topics["/eleg/joints"].schema_id]
        assert schema.encoding == "ros2msg" and topics["/eleg/joints"].message_encoding == "cdr"
        for *_, decoded in reader.iter_decoded_messages(topics=["/eleg/joints"]):
            k = round(decoded.t_s * 1000)
            assert k % 10 == 0
            assert decoded.q_knee_rad == df["q_knee_rad"].iloc[k]
            assert decoded.tau_net_knee_newton_metre == df["tau_net_knee_Nm"].iloc[k]
            if k > 50:
                break
    with (run_dir / "log.mcap").open("rb") as f:
        reader = make_reader(f)
        records = {m.name for m in reader.iter_metadata()}
        assert "config" in records
    events = read_events(run_dir / "log.mcap")
    assert events[0]["kind"] == "segment" and events[-1]["message"] == "completed"


def test_human_summary_and_overrides(tmp_path):
    res = run(
        ["--config", "sea", "--duration", "1", "--set", "control.pretension.gain=0"], tmp_path
    )
    assert res.exit_code == 0, res.output
    assert "J consumed" in res.output and "SEA torque" in res.output
    config = (only_run_dir(tmp_path) / "config.toml").read_text()
    assert "gain = 0" in config


def test_config_given_as_a_path_and_profile_by_path(tmp_path):
    cfg = tmp_path / "my-leg.toml"
    repo_configs = Path(__file__).resolve().parents[1] / "configs"
    cfg.write_text(
        f'extends = "{repo_configs / "mono.toml"}"\nname = "my-leg"\n[leg.trunk]\nmass_kg = 15.0\n'
    )
    profile = Path(__file__).parent / "data" / "stand.toml"
    res = run(["--config", str(cfg), "--profile", str(profile), "--json"], tmp_path / "runs")
    assert res.exit_code == 0, res.output
    run_dir = only_run_dir(tmp_path / "runs")
    assert run_dir.name.endswith("_my-leg_sim")
    assert "mass_kg = 15.0" in (run_dir / "config.toml").read_text()
    assert json.loads(res.output)["duration_s"] == pytest.approx(3.0)


def test_a_run_that_falls_is_failed_with_its_samples_kept(tmp_path):
    # motors too weak to carry the leg: it sags into a joint limit or falls
    res = run(
        ["--config", "sea", "--duration", "5", "--set", "power_branch.current_max_A=0.5"], tmp_path
    )
    assert res.exit_code == 1
    assert "t = " in res.output and ("limits" in res.output or "fell" in res.output)
    run_dir = only_run_dir(tmp_path)
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["status"] == "failed" and "limits" in meta["failure_reason"] + "fell"
    df = pd.read_parquet(run_dir / "samples.parquet")
    assert 0 < len(df) < 5000
    assert json.loads((run_dir / "summary.json").read_text())["status"] == "failed"


@pytest.mark.parametrize(
    "args, words",
    [
        (
            ["--set", "control.pretension.gian=1e-6"],
            ["mono.toml", "control.pretension.gian", "unknown"],
        ),
        (["--set", "control.pretension.gain=fast"], ["control.pretension.gain", "number", "fast"]),
        (["--set", "control.pretension.gain=-1"], ["control.pretension.gain", "greater than"]),
        (["--set", "esb.hip.stiffness_N_per_m=100"], ["esb.hip", "'ankle' or 'knee'"]),
        (
            ["--set", "leg.joint_limits_deg.knee=[130, 0]"],
            ["leg.joint_limits_deg.knee", "low < high"],
        ),
        (["--set", "nokey"], ["--set", "dotted.key=value"]),
        (["--config", "nosuch"], ["nosuch", "known: bi, mono, sea"]),
        (["--config", "missing/file.toml"], ["missing/file.toml", "no such"]),
        (["--profile", "nosuch"], ["nosuch", "no such profile"]),
        (["--duration", "0"], ["--duration"]),
        (["--duration", "nan"], ["--duration", "finite"]),
        (["--duration", "inf"], ["--duration", "finite"]),
        (  # found by the property suite: which period, of which config
            ["--set", "simulation.control_period_s=0.0625", "--duration", "0.02"],
            ["--duration: 0.02 s", "config mono", "simulation.control_period_s = 0.0625 s"],
        ),
    ],
)
def test_bad_input_is_a_one_line_error_and_no_run(tmp_path, args, words):
    res = run(["--config", "mono", *args] if "--config" not in args else args, tmp_path)
    assert res.exit_code == 2, res.output
    for w in words:
        assert w in res.output, (w, res.output)
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


def test_malformed_toml_names_the_file_and_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "base.toml"\n[leg\nmass = 1\n')
    res = run(["--config", str(bad)], tmp_path / "runs")
    assert res.exit_code == 2
    assert "bad.toml" in res.output and "malformed TOML" in res.output and "line 2" in res.output
    assert not (tmp_path / "runs").exists()


def test_profile_out_of_the_joint_limits_is_refused(tmp_path):
    res = run(["--config", "sea", "--set", "leg.joint_limits_deg.knee=[-1.3, 60.0]"], tmp_path)
    assert res.exit_code == 2
    assert "knee reference" in res.output


def _message_counts(run_dir: Path) -> dict[str, int]:
    with (run_dir / "log.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    return {c.topic: counts.get(c.id, 0) for c in summary.channels.values()}


@pytest.mark.parametrize(
    ("rate", "expected"), [("tick", 500), ("250", 125), ("33", 17), ("1e300", 500)]
)
def test_log_rate_sets_how_many_rows_the_log_carries_and_the_samples_keep_every_tick(
    tmp_path, rate, expected
):
    res = run(["--config", "sea", "--duration", "0.5", "--log-rate", rate, "--json"], tmp_path)
    assert res.exit_code == 0, res.output
    run_dir = only_run_dir(tmp_path)
    counts = _message_counts(run_dir)
    assert counts["/eleg/joints"] == counts["/eleg/actuators"] == expected
    assert counts["/joint_states"] == 50  # 100 Hz whatever the signals' rate
    assert len(pd.read_parquet(run_dir / "samples.parquet")) == 500
    with (run_dir / "log.mcap").open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["eleg"]["signals_rate_Hz"] == (
        "every tick" if rate == "tick" else f"{float(rate):g}"
    )


@pytest.mark.parametrize("rate", ["0", "-5", "nan", "inf", "fast", ""])
def test_a_bad_log_rate_is_refused_before_anything_is_written(tmp_path, rate):
    res = run(["--config", "sea", "--duration", "0.5", "--log-rate", rate], tmp_path)
    assert res.exit_code == 2
    assert "--log-rate" in res.output and "expected a rate in Hz > 0 or `tick`" in res.output
    assert not tmp_path.exists() or not any(tmp_path.iterdir())
