"""Figures of the ESB design: torque landscapes over (q1, q2) (the paper's Fig. 10) and the
optimisation workspace with its CoP-feasible region."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from eleg_cli import names

JOINT_COLOURS = {"ankle": "tab:green", "knee": "tab:red"}


def torque_landscapes(q_rad, minus_gravity_Nm, esb_torque_Nm, title: str):
    """ESB torque (coloured) against −G (grey) over the workspace, ankle and knee."""
    fig = plt.figure(figsize=(11, 4.8))
    q1, q2 = np.degrees(q_rad[:, 0]), np.degrees(q_rad[:, 1])
    for i, joint in enumerate(names.ESB_SLOTS):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.plot_trisurf(q1, q2, minus_gravity_Nm[:, i], color="0.6", alpha=0.55, linewidth=0)
        ax.plot_trisurf(
            q1, q2, esb_torque_Nm[:, i], color=JOINT_COLOURS[joint], alpha=0.75, linewidth=0
        )
        ax.set_xlabel("ankle q1 [deg]")
        ax.set_ylabel("knee q2 [deg]")
        ax.set_zlabel(f"{joint} torque [N m]")
        ax.set_title(f"{joint}: ESB torque vs −G")
        ax.plot([], [], color=JOINT_COLOURS[joint], lw=6, label="ESB torque τ_esb")
        ax.plot([], [], color="0.6", lw=6, label="gravity load −G")
        ax.legend(loc="upper left", fontsize=8)
        ax.view_init(elev=22, azim=-125)
    fig.suptitle(title)
    fig.tight_layout()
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
