"""`eleg analyze`: energy, torque and power-flow tables of runs, printed and saved."""

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import click

from eleg_cli import names
from eleg_cli.cli.errors import CliError, for_terminal
from eleg_cli.cli.options import window
from eleg_cli.errors import ElegError

if TYPE_CHECKING:  # the command imports its pipeline when it runs: `eleg --help` stays quick
    from eleg_cli.pipelines.analyze import RunAnalysis

ENERGY_ROWS = [
    ("energy_consumed_J", "consumed energy [J]"),
    ("energy_consumed_pb_J", "  PB motors [J]"),
    ("energy_consumed_esb_J", "  ESB motors [J]"),
    ("energy_net_J", "net energy [J]"),
    ("peak_power_instantaneous_W", "peak power, instantaneous [W]"),
    ("peak_power_1s_W", "peak power, 1 s average [W]"),
    ("peak_power_5s_W", "peak power, 5 s average [W]"),
    ("mean_power_squat_W", "mean power while squatting [W]"),
]


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--baseline",
    type=click.Path(path_type=Path),
    default=None,
    help="The run the reductions refer to [default: the SEA-only run].",
)
@click.option(
    "--squat-window",
    nargs=2,
    type=float,
    default=(80.0, 120.0),
    show_default=True,
    metavar="START END",
    callback=window,
    help="Window of the mean squatting power (s).",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
def analyze(runs, baseline, squat_window, as_json):
    """Energy summary (the paper's Table 3), torques, power flows and the energy balance of
    each run; writes analysis/*.parquet into every run directory.

    \b
    Examples:
      eleg analyze runs/<sea run> runs/<mono run> runs/<bi run>
      eleg analyze runs/<run> --json
    """
    try:
        from eleg_cli.pipelines.analyze import analyze_runs

        results, base = analyze_runs(list(runs), baseline, tuple(squat_window))
    except ElegError as e:
        raise CliError(e) from None
    if as_json:
        click.echo(json.dumps(as_dict(results, base), allow_nan=False))
    else:
        click.echo(for_terminal(format_tables(results, base)))


def as_dict(results: "list[RunAnalysis]", baseline: str) -> dict:
    return {
        "baseline": baseline,
        "runs": {
            r.label: {
                "run_dir": str(r.run.path),
                "incomplete": r.run.incomplete,
                "plant_differs": r.run.plant_differs,
                "energy": r.energy,
                "reduction": r.reduction,
                "torques": r.torques.to_dict(orient="records"),
                "power_flows": r.power_flows.astype(object)
                .where(r.power_flows.notna(), None)
                .to_dict(orient="records"),
                "energy_balance": r.balance.to_dict(orient="records"),
            }
            for r in results
        },
    }


def _cell(value, reduction=None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    text = f"{value:.1f}"
    if reduction is not None:
        text += f" ({-100 * reduction:+.0f}%)"
    return text


def format_tables(results: "list[RunAnalysis]", baseline: str) -> str:
    width = max(18, *(len(r.label) + 2 for r in results))
    head = f"{'':<32}" + "".join(f"{r.label:>{width}}" for r in results)
    lines = [
        f"note: {r.run.incomplete}; these figures cover only what it recorded"
        for r in results
        if r.run.incomplete
    ]
    lines += [f"note: {r.label}: {r.run.describe_plant()}" for r in results if r.run.plant_differs]
    lines += [f"energy summary (reductions against {baseline})", head]
    for key, label in ENERGY_ROWS:
        cells = []
        for r in results:
            red = r.reduction.get(key) if r.label != baseline else None
            cells.append(_cell(r.energy.get(key), red))
        lines.append(f"{label:<32}" + "".join(f"{c:>{width}}" for c in cells))
    lines += ["", "torques: mean / peak [N m], tracking error RMS [mrad]", head]
    for i, joint in enumerate(names.JOINTS):
        for part, name in (("pb", "SEA"), ("esb", "ESB"), ("net", "net")):
            cells = [
                f"{r.torques.iloc[i][f'{part}_mean_Nm']:+.1f} / "
                f"{r.torques.iloc[i][f'{part}_peak_Nm']:.1f}"
                for r in results
            ]
            lines.append(f"{joint + ' ' + name:<32}" + "".join(f"{c:>{width}}" for c in cells))
        cells = [f"{1e3 * r.torques.iloc[i]['tracking_rms_rad']:.2f}" for r in results]
        lines.append(f"{joint + ' tracking':<32}" + "".join(f"{c:>{width}}" for c in cells))
    flows = [(r.label, row) for r in results for _, row in r.power_flows.iterrows()]
    if flows:
        lines += ["", "tendon power flows [J]"]
        for label, row in flows:
            text = f"{label} {row.tendon} ({row.joints}): net work {row.net_work_J:+.1f}"
            if "moved_J" in row and isinstance(row.moved_J, float) and not math.isnan(row.moved_J):
                text += (
                    f", moved between joints {row.moved_J:.1f} "
                    f"(net/moved = {row.net_to_moved_ratio:.3f})"
                )
            lines.append("  " + text)
    lines += ["", "energy balance: electrical = copper + mechanical; closing error [J]"]
    for r in results:
        err = r.balance["closing_error_J"].abs().max()
        lines.append(
            f"  {r.label}: copper {r.balance['copper_loss_J'].sum():.1f}, mechanical "
            f"{r.balance['mechanical_work_J'].sum():.1f}, max |error| {err:.2e}"
        )
    lines.append("")
    lines.append("tables written to " + ", ".join(str(r.run.path / "analysis") for r in results))
    return "\n".join(lines)
