"""Figures of runs (the paper's Figs. 12, 14–17): profile, tracking, torques, power, tendon work,
cumulative energy, and the difference of two runs of one config. Each returns a Figure."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from eleg_cli import names  # noqa: E402
from eleg_cli.analysis.energy import positive_power_W, sample_period_s  # noqa: E402

JOINTS = names.JOINTS
CONFIG_COLOURS = {"sea": "tab:blue", "mono": "tab:orange", "bi": "tab:green"}
TITLES = {"sea": "SEA-only", "mono": "monoarticulated", "bi": "biarticulated"}
SEA_COLOUR, ESB_COLOUR, NET_COLOUR = "tab:blue", "tab:red", "k"  # the same in every figure
ONE_COLUMN_IN, TWO_COLUMN_IN = 3.5, 7.2  # a journal's column widths
# sized for print: small type, thin lines; SVG keeps its text as text
STYLE = {
    "font.size": 7,
    "axes.titlesize": 8,
    "axes.labelsize": 7,
    "legend.fontsize": 6.5,
    "xtick.labelsize": 6.5,
    "ytick.labelsize": 6.5,
    "lines.linewidth": 0.8,
    "svg.fonttype": "none",
    "pdf.fonttype": 42,
    "text.parse_math": False,  # labels are a user's text: `$\\frac{a}$` is shown, not parsed
}
plt.rcParams.update(STYLE)


def title_of(label: str) -> str:
    """What a figure calls a run: the configuration's descriptive name, or its own label."""
    return TITLES.get(label, label)


def letter(ax, i: int) -> None:
    """The panel letter (a), (b), … in the axes' top-left corner."""
    ax.text(
        0.015,
        0.97,
        f"({chr(ord('a') + i)})",
        transform=ax.transAxes,
        va="top",
        fontweight="bold",
        fontsize=7,
    )


