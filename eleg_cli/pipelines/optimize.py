"""`eleg optimize` from a validated config to a finished run directory (MODEL.md 8)."""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import tomli_w

from eleg_cli import names
from eleg_cli.config.loader import dump_toml
from eleg_cli.config.schema import Config
from eleg_cli.errors import ConfigError, ModelError
from eleg_cli.model.params import esb_slots, leg_params
from eleg_cli.optimize.design import (
    Bounds,
    Design,
    DesignProblem,
    DesignResult,
    TendonSpec,
    residual_statistics,
)
from eleg_cli.optimize.workspace import (
    EmptyWorkspace,
    FlatWorkspace,
    NoPoseWithinTheHipLimits,
    Workspace,
    WorkspaceTooLarge,
    build_workspace,
)
from eleg_cli.report.landscapes import torque_landscapes, workspace_figure
from eleg_cli.report.output import save_figure
from eleg_cli.store.layout import write_atomic
from eleg_cli.store.rundir import RunDir


@dataclass
class OptimizeOutcome:
    run: RunDir
    summary: dict
    optimised: DesignResult
    published: DesignResult
    tendons: list[TendonSpec]


def tendon_specs(config: Config) -> list[TendonSpec]:
    """The config's tendons with the chosen first radius of `optimize` applied."""
    if not config.esb:
        raise ConfigError(
            config.name, "has no ESB to design (add [esb.ankle] or [esb.knee])", "esb"
        )
    chosen = {"ankle": config.optimize.ankle_radius_m, "knee": config.optimize.knee_radius_m}
    specs = []
    for name in esb_slots(config):
        row = list(config.esb[name].topology_m_per_rad)
        first = next(j for j, r in enumerate(row) if r != 0.0)
        if chosen[name] is not None:
            row[first] = float(np.sign(row[first]) * chosen[name])
        specs.append(TendonSpec(name, tuple(row)))
    return specs


def problems(config: Config, ws: Workspace, tendons: list[TendonSpec]):
    """(full problem, the config's own design with only its pretensions free)."""
    o = config.optimize
    bounds = Bounds(o.bounds.radius_m, o.bounds.stiffness_N_per_m, o.bounds.pretension_m)
    common = dict(bounds=bounds, weights=o.joint_weights, area_element=o.area_element)
    fixed = {}
    for t in tendons:
        esb = config.esb[t.name]
        fixed[f"{t.name}.stiffness_N_per_m"] = esb.stiffness_N_per_m
        for j in t.free_joints:
            fixed[f"{t.name}.radius_{j}_m"] = abs(esb.topology_m_per_rad[j])
    published_tendons = [TendonSpec(n, config.esb[n].topology_m_per_rad) for n in esb_slots(config)]
    full = DesignProblem(ws.q_rad, ws.gravity_Nm, tendons, **common)
    published = DesignProblem(ws.q_rad, ws.gravity_Nm, published_tendons, **common, fixed=fixed)
    return full, published


def run_optimize(config: Config, out_root: Path, command: list[str]) -> OptimizeOutcome:
    """Design the tendons, then write the run (fails before any directory on bad input)."""
    o = config.optimize
    tendons = tendon_specs(config)
    lp = leg_params(config)
    try:
        ws = build_workspace(lp, o.grid_step_rad, o.cop_margin_m, o.max_poses)
    except WorkspaceTooLarge as e:
        raise ConfigError(
            config.name,
            f"{e}: raise optimize.grid_step_rad (or optimize.max_poses)",
            "optimize.max_poses",
        ) from None
    except FlatWorkspace as e:
        raise ConfigError(config.name, str(e), "optimize.grid_step_rad") from None
    except NoPoseWithinTheHipLimits as e:
        raise ConfigError(config.name, str(e), "leg.joint_limits_deg.hip") from None
    except EmptyWorkspace as e:
        raise ConfigError(config.name, str(e), "optimize.cop_margin_m") from None
    except ArithmeticError as e:  # e.g. a length of 1e154 squared
        raise ModelError(f"config {config.name}: the workspace cannot be built: {e}") from None
    problem, published_problem = problems(config, ws, tendons)
    solver = (o.starts, o.seed, o.tolerance, o.max_iterations)
    published = published_problem.solve(min(o.starts, 4), *solver[1:])
    # the config's own design is one of the starts: the optimum can only be as good or better
    initial = Design(
        {t.name: t.topology_m_per_rad for t in tendons},
        published.design.stiffness_N_per_m,
        published.design.pretension_m,
    )
    optimised = problem.solve(*solver, initial=initial)
    with np.errstate(over="ignore", invalid="ignore"):
        summary = summarise(ws, problem, optimised, published_problem, published, tendons)
    bad = non_finite_keys(summary)
    if bad:  # a design of infinities is no design: say so before any directory exists
        raise ModelError(
            f"config {config.name}: the optimised design is not finite ({', '.join(bad[:3])}): "
            "a stiffness, radius or bound far outside any leg's range?"
        )

    run = RunDir.create(out_root, config.name, "optimize", command)
    try:
        run.write("config.toml", dump_toml(config))
        run.write("esb.toml", esb_toml(config, optimised.design, run.path.name))
        write_workspace(run, ws, problem, optimised.design, published_problem, published.design)
        figures = write_figures(run, ws, problem, optimised.design, config.name)
        summary["figures"] = figures
        run.write_json("summary.json", summary)
        run.finish("completed")
    except OSError as e:  # a full disk: the run says so, in summary.json too
        raise run.fail_writing(e) from None
    except BaseException as e:
        run.finish("failed", f"writing the run failed: {type(e).__name__}: {e}")
        raise
    return OptimizeOutcome(run, summary, optimised, published, tendons)


