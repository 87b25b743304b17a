"""`eleg report`: figures (PNG + SVG) and one self-contained HTML page from run directories."""

import json
import os
import re
import secrets
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from eleg_cli import __version__
from eleg_cli.analysis.power_flows import spanned_joints
from eleg_cli.config.loader import dotted_values
from eleg_cli.pipelines.analyze import RunAnalysis, analyze_runs, profile_samples, run_tendons
from eleg_cli.pipelines.sweep import is_sweep, sweep_table
from eleg_cli.report import figures, sweep_figures
from eleg_cli.report.landscapes import torque_landscapes
from eleg_cli.report.output import Figure, FigureSaver, Section, render_html
from eleg_cli.store.layout import read_text, write_atomic
from eleg_cli.store.recorder import describe_os_error
from eleg_cli.store.rundir import git_revision
from eleg_cli.store.runs import RunError, open_run

ENERGY_COLUMNS = {
    "energy_consumed_J": "consumed [J]",
    "energy_consumed_pb_J": "PB [J]",
    "energy_consumed_esb_J": "ESB [J]",
    "energy_net_J": "net [J]",
    "peak_power_instantaneous_W": "peak inst. [W]",
    "peak_power_1s_W": "peak 1 s [W]",
    "peak_power_5s_W": "peak 5 s [W]",
    "mean_power_squat_W": "squat mean [W]",
}


def file_stem(text: str, taken: set[str]) -> str:
    """A figure's file name from text that holds run labels (any characters): letters, digits,
    `.`, `_` and `-` only, and not one already taken."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("._") or "figure"
    unique, n = stem, 1
    while unique in taken:
        n += 1
        unique = f"{stem}-{n}"
    return unique


@dataclass
class ReportOutcome:
    html: Path
    figures: list[str]


def build_report(paths: list[Path], out_dir: Path) -> ReportOutcome:
    """Report on simulate/run-hardware runs (compared, same profile) and optimize runs."""
    sweeps = [p for p in paths if is_sweep(p)]
    runs = [open_run(p, kind=None) for p in paths if p not in sweeps]
    sim_paths = [r.path for r in runs if r.backend != "optimize"]
    opt_runs = [r for r in runs if r.backend == "optimize"]
    whole = Path(os.path.abspath(out_dir))  # `--out .` has a name too
    staging = whole.with_name(f".{whole.name}.{secrets.token_hex(4)}.partial")
    try:
        if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
            raise RunError(
                f"{out_dir} exists and is not an empty directory: choose a new --out "
                "(a report never overwrites anything)"
            )
        if os.path.islink(out_dir):
            raise RunError(f"--out {out_dir}: is a symbolic link: choose a new directory")
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        staging.mkdir()  # built aside and renamed into place: a report that exists is whole
    except OSError as e:
        raise RunError(f"--out {out_dir}: cannot hold a report ({e.strerror})") from None
    try:
        written = _build(runs, sweeps, sim_paths, opt_runs, staging)
        os.replace(staging, out_dir)  # an empty --out directory is replaced
    except OSError as e:
        shutil.rmtree(staging, ignore_errors=True)
        raise RunError(
            f"--out {out_dir}: writing the report failed: {describe_os_error(e)}"
        ) from None
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return ReportOutcome(out_dir / "report.html", [f"figures/{n}" for n in written])


def _build(runs, sweeps, sim_paths, opt_runs, out_dir: Path) -> list[str]:
    """Every figure and the page into `out_dir`; the figures' file names."""
    fig_dir = out_dir / "figures"
    with FigureSaver(fig_dir) as saver:
        sections, written = _sections(runs, sweeps, sim_paths, opt_runs, saver)
        saver.wait()
    page = render_html("eleg report", sections, fig_dir)
    write_atomic(out_dir / "report.html", page)
    return written


def _sections(runs, sweeps, sim_paths, opt_runs, saver: FigureSaver):
    """The report's sections, each figure handed to `saver` as it is drawn; and the figures'
    file names."""
    sections: list[Section] = []
    written: list[str] = []

    def add(fig, stem: str, caption: str) -> Figure:
        stem = file_stem(stem, {n.rsplit(".", 1)[0] for n in written})
        written.extend(saver.save(fig, stem))
        return Figure(stem, caption)

    if sim_paths:
        results, baseline = analyze_runs(sim_paths, None, (80.0, 120.0), write_tables=False)
        sections += _run_sections(results, baseline, add)
    for path in sweeps:
        sections += _sweep_sections(path, add)
    for run in opt_runs:
        ws = pd.read_parquet(run.path / "workspace.parquet")
        q = ws[["q_ankle_rad", "q_knee_rad", "q_hip_rad"]].to_numpy()
        minus_g = ws[["minus_g_ankle_Nm", "minus_g_knee_Nm"]].to_numpy()
        tau = ws[["tau_esb_ankle_Nm", "tau_esb_knee_Nm"]].to_numpy()
        stem = f"landscapes_{run.path.name}"
        fig = add(
            torque_landscapes(q, minus_g, tau, f"{run.name}: ESB torque vs −G"),
            stem,
            f"Optimised ESB torque landscapes of {run.path.name} (Fig. 10)",
        )
        sections.append(Section(f"ESB design: {run.name}", figures=(fig,)))
    if not sections:
        raise RunError("nothing to report")
    sections.append(provenance_section(runs, sweeps))
    return sections, written