def legend_below(fig, ax, ncol: int = 4) -> None:
    """One legend for the whole figure, under the panels, out of the data's way."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="outside lower center", ncol=ncol, frameon=False)


OTHER_COLOURS = ["tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:red"]
MAX_POINTS = 2000  # per plotted line: about one per pixel column of a 7.2 in panel row at 300 dpi


def colours_for(labels: list[str], configs: list[str]) -> dict[str, str]:
    """One colour per run, the same for a configuration in every figure."""
    out, spare = {}, iter(OTHER_COLOURS * 10)
    for label, config in zip(labels, configs, strict=True):
        out[label] = CONFIG_COLOURS.get(config) or next(spare)
    return out


def cumulative_consumed_energy_J(df: pd.DataFrame) -> np.ndarray:
    """∫ Σ_motors max(P, 0) dt up to each sample."""
    return sample_period_s(df) * np.cumsum(positive_power_W(df))


def _thin(df: pd.DataFrame) -> pd.DataFrame:
    step = max(1, len(df) // MAX_POINTS)
    return df.iloc[::step]


def profile_figure(df: pd.DataFrame, title: str):
    """Joint references over time and the hip path (Fig. 12)."""
    d = _thin(df)
    fig, (ax, ax_hip) = plt.subplots(
        1,
        2,
        figsize=(TWO_COLUMN_IN, 2.6),
        gridspec_kw={"width_ratios": [2.2, 1]},
        layout="constrained",
    )
    for j, c in zip(JOINTS, ("tab:green", "tab:red", "tab:blue"), strict=True):
        ax.plot(d[names.TIME], np.degrees(d[names.q_ref(j)]), color=c, label=f"{j} q_ref")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint reference [deg]")
    ax.set_title("joint references")
    ax.legend()
    ax.grid(alpha=0.3)
    ax_hip.plot(
        d[names.HIP_REF[0]] * 100, d[names.HIP_REF[1]] * 100, color="k", lw=1, label="hip path"
    )
    ax_hip.set_xlabel("hip x relative to the ankle [cm]")
    ax_hip.set_ylabel("hip y [cm]")
    ax_hip.set_aspect("equal", adjustable="datalim")
    ax_hip.set_title("hip path")
    ax_hip.legend()
    ax_hip.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def _joint_grid(runs: dict[str, pd.DataFrame], height: float, draw, ylabel: str):
    """Columns = runs, rows = joints, one y-range per row (the point is the comparison);
    draw(ax, thinned samples, run label, joint). Panels lettered across rows."""
    fig, axes = plt.subplots(
        3,
        len(runs),
        figsize=(TWO_COLUMN_IN, height),
        sharex=True,
        sharey="row",
        squeeze=False,
        layout="constrained",
    )
    for col, (label, df) in enumerate(runs.items()):
        d = _thin(df)
        for row, j in enumerate(JOINTS):
            ax = axes[row, col]
            draw(ax, d, label, j)
            ax.grid(alpha=0.3)
            letter(ax, row * len(runs) + col)
        axes[0, col].set_title(title_of(label))
        axes[-1, col].set_xlabel("time [s]")
    for row, j in enumerate(JOINTS):
        axes[row, 0].set_ylabel(ylabel.format(joint=j))
    return fig, axes


def tracking_figure(runs: dict[str, pd.DataFrame], colours: dict[str, str]):
    """Per configuration (columns): tracking error q_ref − q per joint over time."""

    def draw(ax, d, label, j):
        err = (d[names.q_ref(j)] - d[names.q(j)]) * 1e3
        ax.plot(d[names.TIME], err, color=colours[label], lw=0.6)

    fig, _ = _joint_grid(runs, 5.0, draw, "{joint}: q_ref − q [mrad]")
    return fig


def torque_figure(runs: dict[str, pd.DataFrame], colours: dict[str, str]):
    """Per configuration (columns) and joint (rows): SEA, ESB and net torque (Fig. 14a–i)."""

    def draw(ax, d, label, j):
        t = d[names.TIME]
        ax.plot(t, d[names.tau_net(j)], color=NET_COLOUR, lw=1.0, label="net (SEA + ESB)")
        ax.plot(t, d[names.tau_pb(j)], color=SEA_COLOUR, lw=0.7, label="SEA (power branch)")
        if names.tau_esb_total(j) in d.columns and d[names.tau_esb_total(j)].any():
            ax.plot(t, d[names.tau_esb_total(j)], color=ESB_COLOUR, lw=0.7, label="ESB (tendons)")

    fig, axes = _joint_grid(runs, 5.6, draw, "{joint} torque [N m]")
    legend_below(fig, max(axes[0], key=lambda ax: len(ax.get_lines())), ncol=3)
    return fig


def _windows(avg: pd.DataFrame, column: str) -> tuple[np.ndarray, np.ndarray]:
    """A step line over whole averaging windows: the last one drawn to its end too."""
    x = np.append(avg["t_start_s"].to_numpy(), avg["t_end_s"].to_numpy()[-1:])
    y = avg[column].to_numpy()
    return x, np.append(y, y[-1:])


def power_figure(
    runs: dict[str, pd.DataFrame], averages: dict[str, pd.DataFrame], colours: dict[str, str]
):
    """Per configuration: electrical power of the PB motors, the ESB motors and in total
    (Σ max(P, 0)), each with the 5 s averages of positive power as thick dashed steps
    (Fig. 14j–l); one y-range per row."""
    fig, axes = plt.subplots(
        3,
        len(runs),
        figsize=(TWO_COLUMN_IN, 4.8),
        sharex=True,
        sharey="row",
        squeeze=False,
        layout="constrained",
    )
    rows = (
        ("pb", "PB power [W]", SEA_COLOUR),
        ("esb", "ESB power [W]", ESB_COLOUR),
        ("total", "total positive power [W]", NET_COLOUR),
    )
    for col, (label, df) in enumerate(runs.items()):
        d = _thin(df)
        avg = averages[label]
        for row, (branch, ylabel, colour) in enumerate(rows):
            ax = axes[row, col]
            if branch == "total":
                power, average = d[names.POWER_POSITIVE], "power_positive_W"
            else:
                cols = [
                    names.power(b, slot) for b, slot in names.motors(names.ESB_SLOTS) if b == branch
                ]
                cols = [c for c in cols if c in df.columns]
                power, average = (d[cols].sum(axis=1) if cols else None), f"power_{branch}_W"
            if power is None:
                ax.text(0.5, 0.5, "no ESB", transform=ax.transAxes, ha="center", color="0.5")
            else:
                ax.plot(d[names.TIME], power, color=colour, lw=0.5, label="power (Σ motors)")
                ax.step(
                    *_windows(avg, average),
                    where="post",
                    color="k",
                    lw=1.6,
                    ls="--",
                    label="5 s average of positive power",
                )
            ax.grid(alpha=0.3)
            letter(ax, row * len(runs) + col)
            if col == 0:
                ax.set_ylabel(ylabel)
        axes[0, col].set_title(title_of(label))
        axes[-1, col].set_xlabel("time [s]")
    legend_below(fig, axes[0, 0], ncol=2)
    return fig


def pretension_figure(runs: dict[str, pd.DataFrame]):
    """Per configuration with tendons (columns) and ESB (rows): the pretension p (slider) and
    the gradient-descent controller's reference p_ref over time, or None if no run has one."""
    slots = [e for e in names.ESB_SLOTS if any(names.pretension(e) in d for d in runs.values())]
    with_esb = {k: d for k, d in runs.items() if any(names.pretension(e) in d for e in slots)}
    if not with_esb:
        return None
    fig, axes = plt.subplots(
        len(slots),
        len(with_esb),
        figsize=(TWO_COLUMN_IN, 1.6 * len(slots) + 0.8),
        sharex=True,
        sharey="row",
        squeeze=False,
        layout="constrained",
    )
    for col, (label, df) in enumerate(with_esb.items()):
        d = _thin(df)
        for row, e in enumerate(slots):
            ax = axes[row, col]
            if names.pretension(e) in d:
                ax.plot(d[names.TIME], 1e3 * d[names.pretension(e)], color=ESB_COLOUR, label="p")
                ax.plot(
                    d[names.TIME],
                    1e3 * d[names.pretension_ref(e)],
                    color="k",
                    ls="--",
                    lw=0.7,
                    label="p_ref",
                )
            ax.grid(alpha=0.3)
            letter(ax, row * len(with_esb) + col)
            if col == 0:
                ax.set_ylabel(f"{e} ESB pretension [mm]")
        axes[0, col].set_title(title_of(label))
        axes[-1, col].set_xlabel("time [s]")
    legend_below(fig, axes[0, 0], ncol=2)
    return fig