def non_finite_keys(value, path: str = "") -> list[str]:
    """Where a JSON-like value holds NaN or ±inf (dotted paths)."""
    if isinstance(value, float):
        return [] if math.isfinite(value) else [path or "value"]
    if isinstance(value, dict):
        return [
            k for key, v in value.items() for k in non_finite_keys(v, f"{path}.{key}".lstrip("."))
        ]
    if isinstance(value, list | tuple):
        return [k for i, v in enumerate(value) for k in non_finite_keys(v, f"{path}[{i}]")]
    return []


def esb_toml(config: Config, design: Design, run_name: str) -> str:
    """The designed [esb.*] tables in the form the simulate configs use."""
    tables = {}
    for name, row in design.topology.items():
        esb = config.esb[name]
        tables[name] = {
            "description": esb.description,
            "topology_m_per_rad": [round(r, 9) for r in row],
            "stiffness_N_per_m": round(design.stiffness_N_per_m[name], 3),
            "pretension_range_m": list(esb.pretension_range_m),
            "design_pretension_m": round(design.pretension_m[name], 9),
        }
    header = (
        f"# ESB design by `eleg optimize` ({run_name}), config {config.name}.\n"
        f"# Use it with: eleg simulate --config {config.name} --esb <this file>\n"
    )
    return header + tomli_w.dumps({"esb": tables})


def write_workspace(run, ws, problem, design, published_problem, published_design) -> None:
    tau = problem.esb_torques(design)
    tau_pub = published_problem.esb_torques(published_design)
    cols = {names.q(j): ws.q_rad[:, i] for i, j in enumerate(names.JOINTS)}
    cols["cop_x_m"] = ws.cop_x_m
    for i, j in enumerate(names.JOINTS):
        cols[f"minus_g_{j}_Nm"] = -ws.gravity_Nm[:, i]
        cols[f"tau_esb_{j}_Nm"] = tau[:, i]
        cols[f"residual_{j}_Nm"] = ws.gravity_Nm[:, i] + tau[:, i]
        cols[f"tau_esb_published_{j}_Nm"] = tau_pub[:, i]
        cols[f"residual_published_{j}_Nm"] = ws.gravity_Nm[:, i] + tau_pub[:, i]
    write_atomic(run.path / "workspace.parquet", pd.DataFrame(cols).to_parquet(index=False))


def write_figures(run, ws, problem, design, name) -> list[str]:
    figs = run.path / "figures"
    tau = problem.esb_torques(design)
    names = save_figure(
        torque_landscapes(
            ws.q_rad, -ws.gravity_Nm, tau, f"{name}: optimised ESB torque landscapes"
        ),
        figs,
        "torque_landscapes",
    )
    names += save_figure(
        workspace_figure(
            ws.grid_q1_rad,
            ws.grid_q2_rad,
            ws.grid_cop_x_m,
            ws.support_m,
            ws.q_rad,
            f"{name}: workspace (grid {len(ws.grid_q1_rad)}×{len(ws.grid_q2_rad)})",
        ),
        figs,
        "workspace",
    )
    return [f"figures/{n}" for n in names]


def _design_dict(design: Design) -> dict:
    return {
        name: {
            "topology_m_per_rad": list(design.topology[name]),
            "stiffness_N_per_m": design.stiffness_N_per_m[name],
            "pretension_m": design.pretension_m[name],
        }
        for name in design.topology
    }


def summarise(ws, problem, optimised, published_problem, published, tendons) -> dict:
    def solver(r: DesignResult) -> dict:
        return {
            "iterations": r.iterations,
            "starts": r.starts,
            "starts_at_best": r.starts_at_best,
            "success": r.success,
            "message": r.message,
            "on_bound": r.on_bound,
        }

    return {
        "poses": int(len(ws.q_rad)),
        "support_polygon_m": list(ws.support_m),
        "chosen": {t.name: list(t.topology_m_per_rad) for t in tendons},
        "optimised": {
            "parameters": _design_dict(optimised.design),
            "objective": optimised.cost,
            "residual": residual_statistics(problem.residuals(optimised.design)),
            "solver": solver(optimised),
        },
        "published": {
            "parameters": _design_dict(published.design),
            "objective": published.cost,
            "residual": residual_statistics(published_problem.residuals(published.design)),
            "solver": solver(published),
        },
        "without_esb": {
            "objective": problem.cost_of_residuals(ws.gravity_Nm),
            "residual": residual_statistics(ws.gravity_Nm),
        },
    }