def _run_sections(results: list[RunAnalysis], baseline: str, add) -> list[Section]:
    frames = {r.label: profile_samples(r.run) for r in results}
    configs = [r.run.name for r in results]
    colours = figures.colours_for(list(frames), configs)
    first = results[0]
    sections = [
        Section(
            "Motion profile",
            figures=(
                add(
                    figures.profile_figure(frames[first.label], "motion profile"),
                    "profile",
                    "Joint references over time and the hip path relative to the ankle (Fig. 12)",
                ),
            ),
        )
    ]
    table = energy_table(results, baseline)
    if len(results) == 1:  # nothing to reduce against: the run's own numbers
        table = table.drop(columns=[c for c in table.columns if c.startswith("reduction")])
        text = f"{first.label} alone: compare it with another run to see reductions."
    else:
        text = f"Reductions against {baseline}."
    sections.append(Section("Energy summary", text=text, table=table))
    sections.append(
        Section(
            "Per configuration",
            figures=(
                add(
                    figures.tracking_figure(frames, colours),
                    "tracking",
                    "Joint tracking error (Fig. 14/17)",
                ),
                add(
                    figures.torque_figure(frames, colours),
                    "torques",
                    "Ankle, knee and hip torque split into SEA and ESB contributions (Fig. 14/17)",
                ),
                add(
                    figures.power_figure(frames, {r.label: r.averages for r in results}, colours),
                    "power",
                    "Electrical power per branch; thick dashed: 5 s averages of positive power "
                    "(Fig. 14)",
                ),
                add(
                    figures.cumulative_energy_figure(frames, colours),
                    "cumulative_energy",
                    "Cumulative consumed electrical energy per configuration",
                ),
            )
            + _pretension_figures(frames, add),
        )
    )
    sections.append(
        Section(
            "SEA torque",
            text="Signed mean and peak |τ| of the SEA (power branch) torque per joint [N m].",
            table=sea_torque_table(results),
        )
    )
    for r in results:
        for name, (topology, _) in run_tendons(r.run).items():
            joints = spanned_joints(topology)
            if len(joints) < 2:
                continue
            row = r.power_flows.set_index("tendon").loc[name]
            text = (
                f"{r.label}: the {'-'.join(joints)} tendon's net work is "
                f"{row.net_work_J:+.1f} J while it moves {row.moved_J:.1f} J between the "
                f"joints (net/moved = {row.net_to_moved_ratio:.3f})."
            )
            fig = add(
                figures.tendon_work_figure(r.flow_series, name, joints, r.label, colours[r.label]),
                f"tendon_work_{r.label}_{name}",
                f"Work of the biarticular tendon on ankle and knee and its net work "
                f"(Fig. 15/16), {r.label}",
            )
            sections.append(
                Section(f"Biarticular tendon power flow: {r.label}", text=text, figures=(fig,))
            )
    by_config: dict[str, list[RunAnalysis]] = {}
    for r in results:
        by_config.setdefault(r.run.name, []).append(r)
    for config, group in by_config.items():
        simulated = [r for r in group if r.run.backend == "sim"]
        measured = [r for r in group if r.run.backend != "sim"]
        for a, b in ((a, b) for a in simulated[:1] for b in measured):
            fig = add(
                figures.sim_vs_experiment_figure(
                    frames[a.label],
                    frames[b.label],
                    (a.averages, b.averages),
                    ("simulation", b.run.backend),
                    f"{config}: {a.label} against {b.label}",
                ),
                f"sim_vs_experiment_{a.label}_{b.label}",
                f"{config}: simulation (solid) against the {b.run.backend} run (dashed): "
                "tracking, torques, PB and total power with 5 s averages, pretension (Fig. 17)",
            )
            sections.append(Section(f"Simulation vs experiment: {config}", figures=(fig,)))
        for a, b in zip(group, group[1:], strict=False):
            stem = f"difference_{a.label}_{b.label}"
            fig = add(
                figures.difference_figure(
                    frames[a.label],
                    frames[b.label],
                    f"{a.label} ({a.run.backend})",
                    f"{b.label} ({b.run.backend})",
                ),
                stem,
                f"Two runs of {config}: differences in tracking, torques and energy",
            )
            sections.append(Section(f"Comparison of two {config} runs", figures=(fig,)))
    return sections


def _pretension_figures(frames: dict[str, pd.DataFrame], add) -> tuple[Figure, ...]:
    fig = figures.pretension_figure(frames)
    if fig is None:
        return ()
    caption = "ESB pretension p (slider) and its gradient-descent reference p_ref (Fig. 14/17)"
    return (add(fig, "pretension", caption),)


