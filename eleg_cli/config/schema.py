"""Validated, frozen configuration objects. Every physical value comes from `configs/`.

Field names carry their units. Nothing here has a default for a physical parameter: the named
parameter sets in `configs/` hold the numbers (with their sources), the code holds none.
"""

import math
import re
from typing import Annotated, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator, model_validator

# a number is a TOML integer or float: "1.7" and true are refused, not converted
Number = Annotated[float, Field(strict=True)]
Positive = Annotated[Number, Field(gt=0)]
NonNegative = Annotated[Number, Field(ge=0)]
# a name goes into run directory names, HTML and figure labels: a plain word, ≤ 64 characters
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}")


def _plain_name(name: str) -> str:
    if not NAME_PATTERN.fullmatch(name):
        raise ValueError(
            "expected a plain name: letters, digits and . _ + - (not first), at most 64"
        )
    return name


Name = Annotated[str, AfterValidator(_plain_name)]
# free text goes into every samples part's metadata (with the resolved config): a paragraph,
# not a document (a 2 MB description made a 140 s run 166 MB instead of 24)
Description = Annotated[str, Field(max_length=4096)]
Pair = tuple[Number, Number]
Vec3 = tuple[Number, Number, Number]


class Strict(BaseModel):
    # no NaN or infinity anywhere: each reached the model as a crash or a wrong number
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def _ordered(pair: Pair) -> Pair:
    if not pair[0] < pair[1]:
        raise ValueError("expected [low, high] with low < high")
    return pair


Interval = Annotated[Pair, AfterValidator(_ordered)]  # [low, high], low < high


def _weighs_something(pair: tuple[float, float]) -> tuple[float, float]:
    if max(pair) <= 0:
        raise ValueError("at least one weight must be positive: [0, 0] weighs nothing")
    return pair


Weights = Annotated[tuple[NonNegative, NonNegative], AfterValidator(_weighs_something)]


class Simulation(Strict):
    control_period_s: Annotated[Number, Field(ge=1e-5, le=0.1)]  # 10 kHz … 10 Hz
    integrator: Literal["semi-implicit-euler", "rk4"]
    substeps: Annotated[int, Field(strict=True, ge=1, le=1000)]
    profile: str  # path of the motion profile, relative to the configs directory
    # a budget, not physics: a run of more ticks is refused before it starts (1e8 ticks is
    # 28 h at 1 kHz and ~45 GB of run directory); raise it with --set to mean it
    max_ticks: Annotated[int, Field(strict=True, ge=1)] = 100_000_000


class Foot(Strict):
    mass_kg: Positive
    inertia_kgm2: Positive
    length_m: Positive  # heel to toe (l1)
    heel_m: Positive  # heel behind the foot CoM
    toe_m: Positive  # toe ahead of the foot CoM
    ankle_m: NonNegative  # ankle behind the foot CoM (r1)

    @model_validator(mode="after")
    def _foot_closes(self):
        if not math.isclose(self.heel_m + self.toe_m, self.length_m, rel_tol=1e-6):
            raise ValueError(
                f"heel_m + toe_m = {self.heel_m + self.toe_m} must equal length_m = {self.length_m}"
            )
        return self


class Link(Strict):
    length_m: Positive
    mass_kg: Positive  # of the link (the ESB hardware adds to shank and thigh)
    inertia_kgm2: Positive  # about the link's CoM
    com_m: NonNegative  # CoM from the proximal joint along the link


class JointLimits(Strict):
    ankle: Interval
    knee: Interval
    hip: Interval


class Leg(Strict):
    gravity_mps2: Positive
    joint_damping_Nms_per_rad: NonNegative
    foot: Foot
    shank: Link
    thigh: Link
    trunk: Link
    joint_limits_deg: JointLimits


class Contact(Strict):
    stiffness_N_per_m: Positive  # heel and toe's K_f
    damping_Ns_per_m: NonNegative
    coulomb_N: NonNegative
    coulomb_slope_s_per_m: Positive
    viscous_per_load_s_per_m: NonNegative


class Motor(Strict):
    """A motor and its drive: the winding (v = R i + kₜ ω, eleg_cli/motor.py), the rotor,
    the limits; a branch adds its gear and what it drives."""

    motor: str
    gear_ratio: Positive
    torque_constant_Nm_per_A: Positive
    resistance_ohm: Positive
    rotor_inertia_kgm2: Positive
    motor_damping_Nms_per_rad: NonNegative
    current_max_A: Positive
    voltage_max_V: Positive


class PowerBranch(Motor):
    spring_stiffness_Nm_per_rad: Positive
    spring_damping_Nms_per_rad: NonNegative


class EsbMotor(Motor):
    screw_lead_m: Positive

    @property
    def ratio_rad_per_m(self) -> float:
        """Combined gearbox and ball-screw ratio r_m2 = gear · 2π / lead."""
        return self.gear_ratio * 2.0 * math.pi / self.screw_lead_m


class Tendon(Strict):
    damping_Ns_per_m: NonNegative  # d_p of the elastic material, shared by every tendon


class Esb(Strict):
    description: Description = ""  # what the tendon does, in words
    topology_m_per_rad: Vec3  # signed pulley radii [ankle, knee, hip]
    stiffness_N_per_m: Positive  # k_p of the one-way tendon
    pretension_range_m: Interval  # [low, high] of p; leaving it fails the run
    # what `eleg optimize` found (m, at q = 0); informational: a simulation starts from the
    # pretension that carries gravity at its first pose and the controller adapts it
    design_pretension_m: Number | None = None

    @field_validator("topology_m_per_rad")
    @classmethod
    def _spans_a_joint(cls, v: Vec3) -> Vec3:
        if v[2] != 0.0:
            raise ValueError("the hip has no energy storage branch: topology hip entry must be 0")
        if v[0] == 0.0 and v[1] == 0.0:
            raise ValueError("a tendon must span the ankle or the knee (all radii are 0)")
        return v


