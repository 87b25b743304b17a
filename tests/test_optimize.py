"""ESB design optimisation: objective, recovery of a known design, topology, CLI."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from eleg_cli.cli.main import cli
from eleg_cli.config.loader import load_config
from eleg_cli.model.params import leg_params
from eleg_cli.optimize.design import Bounds, Design, DesignProblem, TendonSpec
from eleg_cli.optimize.workspace import build_workspace
from eleg_cli.pipelines.optimize import problems, tendon_specs

BOUNDS = Bounds((0.01, 0.10), (2000.0, 75000.0), (0.0, 0.20))


def _workspace(name, step=0.1):
    config, _ = load_config(name)
    return config, build_workspace(leg_params(config), step, 0.0)


def test_workspace_keeps_poses_with_the_cop_over_the_foot():
    config, ws = _workspace("mono", 0.05)
    lp = leg_params(config)
    assert len(ws.q_rad) > 100
    assert np.all((ws.cop_x_m >= lp.r1 - lp.r_heel) & (ws.cop_x_m <= lp.r1 + lp.r_toe))
    assert np.allclose(ws.q_rad.sum(axis=1), 0.0)  # trunk upright
    assert np.all(ws.q_rad >= lp.q_min - 1e-12) and np.all(ws.q_rad <= lp.q_max + 1e-12)
    # the CoP condition really removes poses of the grid
    assert len(ws.q_rad) < np.isfinite(ws.grid_cop_x_m).sum()


@pytest.mark.parametrize("name", ["mono", "bi"])
def test_optimised_objective_is_no_worse_than_the_published_design(name):
    config, ws = _workspace(name)
    problem, published_problem = problems(config, ws, tendon_specs(config))
    published = published_problem.solve(4, 0, 1e-12, 1000)
    optimised = problem.solve(6, 0, 1e-12, 1000)  # deliberately without the published start
    assert published.cost > 0
    assert optimised.cost <= published.cost * (1 + 1e-9)
    lo, hi = problem.lo, problem.hi
    x = problem.pack(optimised.design)
    assert np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9)


def test_optimiser_recovers_a_design_that_represents_the_load_exactly():
    _, ws = _workspace("bi")
    tendons = [TendonSpec("ankle", (-0.07, -0.035, 0.0)), TendonSpec("knee", (0.0, 0.06, 0.0))]
    truth = Design(
        {"ankle": (-0.07, -0.042, 0.0), "knee": (0.0, 0.06, 0.0)},
        {"ankle": 21000.0, "knee": 12000.0},
        {"ankle": 0.09, "knee": 0.05},
    )
    probe = DesignProblem(ws.q_rad, ws.gravity_Nm, tendons, BOUNDS, (1, 1), 0.05)
    load = -probe.esb_torques(truth)  # a synthetic gravity field this design cancels exactly
    problem = DesignProblem(ws.q_rad, load, tendons, BOUNDS, (1, 1), 0.05)
    result = problem.solve(8, 1, 1e-14, 2000)
    assert result.cost < 1e-6 * problem.cost_of_residuals(load)
    assert result.design.stiffness_N_per_m["ankle"] == pytest.approx(21000, rel=1e-3)
    assert result.design.stiffness_N_per_m["knee"] == pytest.approx(12000, rel=1e-3)
    assert result.design.topology["ankle"][1] == pytest.approx(-0.042, rel=1e-3)
    assert result.design.pretension_m["ankle"] == pytest.approx(0.09, rel=1e-3)
    assert result.design.pretension_m["knee"] == pytest.approx(0.05, rel=1e-3)


def test_mono_tendons_act_on_their_own_joint_and_bi_in_its_radius_ratio():
    _, ws = _workspace("mono")
    mono = DesignProblem(
        ws.q_rad,
        ws.gravity_Nm,
        [TendonSpec("ankle", (-0.07, 0, 0)), TendonSpec("knee", (0, 0.06, 0))],
        BOUNDS,
        (1, 1),
        0.05,
    )
    only_ankle = Design(
        {"ankle": (-0.07, 0, 0), "knee": (0, 0.06, 0)},
        {"ankle": 5900.0, "knee": 8600.0},
        {"ankle": 0.05, "knee": -1.0},
    )
    tau = mono.esb_torques(only_ankle)  # knee tendon slack everywhere
    assert np.all(tau[:, 1:] == 0.0) and np.any(tau[:, 0] > 0)
    assert np.all(tau[:, 0] >= 0.0)  # one-way: it only plantarflexes
    bi = DesignProblem(
        ws.q_rad, ws.gravity_Nm, [TendonSpec("ankle", (-0.07, -0.035, 0))], BOUNDS, (1, 1), 0.05
    )
    tau = bi.esb_torques(Design({"ankle": (-0.07, -0.035, 0)}, {"ankle": 30000.0}, {"ankle": 0.05}))
    taut = tau[:, 0] > 0
    assert taut.any()
    assert np.allclose(tau[taut, 0] / tau[taut, 1], 0.07 / 0.035)


def _invoke(args, out):
    return CliRunner().invoke(cli, ["optimize", *args, "--out", str(out)])


@pytest.mark.parametrize("name", ["mono", "bi"])
def test_optimize_cli_writes_a_run_that_simulate_can_use(tmp_path, name):
    res = _invoke(
        [
            "--config",
            name,
            "--set",
            "optimize.grid_step_rad=0.1",
            "--set",
            "optimize.starts=3",
            "--json",
        ],
        tmp_path,
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    run_dir = Path(out["run_dir"])
    assert run_dir.name.endswith(f"_{name}_optimize")
    assert json.loads((run_dir / "metadata.json").read_text())["status"] == "completed"
    assert out["optimised"]["objective"] <= out["published"]["objective"] * (1 + 1e-9)
    assert out["without_esb"]["residual"]["rms_Nm"][1] > out["optimised"]["residual"]["rms_Nm"][1]
    ws = pd.read_parquet(run_dir / "workspace.parquet")
    assert len(ws) == out["poses"]
    assert {
        "q_ankle_rad",
        "cop_x_m",
        "minus_g_knee_Nm",
        "tau_esb_knee_Nm",
        "residual_knee_Nm",
    } <= set(ws.columns)
    for fig in out["figures"]:
        assert (run_dir / fig).stat().st_size > 1000
    sim = CliRunner().invoke(
        cli,
        [
            "simulate",
            "--config",
            name,
            "--esb",
            str(run_dir / "esb.toml"),
            "--duration",
            "1",
            "--out",
            str(tmp_path / "sim"),
            "--json",
        ],
    )
    assert sim.exit_code == 0, sim.output
    config_toml = (Path(json.loads(sim.output)["run_dir"]) / "config.toml").read_text()
    k = out["optimised"]["parameters"]["knee"]["stiffness_N_per_m"]
    assert f"stiffness_N_per_m = {round(k, 3)}" in config_toml


def test_optimize_prints_the_parameter_table(tmp_path):
    res = _invoke(
        [
            "--config",
            "bi",
            "--set",
            "optimize.grid_step_rad=0.1",
            "--set",
            "optimize.ankle_radius_m=0.06",
        ],
        tmp_path,
    )
    assert res.exit_code == 0, res.output
    assert "optimised" in res.output and "published" in res.output and "objective" in res.output
    assert "-0.06000*" in res.output  # the chosen ankle radius, signed


@pytest.mark.parametrize(
    "args, words",
    [
        (["--config", "mono", "--set", "optimize.cop_margin_m=0.2"], ["no pose", "cop_margin_m"]),
        (  # found by the property suite: no grid pose has an upright trunk in this hip range
            ["--config", "mono", "--set", "leg.joint_limits_deg.hip=[66.0, 67.0]"],
            ["mono: leg.joint_limits_deg.hip: no pose", "[66.0, 67.0]°"],
        ),
        (  # found by the property suite: one ankle angle, poses on a line (qhull failed)
            ["--config", "mono", "--set", "leg.joint_limits_deg.ankle=[-1.0, 0.0]"],
            ["mono: optimize.grid_step_rad:", "on one line", "a smaller step"],
        ),
        (
            ["--config", "mono", "--set", "optimize.bounds.stiffness_N_per_m=[75000, 2000]"],
            ["optimize.bounds.stiffness_N_per_m", "low < high"],
        ),
        (
            ["--config", "mono", "--set", "esb.hip.stiffness_N_per_m=1000"],
            ["esb.hip", "'ankle' or"],
        ),
        (["--config", "sea"], ["no ESB to design"]),
    ],
)
def test_optimize_bad_input(tmp_path, args, words):
    res = _invoke(args, tmp_path)
    assert res.exit_code == 2, res.output
    for w in words:
        assert w in res.output
    assert not tmp_path.exists() or not any(tmp_path.iterdir())
