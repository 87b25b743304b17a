"""ESB design: the stiffness, pretension (and free radii) whose static torques cancel gravity.

MODEL.md 8. Per pose the residual is e = G + τ_esb with one-way tendons, τ_esb = −Tᵀ F,
F = k max(0, p + t·q); E_j = Σ_poses s e_j² (s the grid's area element, 0.05) and the cost is
‖w ∘ E‖₂ over ankle and knee (the hip has no ESB; with the trunk upright its residual does not
depend on the design). The first radius of each tendon is chosen (stiffness, radius and
pretension are linearly dependent); further radii are decision variables.

The solver works in variables scaled to [0, 1] over their bounds, so that stiffnesses (~1e4 N/m),
pretensions (~1e-2 m) and radii (~1e-2 m) weigh alike, and runs L-BFGS-B from several starts.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

DESIGN_JOINTS = (0, 1)  # ankle, knee


@dataclass(frozen=True)
class TendonSpec:
    """One tendon to design: its chosen topology row; entries after the first are free radii."""

    name: str
    topology_m_per_rad: tuple[float, float, float]

    @property
    def free_joints(self) -> list[int]:
        nz = [j for j, r in enumerate(self.topology_m_per_rad) if r != 0.0]
        return nz[1:]


@dataclass(frozen=True)
class Bounds:
    radius_m: tuple[float, float]
    stiffness_N_per_m: tuple[float, float]
    pretension_m: tuple[float, float]


@dataclass
class Design:
    """Designed tendon parameters."""

    topology: dict[str, tuple[float, float, float]]
    stiffness_N_per_m: dict[str, float]
    pretension_m: dict[str, float]


@dataclass
class DesignResult:
    design: Design
    cost: float
    starts: int
    starts_at_best: int  # starts that ended within 1e-6 (relative) of the best cost
    iterations: int  # of the best start
    success: bool
    message: str
    on_bound: list[str] = field(default_factory=list)


class DesignProblem:
    """Workspace poses, the load to cancel and the tendons to design."""

    def __init__(
        self,
        q_rad,
        gravity_Nm,
        tendons,
        bounds: Bounds,
        weights,
        area_element,
        fixed: dict[str, float] | None = None,
    ):
        """`fixed` pins decision variables (by name, e.g. 'knee.stiffness_N_per_m') to values."""
        self.q = np.asarray(q_rad, dtype=float)
        self.G = np.asarray(gravity_Nm, dtype=float)
        self.tendons = list(tendons)
        self.bounds = bounds
        self.weights = np.asarray(weights, dtype=float)
        self.area = float(area_element)
        names, lo, hi = [], [], []
        for t in self.tendons:
            names += [f"{t.name}.stiffness_N_per_m", f"{t.name}.pretension_m"]
            lo += [bounds.stiffness_N_per_m[0], bounds.pretension_m[0]]
            hi += [bounds.stiffness_N_per_m[1], bounds.pretension_m[1]]
            for j in t.free_joints:
                names.append(f"{t.name}.radius_{j}_m")
                lo.append(bounds.radius_m[0])
                hi.append(bounds.radius_m[1])
        for name, value in (fixed or {}).items():
            i = names.index(name)
            lo[i] = hi[i] = value
        self.names = names
        self.lo = np.array(lo)
        self.hi = np.array(hi)
        self.span = np.where(self.hi > self.lo, self.hi - self.lo, 1.0)

    def unpack(self, x: np.ndarray) -> Design:
        """Physical design from a vector of physical decision variables."""
        topo, k, p = {}, {}, {}
        i = 0
        for t in self.tendons:
            k[t.name], p[t.name] = float(x[i]), float(x[i + 1])
            i += 2
            row = list(t.topology_m_per_rad)
            for j in t.free_joints:
                row[j] = float(np.sign(row[j]) * x[i])
                i += 1
            topo[t.name] = tuple(row)
        return Design(topo, k, p)

    def pack(self, design: Design) -> np.ndarray:
        x = []
        for t in self.tendons:
            x += [design.stiffness_N_per_m[t.name], design.pretension_m[t.name]]
            x += [abs(design.topology[t.name][j]) for j in t.free_joints]
        return np.array(x, dtype=float)

    def esb_torques(self, design: Design) -> np.ndarray:
        """Static one-way tendon torques on the joints (n, 3) for this design."""
        tau = np.zeros_like(self.q)
        for t in self.tendons:
            row = np.array(design.topology[t.name])
            elong = design.pretension_m[t.name] + self.q @ row
            force = design.stiffness_N_per_m[t.name] * np.maximum(elong, 0.0)
            tau -= force[:, None] * row[None, :]
        return tau

    def residuals(self, design: Design) -> np.ndarray:
        return self.G + self.esb_torques(design)

    def cost_of_residuals(self, e: np.ndarray) -> float:
        E = self.area * np.sum(e[:, DESIGN_JOINTS] ** 2, axis=0)
        return float(np.linalg.norm(self.weights * E))

    def cost(self, design: Design) -> float:
        return self.cost_of_residuals(self.residuals(design))

    def _scaled_cost(self, z: np.ndarray) -> float:
        """The cost of unit-box variables `z`, per unit of area and of the largest weight: the
        optimum does not depend on those scales, and the search's tolerances then do not
        either."""
        scale = self.area * float(np.max(self.weights))
        return self.cost(self.unpack(self.lo + z * self.span)) / scale

    def solve(
        self,
        starts: int,
        seed: int,
        tolerance: float,
        max_iterations: int,
        initial: Design | None = None,
    ) -> DesignResult:
        """Best of L-BFGS-B runs from `starts` seeded points in the box (plus `initial`)."""
        rng = np.random.default_rng(seed)
        free = self.hi > self.lo
        box = [(0.0, 1.0) if f else (0.0, 0.0) for f in free]
        points = list(rng.uniform(0.0, 1.0, size=(starts, self.lo.size)) * free)
        if initial is not None:
            points.append(np.clip((self.pack(initial) - self.lo) / self.span, 0, 1) * free)
        runs = [
            minimize(
                self._scaled_cost,
                z0,
                method="L-BFGS-B",
                bounds=box,
                options={"ftol": tolerance, "gtol": tolerance * 1e-2, "maxiter": max_iterations},
            )
            for z0 in points
        ]
        best = min(runs, key=lambda r: r.fun)
        z = np.clip(best.x, 0.0, 1.0)
        agree = sum(1 for r in runs if r.fun <= best.fun * (1 + 1e-6) + 1e-12)
        design = self.unpack(self.lo + z * self.span)
        on_bound = [
            n
            for n, zi, f in zip(self.names, z, free, strict=True)
            if f and (zi < 1e-6 or zi > 1 - 1e-6)
        ]
        return DesignResult(
            design=design,
            cost=self.cost(design),
            starts=len(runs),
            starts_at_best=agree,
            iterations=int(best.nit),
            success=bool(best.success),
            message=str(best.message),
            on_bound=on_bound,
        )


def residual_statistics(e: np.ndarray) -> dict[str, list[float]]:
    """RMS and max |residual| per joint (N m)."""
    return {
        "rms_Nm": [float(x) for x in np.sqrt(np.mean(e**2, axis=0))],
        "max_Nm": [float(x) for x in np.max(np.abs(e), axis=0)],
    }
