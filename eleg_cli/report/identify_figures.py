"""`eleg identify`'s figure: each compared signal measured, replayed with the run's config and
replayed with the fitted plant, over the fitted window."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend
import numpy as np  # noqa: E402


def measured_vs_replayed(
    t_s: np.ndarray,
    signals: list[str],
    measured: np.ndarray,
    before: np.ndarray,
    after: np.ndarray,
    title: str,
):
    """One panel per signal (rows of the (signals, samples) arrays); returns the figure."""
    n = len(signals)
    cols = 3
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.3 * rows), sharex=True)
    axes = np.atleast_1d(axes).ravel()
    for k, name in enumerate(signals):
        ax = axes[k]
        ax.plot(t_s, measured[k], color="black", lw=1.0, label="measured")
        ax.plot(t_s, before[k], color="tab:orange", lw=0.8, label="run's config")
        ax.plot(t_s, after[k], color="tab:blue", lw=0.8, ls="--", label="fitted plant")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=8)
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[max(n - cols, 0) : n]:
        ax.set_xlabel("t [s]", fontsize=8)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.set_layout_engine("constrained")
    return fig
