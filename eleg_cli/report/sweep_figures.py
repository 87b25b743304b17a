"""Figures of a sweep: consumed energy over one swept key per configuration (the paper's
Fig. 13 when the key is the pretension gain), heat maps over two keys. The best completed
point of each configuration is marked."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from eleg_cli.report.figures import CONFIG_COLOURS, OTHER_COLOURS  # noqa: E402

OBJECTIVE = "energy_consumed_J"
LABEL = "consumed electrical energy [J]"


def _colour(config: str, i: int) -> str:
    return CONFIG_COLOURS.get(config) or OTHER_COLOURS[i % len(OTHER_COLOURS)]


def _wants_log(values: np.ndarray) -> bool:
    """A log axis for positive values spanning two decades or more (gains, stiffness ratios)."""
    v = values[np.isfinite(values)]
    return v.size > 1 and v.min() > 0 and v.max() / v.min() >= 100


def completed(df: pd.DataFrame) -> pd.DataFrame:
    return df[(df["status"] == "completed") & df[OBJECTIVE].notna()]


def line_figure(df: pd.DataFrame, key: str, title: str):
    """Consumed energy over `key`, one line per configuration, the best marked (Fig. 13);
    failed points as crosses on the lower edge."""
    fig, ax = plt.subplots(figsize=(7.2, 4.0), layout="constrained")
    for i, (config, group) in enumerate(df.groupby("config", sort=False)):
        ok = completed(group).sort_values(key)
        colour = _colour(config, i)
        ax.plot(ok[key], ok[OBJECTIVE], "o-", ms=3, color=colour, label=config)
        if len(ok):
            best = ok.loc[ok[OBJECTIVE].idxmin()]
            ax.plot(best[key], best[OBJECTIVE], "*", ms=14, color=colour, mec="k", zorder=5)
            ax.annotate(
                f"{best[key]:.3g}: {best[OBJECTIVE]:.0f} J",
                (best[key], best[OBJECTIVE]),
                textcoords="offset points",
                xytext=(6, -14),
                fontsize=8,
                color=colour,
            )
        bad = group[group["status"] != "completed"]
        if len(bad):
            ax.plot(
                bad[key],
                np.zeros(len(bad)),
                "x",
                color=colour,
                transform=ax.get_xaxis_transform(),
                clip_on=False,
                label=f"{config}: failed ({len(bad)})",
            )
    if _wants_log(df[key].to_numpy(dtype=float)):
        ax.set_xscale("log")
    ax.set_xlabel(key)
    ax.set_ylabel(LABEL)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def heatmap_figure(df: pd.DataFrame, x_key: str, y_key: str, title: str):
    """Consumed energy over two swept keys, one panel per configuration, the best marked;
    failed points blank."""
    configs = list(dict.fromkeys(df["config"]))
    fig, axes = plt.subplots(
        1,
        len(configs),
        figsize=(3.6 * len(configs) + 1.0, 3.4),
        layout="constrained",
        squeeze=False,
    )
    ok = completed(df)
    vmin, vmax = (ok[OBJECTIVE].min(), ok[OBJECTIVE].max()) if len(ok) else (0.0, 1.0)
    xs = np.sort(df[x_key].unique())
    ys = np.sort(df[y_key].unique())
    image = None
    for ax, config in zip(axes[0], configs, strict=True):
        grid = (
            ok[ok["config"] == config]
            .pivot_table(index=y_key, columns=x_key, values=OBJECTIVE, aggfunc="first")
            .reindex(index=ys, columns=xs)
        )
        image = ax.imshow(
            grid.to_numpy(dtype=float),
            origin="lower",
            aspect="auto",
            cmap="viridis",
            vmin=vmin,
            vmax=vmax,
        )
        ax.set_xticks(range(len(xs)), [f"{v:.3g}" for v in xs], rotation=45, fontsize=7)
        ax.set_yticks(range(len(ys)), [f"{v:.3g}" for v in ys], fontsize=7)
        ax.set_xlabel(x_key, fontsize=8)
        ax.set_title(config)
        mine = ok[ok["config"] == config]
        if len(mine):
            best = mine.loc[mine[OBJECTIVE].idxmin()]
            ax.plot(
                np.searchsorted(xs, best[x_key]),
                np.searchsorted(ys, best[y_key]),
                "*",
                ms=14,
                color="w",
                mec="k",
            )
    axes[0][0].set_ylabel(y_key, fontsize=8)
    fig.colorbar(image, ax=axes[0].tolist(), label=LABEL)
    fig.suptitle(title)
    return fig
