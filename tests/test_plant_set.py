"""`simulate --plant-set`: a simulated leg that differs from what its controller believes. The
plant is the one simulated (its weight on the ground), the controller and the records keep the
config, the difference is recorded and shown; bad keys are refused before anything is made."""

import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from eleg_cli.cli.main import cli
from eleg_cli.errors import ConfigError

DURATION = ["--duration", "1"]
HEAVIER = "leg.trunk.mass_kg=22.5"


def simulate(out: Path, *args: str) -> tuple[dict, Path]:
    result = CliRunner().invoke(cli, ["simulate", "--config", "mono", *DURATION, *args,
                                      "--out", str(out), "--json"])  # fmt: skip
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    return summary, Path(summary["run_dir"])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("plant")
    return {
        "config": simulate(out),
        "heavier": simulate(out, "--plant-set", HEAVIER),
        "same": simulate(out, "--plant-set", "leg.trunk.mass_kg=20.0"),
    }


def test_the_plant_is_the_leg_simulated_and_the_config_the_controllers(runs):
    """At rest the ground carries the plant's weight: (1.703 + 3.912 + 3.600 + 22.5) kg × g,
    not the config's 20 kg trunk; the run's config.toml is still the controller's."""
    _, run_dir = runs["heavier"]
    df = pd.read_parquet(run_dir / "samples.parquet")
    plant = tomllib.loads((run_dir / "plant.toml").read_text())
    config = tomllib.loads((run_dir / "config.toml").read_text())
    mass = sum(plant["leg"][link].get("mass_kg", 0.0) for link in plant["leg"]
               if isinstance(plant["leg"][link], dict))  # fmt: skip
    assert mass == pytest.approx(1.703 + 3.912 + 3.600 + 22.5)
    load = float(df["grf_heel_y_N"].iloc[0] + df["grf_toe_y_N"].iloc[0])
    assert load == pytest.approx(mass * plant["leg"]["gravity_mps2"], rel=1e-3)
    assert config["leg"]["trunk"]["mass_kg"] == 20.0 and plant["leg"]["trunk"]["mass_kg"] == 22.5
    meta = json.loads((run_dir / "metadata.json").read_text())
    assert meta["plant_differs"] == {"leg.trunk.mass_kg": {"plant": 22.5, "config": 20.0}}


def test_a_heavier_leg_than_the_controller_believes_costs_more_and_tracks_worse(runs):
    heavier, _ = runs["heavier"]
    believed, _ = runs["config"]
    assert heavier["energy_consumed_J"] > 1.2 * believed["energy_consumed_J"]
    assert max(heavier["tracking_error_rms_rad"]) > max(believed["tracking_error_rms_rad"])


def test_a_plant_equal_to_its_config_changes_nothing(runs):
    same, run_dir = runs["same"]
    believed, _ = runs["config"]
    for key in ("energy_consumed_J", "energy_net_J", "peak_electrical_power_instantaneous_W"):
        assert same[key] == believed[key]  # the same numbers, bit for bit
    assert json.loads((run_dir / "metadata.json").read_text())["plant_differs"] == {}


def test_analyze_and_report_say_the_plant_differs(runs, tmp_path):
    _, heavier = runs["heavier"]
    _, believed = runs["config"]
    result = CliRunner().invoke(cli, ["analyze", str(believed), str(heavier)])
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if line.startswith("note:")]
    assert notes == [  # two runs of one config: each named by its directory
        f"note: {heavier.name}: the plant differs from its controller's config: "
        "leg.trunk.mass_kg = 22.5 (config 20.0)"
    ]
    as_json = json.loads(
        CliRunner().invoke(cli, ["analyze", str(believed), str(heavier), "--json"]).output
    )
    differs = [r["plant_differs"] for r in as_json["runs"].values()]
    assert differs == [{}, {"leg.trunk.mass_kg": {"plant": 22.5, "config": 20.0}}]
    out = tmp_path / "report"
    result = CliRunner().invoke(cli, ["report", str(heavier), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "leg.trunk.mass_kg = 22.5 (config 20.0)" in (out / "report.html").read_text()


@pytest.mark.parametrize(
    ("value", "words"),
    [
        ("leg.trunk.mas_kg=22", "leg.trunk.mas_kg: unknown key"),
        ("leg.trunk.mass_kg=heavy", "leg.trunk.mass_kg"),
        ("leg.trunk.mass_kg", "expected dotted.key=value"),
        ("control.pretension.gain=1e-6", "this key is the controller's or the run's: use --set"),
        ("simulation.control_period_s=0.002", "use --set"),
        ("esb.hip.stiffness_N_per_m=1000", "esb"),
        ("leg.trunk.mass_kg=1e9", "the plant of --plant-set: config mono: leg: no static"),
    ],
)
def test_a_bad_plant_key_is_one_line_before_anything_is_made(tmp_path, value, words):
    result = CliRunner().invoke(
        cli, ["simulate", *DURATION, "--plant-set", value, "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2, result.output
    (line,) = result.output.strip().splitlines()
    assert "--plant-set" in line and words in line
    assert not (tmp_path / "r").exists()


def test_a_sweep_simulates_every_point_on_the_plant_and_resumes_with_it(runs, tmp_path):
    """sweep --plant-set: each point's plant takes the --plant-set after the point's values,
    its controller the point's config; a point equal to `simulate --plant-set` gives its
    numbers, and the sweep's definition keeps the plant for --resume."""
    from eleg_cli.pipelines.sweep import load_plan, plan_sweep, run_point
    from eleg_cli.pipelines.sweep.plan import write_definition
    from eleg_cli.store.rundir import RunDir

    plan = plan_sweep(
        ["mono"], ["control.pretension.gain=[3e-7, 1e-6]"], [], duration_s=1.0,
        plant_set=[HEAVIER],
    )  # fmt: skip
    point = plan.points[0]  # the shipped gain: simulate's heavier run
    assert plan.config(point).leg.trunk.mass_kg == 20.0
    assert plan.plant(point).leg.trunk.mass_kg == 22.5
    row = run_point(plan.config(point), plan.profiles["mono"], 1.0, None, plan.plant(point))
    heavier, _ = runs["heavier"]
    assert row["status"] == "completed"
    assert row["energy_consumed_J"] == pytest.approx(heavier["energy_consumed_J"], rel=1e-12)
    run = RunDir.create(tmp_path, "mono", "sweep", ["eleg sweep"])
    write_definition(run, plan)
    resumed = load_plan(run.path)
    assert resumed.plant_set == [HEAVIER]
    assert resumed.plant(resumed.points[1]).leg.trunk.mass_kg == 22.5
    with pytest.raises(ConfigError, match="--plant-set"):
        plan_sweep(["mono"], ["control.pretension.gain=[3e-7]"], [], plant_set=["control.x=1"])
