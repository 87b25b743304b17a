"""Figures of the ESB design: torque landscapes over (q1, q2) (the paper's Fig. 10) and the
optimisation workspace with its CoP-feasible region."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from eleg_cli import names  # noqa: E402
from eleg_cli.report.figures import TWO_COLUMN_IN  # noqa: E402  (and the print style)

JOINT_COLOURS = {"ankle": "tab:green", "knee": "tab:red"}


def torque_landscapes(q_rad, minus_gravity_Nm, esb_torque_Nm, title: str):
    """ESB torque (coloured) against −G (grey) over the workspace, ankle and knee (Fig. 10):
    two columns wide, four ticks an axis so that labels never collide, panels lettered, one
    legend under both."""
    fig = plt.figure(figsize=(TWO_COLUMN_IN, 3.6))
    q1, q2 = np.degrees(q_rad[:, 0]), np.degrees(q_rad[:, 1])
    for i, joint in enumerate(names.ESB_SLOTS):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.plot_trisurf(q1, q2, minus_gravity_Nm[:, i], color="0.6", alpha=0.55, linewidth=0)
        ax.plot_trisurf(
            q1, q2, esb_torque_Nm[:, i], color=JOINT_COLOURS[joint], alpha=0.75, linewidth=0
        )
        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.set_major_locator(MaxNLocator(4))
        ax.tick_params(pad=0)
        ax.set_xlabel("ankle q1 [°]", labelpad=-2)
        ax.set_ylabel("knee q2 [°]", labelpad=-2)
        ax.set_zlabel(f"{joint} torque [N m]", labelpad=-1)
        ax.set_title(f"({'ab'[i]}) {joint}: ESB torque against −G", pad=0)
        ax.view_init(elev=22, azim=-125)
        ax.set_box_aspect(None, zoom=0.88)  # room for the z label inside the panel
    handles = [
        Patch(color=JOINT_COLOURS["ankle"], label="ankle ESB torque τ_esb"),
        Patch(color=JOINT_COLOURS["knee"], label="knee ESB torque τ_esb"),
        Patch(color="0.6", label="gravity load −G"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, frameon=False)
    fig.suptitle(title, y=0.98)
    fig.subplots_adjust(left=0.0, right=0.97, bottom=0.1, top=0.9, wspace=0.08)
    return fig


def workspace_figure(grid_q1_rad, grid_q2_rad, grid_cop_x_m, support_m, q_rad, title: str):
    """Static CoP over the (q1, q2) grid, the support polygon's edges, and the kept poses."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    Q1, Q2 = np.meshgrid(np.degrees(grid_q1_rad), np.degrees(grid_q2_rad), indexing="ij")
    lim = np.nanmax(np.abs(grid_cop_x_m))
    mesh = ax.pcolormesh(
        Q1,
        Q2,
        grid_cop_x_m * 1000,
        cmap="coolwarm",
        vmin=-lim * 1000,
        vmax=lim * 1000,
        shading="nearest",
    )
    fig.colorbar(mesh, ax=ax, label="static CoP ahead of the ankle [mm]")
    ax.contour(
        Q1,
        Q2,
        grid_cop_x_m,
        levels=sorted(support_m),
        colors="k",
        linewidths=1.5,
        linestyles="solid",
    )
    ax.scatter(
        np.degrees(q_rad[:, 0]),
        np.degrees(q_rad[:, 1]),
        s=5,
        c="k",
        label=f"kept poses ({len(q_rad)}): CoP over the foot",
    )
    ax.set_xlabel("ankle q1 [deg]")
    ax.set_ylabel("knee q2 [deg]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig
