"""`eleg optimize`: design the energy storage tendons over the leg's workspace."""

import json
import sys
from typing import TYPE_CHECKING

import click

from eleg_cli import names
from eleg_cli.cli.errors import CliError
from eleg_cli.cli.options import config_options, output_options
from eleg_cli.errors import ElegError

if TYPE_CHECKING:  # the command imports its pipeline when it runs: `eleg --help` stays quick
    from eleg_cli.pipelines.optimize import OptimizeOutcome


@click.command()
@config_options("optimize.grid_step_rad=0.025")
@output_options("Print summary.json as one JSON object.")
def optimize(config_name, config_dirs, overrides, out_root, as_json):
    """Choose tendon stiffness, pretension (and the bi tendon's knee radius) so that the static
    ESB torques cancel gravity over the workspace; writes esb.toml for `eleg simulate --esb`.

    \b
    Examples:
      eleg optimize --config mono
      eleg optimize --config bi --json
      eleg optimize --config bi --set optimize.ankle_radius_m=0.06 \
        --set optimize.grid_step_rad=0.025
      eleg simulate --config bi --esb runs/<optimize run>/esb.toml
    """
    try:
        from eleg_cli.config.loader import (
            load_config,
        )  # here: pydantic and the schema cost 40 ms of --help

        config, _ = load_config(config_name, overrides, search=config_dirs)
        from eleg_cli.pipelines.optimize import run_optimize

        outcome = run_optimize(config, out_root, sys.argv)
    except ElegError as e:
        raise CliError(e) from None
    if as_json:
        click.echo(json.dumps({"run_dir": str(outcome.run.path), **outcome.summary}))
    else:
        click.echo(format_table(outcome))


def format_table(outcome: "OptimizeOutcome") -> str:
    """The paper's Table 2: optimised parameters beside the config's (published) ones."""
    s = outcome.summary
    opt, pub = s["optimised"]["parameters"], s["published"]["parameters"]
    lines = [
        f"run  {outcome.run.path}  ({s['poses']} poses)",
        "",
        f"{'tendon':<7} {'parameter':<22} {'optimised':>12} {'published':>12}",
    ]
    joints = names.JOINTS
    for t in outcome.tendons:
        free = set(t.free_joints)
        for j, r in enumerate(opt[t.name]["topology_m_per_rad"]):
            if r == 0.0:
                continue
            mark = "" if j in free else "*"
            pr = pub[t.name]["topology_m_per_rad"][j]
            lines.append(
                f"{t.name:<7} {'t ' + joints[j] + ' [m/rad]':<22} "
                f"{r:>11.5f}{mark or ' '} {pr:>11.5f}{mark or ' '}"
            )
        lines.append(
            f"{t.name:<7} {'stiffness [N/m]':<22} {opt[t.name]['stiffness_N_per_m']:>12.0f}"
            f" {pub[t.name]['stiffness_N_per_m']:>12.0f}"
        )
        lines.append(
            f"{t.name:<7} {'pretension [m]':<22} {opt[t.name]['pretension_m']:>12.5f}"
            f" {pub[t.name]['pretension_m']:>12.5f}"
        )
    lines.append(
        f"{'':<7} {'objective':<22} {s['optimised']['objective']:>12.1f}"
        f" {s['published']['objective']:>12.1f}"
    )
    for key, label in (("rms_Nm", "residual RMS"), ("max_Nm", "residual max")):
        for i, j in enumerate(joints[:2]):
            lines.append(
                f"{'':<7} {f'{label} {j} [N m]':<22} "
                f"{s['optimised']['residual'][key][i]:>12.2f} "
                f"{s['published']['residual'][key][i]:>12.2f}"
                f"   (no ESB {s['without_esb']['residual'][key][i]:.2f})"
            )
    solver = s["optimised"]["solver"]
    lines += [
        "",
        "* chosen radius, not optimised; t: signed pulley radius (row of T); "
        "published: the config's design with its best pretension",
        f"solver: {solver['starts_at_best']}/{solver['starts']} starts reached the best "
        f"objective; {solver['message']}",
        "on a bound: " + (", ".join(solver["on_bound"]) or "none"),
        f"esb.toml: {outcome.run.path / 'esb.toml'}",
    ]
    return "\n".join(lines)
