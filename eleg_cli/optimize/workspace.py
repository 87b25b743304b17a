"""The optimisation workspace: static poses on a q1 × q2 grid whose CoP lies over the foot.

MODEL.md 8 / 2.4: q3 = −(q1 + q2) (trunk upright), foot flat with the ankle at x = 0, the leg at
rest; a pose is kept where all joints are inside their limits and the static CoP
−G_ankle/(m g) lies inside the support polygon shrunk by a margin.
"""

from dataclasses import dataclass

import numpy as np

from eleg_cli.model.leg import gravity_force


@dataclass(frozen=True)
class Workspace:
    q_rad: np.ndarray  # (n, 3) joint angles of the kept poses
    gravity_Nm: np.ndarray  # (n, 3) generalized gravity force G on the joints
    cop_x_m: np.ndarray  # (n,) static CoP relative to the ankle
    grid_q1_rad: np.ndarray  # the full grid axes, for landscapes
    grid_q2_rad: np.ndarray
    grid_cop_x_m: np.ndarray  # (n1, n2) static CoP over the whole grid, NaN outside hip limits
    support_m: tuple[float, float]  # CoP interval that was accepted (ankle frame)


class EmptyWorkspace(ValueError):
    """No pose of the grid satisfies the limits and the CoP condition."""


class NoPoseWithinTheHipLimits(EmptyWorkspace):
    """No pose of the grid keeps the trunk upright with the hip inside its limits."""


class FlatWorkspace(EmptyWorkspace):
    """The kept poses lie on one line of the (q1, q2) plane: no surface to design over."""


class WorkspaceTooLarge(ValueError):
    """The grid has more poses than the budget allows (refused before it is built)."""


def build_workspace(
    lp, step_rad: float, cop_margin_m: float, max_poses: int | None = None
) -> Workspace:
    """Every grid pose inside the joint limits whose static CoP lies over the shrunk foot;
    WorkspaceTooLarge, before anything is allocated, if the grid has more than `max_poses`."""
    sizes = [int((lp.q_max[i] - lp.q_min[i] + 1e-9) // step_rad) + 1 for i in (0, 1)]
    if max_poses is not None and sizes[0] * sizes[1] > max_poses:
        raise WorkspaceTooLarge(
            f"a step of {step_rad} rad makes a {sizes[0]}×{sizes[1]} grid, "
            f"{sizes[0] * sizes[1]:.3g} poses, more than the budget of {max_poses:.3g}"
        )
    q1 = np.arange(lp.q_min[0], lp.q_max[0] + 1e-9, step_rad)
    q2 = np.arange(lp.q_min[1], lp.q_max[1] + 1e-9, step_rad)
    Q1, Q2 = np.meshgrid(q1, q2, indexing="ij")
    q = np.column_stack([Q1.ravel(), Q2.ravel(), -(Q1 + Q2).ravel()])
    hip_ok = (q[:, 2] >= lp.q_min[2]) & (q[:, 2] <= lp.q_max[2])
    if not hip_ok.any():
        raise NoPoseWithinTheHipLimits(
            f"no pose of the {q1.size}×{q2.size} grid (step {step_rad} rad) keeps the trunk "
            f"upright (hip = −(ankle + knee)) with the hip inside [{np.degrees(lp.q_min[2]):.1f}, "
            f"{np.degrees(lp.q_max[2]):.1f}]°"
        )
    q = q[hip_ok]
    G = static_gravity(q, lp)
    weight = float(np.sum(lp.masses)) * lp.g
    cop = -G[:, 0] / weight
    grid_cop = np.full(Q1.size, np.nan)
    grid_cop[hip_ok] = cop
    support = (lp.r1 - lp.r_heel + cop_margin_m, lp.r1 + lp.r_toe - cop_margin_m)
    keep = (cop >= support[0]) & (cop <= support[1])
    if not keep.any():
        raise EmptyWorkspace(
            f"no pose of the {q1.size}×{q2.size} grid (step {step_rad} rad) has its static CoP "
            f"inside [{support[0]:.3f}, {support[1]:.3f}] m of the ankle"
        )
    kept = q[keep, :2]
    if len(kept) < 3 or np.linalg.matrix_rank(kept - kept.mean(axis=0), tol=1e-9) < 2:
        raise FlatWorkspace(
            f"the {len(kept)} poses of the {q1.size}×{q2.size} grid (step {step_rad} rad) whose "
            "static CoP lies over the foot are on one line of (ankle, knee): a design needs a "
            "surface of poses (a smaller step, or wider joint limits)"
        )
    return Workspace(q[keep], G[keep], cop[keep], q1, q2, grid_cop.reshape(Q1.shape), support)


def static_gravity(q_joints: np.ndarray, lp) -> np.ndarray:
    """G on the joints (n, 3) with the foot flat and the ankle at the origin."""
    base = np.array([lp.r1, 0.0, 0.0])
    return np.array([gravity_force(np.concatenate([base, qj]), lp)[3:] for qj in q_joints])