class Impedance(Strict):
    stiffness_Nm_per_rad: Positive
    damping_Nms_per_rad: NonNegative
    velocity_filter_Hz: Positive


class SeaControl(Strict):
    gain_Nm_per_rad: Positive  # motor shaft N m per rad of joint-side deflection error
    damping_s: NonNegative
    rate_filter_Hz: Positive


class PretensionControl(Strict):
    gain: NonNegative  # γ in m s⁻¹ per (N · N m)
    torque_weights: Vec3
    min_elongation_m: NonNegative
    range_margin_m: NonNegative

    @field_validator("torque_weights")
    @classmethod
    def _nonneg(cls, v: Vec3) -> Vec3:
        if min(v) < 0:
            raise ValueError(f"torque_weights must be ≥ 0, got {list(v)}")
        return v


class EsbMotorControl(Strict):
    gain_Nm_per_m: Positive  # motor shaft N m per m of slider error
    damping_s: NonNegative
    rate_filter_Hz: Positive


class Control(Strict):
    impedance: Impedance
    sea: SeaControl
    pretension: PretensionControl
    esb_motor: EsbMotorControl


class OptimizeBounds(Strict):
    radius_m: Interval
    stiffness_N_per_m: Interval
    pretension_m: Interval


class Optimize(Strict):
    """ESB design optimisation (MODEL.md 8)."""

    grid_step_rad: Annotated[Number, Field(gt=0, le=0.5)]
    cop_margin_m: NonNegative
    # a budget, not physics: the 0.05 rad grid has ~1 300 poses, 0.005 rad ~130 000
    # 200 000 poses take about 1.1 GiB and 100 s on this 2-core machine (0.005 rad: 130 000)
    max_poses: Annotated[int, Field(strict=True, ge=1, le=200_000)] = 200_000
    # the chosen first radius of the ankle / knee ESB; omitted: the config's topology
    ankle_radius_m: Positive | None = None
    knee_radius_m: Positive | None = None  # the same for the knee ESB
    joint_weights: Weights  # ankle, knee
    # the 0.05 of E_j = Σ 0.05 e_j²: a scale of the objective (the search divides it out)
    area_element: Annotated[Number, Field(ge=1e-6, le=1e6)]
    starts: Annotated[int, Field(strict=True, ge=1, le=1000)]
    seed: Annotated[int, Field(strict=True, ge=0, lt=2**63)]  # numpy default_rng takes ≥ 0
    tolerance: Positive
    max_iterations: Annotated[int, Field(strict=True, ge=1)]
    bounds: OptimizeBounds


class EsbTables(Strict):
    """The [esb] part alone, as an `eleg optimize` esb.toml holds it."""

    esb: dict[Literal["ankle", "knee"], Esb]


class Config(Strict):
    """A complete, runnable eLeg configuration."""

    name: Name  # a plain word: it names the run directories
    description: Description = ""  # what this configuration is, in words
    simulation: Simulation
    leg: Leg
    contact: Contact
    power_branch: PowerBranch
    esb_motor: EsbMotor
    tendon: Tendon
    control: Control
    optimize: Optimize
    # each ESB is named after the motor that drives it
    esb: dict[Literal["ankle", "knee"], Esb] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _ranges_fit_margin(self):
        margin = self.control.pretension.range_margin_m
        for name, e in self.esb.items():
            lo, hi = e.pretension_range_m
            if hi - lo <= 2 * margin:
                raise ValueError(
                    f"esb.{name}.pretension_range_m {list(e.pretension_range_m)} is not wider "
                    f"than twice control.pretension.range_margin_m = {margin}"
                )
        return self


class HoldSegment(Strict):
    kind: Literal["hold"]
    duration_s: Positive
    label: str = ""


class MoveSegment(Strict):
    kind: Literal["move"]
    duration_s: Positive
    to: str | None = None  # a pose name; omitted: arrive on the next segment's start state
    label: str = ""


class EllipseSegment(Strict):
    kind: Literal["ellipse"]
    duration_s: Positive
    center_m: Pair
    amplitude_m: Pair
    phase_rad: Pair
    angular_frequency_radps: Positive
    label: str = ""


Segment = Annotated[HoldSegment | MoveSegment | EllipseSegment, Field(discriminator="kind")]


class Profile(Strict):
    """A motion of the hip relative to the ankle (m), trunk upright."""

    name: Name  # a plain word: it names the runs' profile
    description: Description = ""  # what the motion is, in words
    start: str
    poses: dict[str, Pair]
    segments: list[Segment] = Field(min_length=1)

    @model_validator(mode="after")
    def _consistent(self):
        if self.start not in self.poses:
            raise ValueError(f"start pose '{self.start}' is not in [poses]")
        for i, seg in enumerate(self.segments):
            if isinstance(seg, MoveSegment):
                if seg.to is None:
                    nxt = self.segments[i + 1] if i + 1 < len(self.segments) else None
                    if not isinstance(nxt, EllipseSegment):
                        raise ValueError(
                            f"segments[{i}]: a move without 'to' must be followed by an ellipse"
                        )
                elif seg.to not in self.poses:
                    raise ValueError(f"segments[{i}].to: unknown pose '{seg.to}'")
        return self

    @property
    def duration_s(self) -> float:
        return float(sum(s.duration_s for s in self.segments))