def tendon_work_figure(
    flows: pd.DataFrame, tendon: str, joints: list[str], label: str, colour: str
):
    """Work a tendon does on each spanned joint and its net work over time (Figs. 15/16)."""
    d = _thin(flows)
    fig, ax = plt.subplots(figsize=(ONE_COLUMN_IN, 2.6), layout="constrained")
    for j, ls in zip(joints, ("-", "--"), strict=False):
        ax.plot(
            d[names.TIME], d[f"work_{tendon}_on_{j}_J"], color=colour, ls=ls, label=f"on the {j}"
        )
    ax.plot(d[names.TIME], d[f"work_{tendon}_net_J"], color="k", lw=2, label="net work")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("cumulative work [J]")
    ax.set_title(f"{title_of(label)}: work of the {'-'.join(joints)} tendon")
    ax.legend()
    ax.grid(alpha=0.3)
    return fig


def cumulative_energy_figure(runs: dict[str, pd.DataFrame], colours: dict[str, str]):
    """Cumulative consumed electrical energy per configuration."""
    fig, ax = plt.subplots(figsize=(ONE_COLUMN_IN, 2.6), layout="constrained")
    for label, df in runs.items():
        energy = cumulative_consumed_energy_J(df)
        step = max(1, len(df) // MAX_POINTS)
        ax.plot(
            df[names.TIME].to_numpy()[::step],
            energy[::step],
            color=colours[label],
            lw=1.4,
            label=f"{title_of(label)}: {energy[-1]:.0f} J",
        )
    ax.set_xlabel("time [s]")
    ax.set_ylabel("consumed electrical energy [J]")
    ax.legend(loc="upper left", frameon=False)
    ax.grid(alpha=0.3)
    return fig


def difference_figure(a: pd.DataFrame, b: pd.DataFrame, label_a: str, label_b: str):
    """Two runs of one config (e.g. simulation and hardware): differences b − a over time in
    tracking error, SEA torque and cumulative consumed energy."""
    n = min(len(a), len(b))
    a, b = a.iloc[:n].reset_index(drop=True), b.iloc[:n].reset_index(drop=True)
    step = max(1, n // MAX_POINTS)
    t = a[names.TIME].to_numpy()[::step]
    fig, axes = plt.subplots(3, 1, figsize=(TWO_COLUMN_IN, 5.4), sharex=True, layout="constrained")
    for j, c in zip(JOINTS, ("tab:green", "tab:red", "tab:blue"), strict=True):
        err_a = a[names.q_ref(j)] - a[names.q(j)]
        err_b = b[names.q_ref(j)] - b[names.q(j)]
        axes[0].plot(t, 1e3 * (err_b - err_a).to_numpy()[::step], color=c, lw=0.8, label=j)
        axes[1].plot(
            t,
            (b[names.tau_pb(j)] - a[names.tau_pb(j)]).to_numpy()[::step],
            color=c,
            lw=0.8,
            label=j,
        )
    for df, name, ls in ((a, label_a, "-"), (b, label_b, "--")):
        energy = cumulative_consumed_energy_J(df)
        axes[2].plot(t, energy[::step], color="k", ls=ls, label=f"{name}: {energy[-1]:.0f} J")
    axes[0].set_ylabel("Δ tracking error [mrad]")
    axes[1].set_ylabel("Δ SEA torque [N m]")
    axes[2].set_ylabel("consumed energy [J]")
    axes[2].set_xlabel("time [s]")
    axes[0].set_title(f"{label_b} − {label_a}")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    return fig


def _average_line(ax, avg: pd.DataFrame, column: str, ls: str, label: str) -> None:
    """A 5 s average as the paper draws it: thick black steps over whole windows."""
    ax.step(
        *_windows(avg, column),
        where="post",
        color="k",
        lw=2.0,
        ls=ls,
        label=f"{label}: 5 s average",
    )


def sim_vs_experiment_figure(
    sim: pd.DataFrame,
    exp: pd.DataFrame,
    averages: tuple[pd.DataFrame, pd.DataFrame],
    labels: tuple[str, str],
    title: str,
):
    """The paper's Fig. 17: one config simulated (solid) and run on the leg (dashed) — knee and
    ankle tracking, SEA and ESB torques, PB and total electrical power with their 5 s averages,
    and the ESB pretension (slider position and its reference)."""
    n = min(len(sim), len(exp))
    runs = (_thin(sim.iloc[:n]), _thin(exp.iloc[:n]))
    styles = ({"ls": "-", "lw": 0.8}, {"ls": "--", "lw": 0.8})
    slots = [e for e in names.ESB_SLOTS if names.pretension(e) in sim.columns]
    rows = 5 if slots else 4
    fig, axes = plt.subplots(
        rows,
        2,
        figsize=(TWO_COLUMN_IN, 1.8 * rows),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    for col, j in enumerate(("knee", "ankle")):
        for d, style, label in zip(runs, styles, labels, strict=True):
            t = d[names.TIME]
            axes[0, col].plot(
                t, np.degrees(d[names.q(j)]), color="tab:blue", **style, label=f"{label}: measured"
            )
            axes[1, col].plot(
                t, d[names.tau_pb(j)], color="tab:red", **style, label=f"{label}: SEA"
            )
            if names.tau_esb_total(j) in d.columns:
                axes[1, col].plot(
                    t, d[names.tau_esb_total(j)], color="tab:green", **style, label=f"{label}: ESB"
                )
        axes[0, col].plot(
            runs[0][names.TIME],
            np.degrees(runs[0][names.q_ref(j)]),
            color="k",
            lw=0.6,
            alpha=0.6,
            label="reference",
        )
        axes[0, col].set_title(j)
        axes[0, col].set_ylabel(f"{j} angle [°]")
        axes[1, col].set_ylabel(f"{j} torque [N m]")
    for d, style, label, avg in zip(runs, styles, labels, averages, strict=True):
        t = d[names.TIME]
        pb = [names.power("pb", j) for j in JOINTS]
        axes[2, 0].plot(t, d[pb].sum(axis=1), color="tab:purple", **style, label=label)
        axes[2, 1].plot(t, d[names.POWER_POSITIVE], color="tab:purple", **style, label=label)
        for ax, column in ((axes[2, 0], "power_pb_W"), (axes[2, 1], "power_positive_W")):
            _average_line(ax, avg, column, style["ls"], label)
    axes[2, 0].set_ylabel("PB power [W]")
    axes[2, 1].set_ylabel("total positive power [W]")
    step = max(1, n // MAX_POINTS)
    for full, style, label, avg in zip((sim, exp), styles, labels, averages, strict=True):
        t = full[names.TIME].to_numpy()[:n:step]
        energy = cumulative_consumed_energy_J(full.iloc[:n])
        axes[3, 0].plot(t, energy[::step], color="k", **style, label=f"{label}: {energy[-1]:.0f} J")
        esb = [names.power("esb", e) for e in names.ESB_SLOTS if names.power("esb", e) in full]
        if esb:
            axes[3, 1].plot(
                t,
                full[esb].sum(axis=1).to_numpy()[:n:step],
                color="tab:olive",
                **style,
                label=label,
            )
            _average_line(axes[3, 1], avg, "power_esb_W", style["ls"], label)
    axes[3, 0].set_ylabel("consumed energy [J]")
    axes[3, 1].set_ylabel("ESB power [W]")
    if slots:
        for col, e in enumerate(slots[:2]):
            for d, style, label in zip(runs, styles, labels, strict=True):
                axes[4, col].plot(
                    d[names.TIME],
                    1e3 * d[names.pretension(e)],
                    color="tab:brown",
                    **style,
                    label=f"{label}: slider",
                )
                axes[4, col].plot(
                    d[names.TIME],
                    1e3 * d[names.pretension_ref(e)],
                    color="0.4",
                    lw=0.6,
                    ls=style["ls"],
                    label=f"{label}: reference",
                )
            axes[4, col].set_ylabel(f"{e} ESB pretension [mm]")
    for ax in axes.flat:
        if ax.has_data():
            ax.grid(alpha=0.3)
            ax.legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(f"{title} (Fig. 17)")
    return fig