def sea_torque_table(results: list[RunAnalysis]) -> pd.DataFrame:
    """Per run: mean and peak SEA torque of each joint (the paper's knee 35/55 → 0/5 N m)."""
    rows = {}
    for r in results:
        t = r.torques.set_index("joint")
        rows[figures.title_of(r.label)] = {
            f"{j} {stat}": float(t.loc[j, f"pb_{stat}_Nm"])
            for j in ("ankle", "knee", "hip")
            for stat in ("mean", "peak")
        }
    return pd.DataFrame(rows).T


def energy_table(results: list[RunAnalysis], baseline: str) -> pd.DataFrame:
    """The paper's Table 3: energies and powers per run, with reductions against the baseline."""
    rows = {}
    for r in results:
        row = {ENERGY_COLUMNS[k]: r.energy.get(k) for k in ENERGY_COLUMNS}
        red = r.reduction.get("energy_consumed_J")
        row["reduction of consumed [%]"] = None if red is None else 100 * red
        row["reduction of peak 1 s [%]"] = (
            None
            if r.reduction.get("peak_power_1s_W") is None
            else 100 * r.reduction["peak_power_1s_W"]
        )
        rows[r.label] = row
    return pd.DataFrame(rows).T.astype(float).replace({np.nan: None})


GAIN = "control.pretension.gain"


def _sweep_sections(path: Path, add) -> list[Section]:
    """The best points and the energy over the swept keys (Fig. 13 for the gain)."""
    df, keys = sweep_table(path)
    title = path.name
    numeric = [k for k in keys if pd.api.types.is_numeric_dtype(df[k])]
    made = []
    if len(keys) == 1 and numeric:
        what = "Fig. 13: " if keys[0] == GAIN else ""
        made.append(
            add(
                sweep_figures.line_figure(df, keys[0], title),
                f"sweep_{path.name}",
                f"{what}consumed electrical energy over {keys[0]} per configuration; the star "
                "marks the least, crosses mark failed points",
            )
        )
    elif len(keys) == 2 and len(numeric) == 2:
        made.append(
            add(
                sweep_figures.heatmap_figure(df, keys[0], keys[1], title),
                f"sweep_{path.name}",
                f"Consumed electrical energy over {keys[0]} and {keys[1]}; the star marks the "
                "least, blank cells failed",
            )
        )
    ok = sweep_figures.completed(df)
    best = (
        ok.loc[ok.groupby("config", sort=False)[sweep_figures.OBJECTIVE].idxmin()]
        if len(ok)
        else ok
    )
    table = best.set_index("config")[["point", *keys, sweep_figures.OBJECTIVE]]
    counts = df.groupby("config", sort=False)["status"].value_counts().unstack(fill_value=0)
    done = {c: int(r.get("completed", 0)) for c, r in counts.iterrows()}
    text = "; ".join(
        f"{c}: {done[c]} completed, {int(r.sum()) - done[c]} failed" for c, r in counts.iterrows()
    )
    return [Section(f"Sweep {path.name}: best points", text=text, table=table, figures=tuple(made))]


def config_differences(runs: list) -> pd.DataFrame | None:
    """The config keys whose values differ between the runs (one column per run), or None."""
    if len(runs) < 2:
        return None
    flats = [dotted_values(r.config) for r in runs]
    keys = sorted({k for f in flats for k in f})
    differ = [k for k in keys if len({repr(f.get(k)) for f in flats}) > 1 and k != "name"]
    if not differ:
        return None
    return pd.DataFrame(
        {
            r.path.name: [str(f.get(k, "—")) for k in differ]
            for r, f in zip(runs, flats, strict=True)
        },
        index=differ,
    )


def _provenance_row(m: dict, label: str | None, plant: str | None = None) -> dict:
    return {
        "label": label,
        "backend": m.get("backend"),
        "plant": plant or "-",
        "status": m.get("status"),
        "eleg": m.get("eleg_version"),
        "git revision": m.get("git_revision"),
        "started (UTC)": m.get("started_utc"),
        "ended (UTC)": m.get("ended_utc"),
        "command": " ".join(map(str, m.get("command") or [])),
    }


def provenance_section(runs: list, sweeps: list[Path]) -> Section:
    """Which runs, written by which eleg (version, git revision), when, by which command, on a
    plant that differed from its config or not; and how the compared runs' configs differ."""
    rows = {
        str(r.path): _provenance_row(
            r.metadata, r.metadata.get("label") or r.name, r.describe_plant()
        )
        for r in runs
    }
    for path in sweeps:
        m = json.loads(read_text(path / "metadata.json"))
        rows[str(path)] = _provenance_row(m, m.get("name"))
    text = (
        f"Generated {datetime.now(UTC).isoformat(timespec='seconds')} by eleg {__version__} "
        f"(git {git_revision()})."
    )
    sections_table = pd.DataFrame(rows).T
    diff = config_differences([r for r in runs if r.backend != "optimize"])
    if diff is not None:
        text += " The compared runs' configs differ in the keys of the second table."
    return Section("Provenance", text=text, table=sections_table, extra_table=diff)
