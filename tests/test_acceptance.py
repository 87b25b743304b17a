"""The paper's pattern over the full 140 s profile with the shipped configs (MODEL.md 9)."""

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import simulate

from eleg_cli.analysis.summary import run_summary
from eleg_cli.cli.main import cli


@pytest.fixture(scope="module")
def summaries():
    return {name: run_summary(simulate(name)[2]) for name in ("sea", "mono", "bi")}


def test_sea_only_energy_near_the_paper(summaries):
    assert summaries["sea"]["duration_s"] == pytest.approx(140.0)
    assert 0.7 * 1965 <= summaries["sea"]["energy_consumed_J"] <= 1.3 * 1965


@pytest.mark.parametrize("name", ["mono", "bi"])
def test_tendons_cut_energy_by_more_than_60_percent(summaries, name):
    sea = summaries["sea"]["energy_consumed_J"]
    assert summaries[name]["energy_consumed_J"] <= 0.4 * sea
    assert summaries[name]["energy_consumed_esb_J"] > 0


def test_peak_power_falls_from_above_50_to_below_25_W(summaries):
    assert summaries["sea"]["peak_electrical_power_W"] > 50
    assert summaries["mono"]["peak_electrical_power_W"] < 25
    assert summaries["bi"]["peak_electrical_power_W"] < 25


def test_knee_sea_torque_is_taken_over_by_the_tendons(summaries):
    knee = 1
    sea_mean = summaries["sea"]["sea_torque_mean_Nm"][knee]
    assert -45 <= sea_mean <= -25  # negative: extending
    for name in ("mono", "bi"):
        assert abs(summaries[name]["sea_torque_mean_Nm"][knee]) < 5


def test_bi_saves_more_than_mono_with_this_profile(summaries):
    # MODEL.md 9: expected with our profile (the mono knee tendon sees q2 only)
    assert summaries["bi"]["energy_consumed_J"] < summaries["mono"]["energy_consumed_J"]


@pytest.mark.parametrize("name", ["mono", "bi"])
def test_optimised_tendons_use_at_most_10_percent_more_energy(summaries, name, tmp_path):
    opt = CliRunner().invoke(cli, ["optimize", "--config", name, "--out", str(tmp_path), "--json"])
    assert opt.exit_code == 0, opt.output
    esb = Path(json.loads(opt.output)["run_dir"]) / "esb.toml"
    sim = CliRunner().invoke(
        cli, ["simulate", "--config", name, "--esb", str(esb), "--out", str(tmp_path), "--json"]
    )
    assert sim.exit_code == 0, sim.output
    energy = json.loads(sim.output)["energy_consumed_J"]
    assert energy <= 1.10 * summaries[name]["energy_consumed_J"]
