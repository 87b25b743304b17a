"""The one signal vocabulary: joints, ESB slots, and every logged column with its unit and kind.

A column is *measured* when a hardware run has it too (sensor readings, what the controller
computed from them, what the drives applied) and *truth* when only a simulated plant knows it
(floating-base pose, ground reaction forces, centre of pressure). The recorder, the MCAP schemas,
the Parquet columns and the analysis all take their names from here; nothing else builds a
column name.

ESB slots are named after the motor that drives them: in `bi` the `ankle` slot is the
biarticular ankle–knee tendon.
"""

from dataclasses import dataclass

JOINTS = ("ankle", "knee", "hip")
ESB_SLOTS = ("ankle", "knee")
MEASURED = "measured"
TRUTH = "truth"
TIME = "t_s"


@dataclass(frozen=True)
class Group:
    """Signals logged together: one MCAP topic `/eleg/<name>`, one block of Parquet columns."""

    name: str
    kind: str
    columns: tuple[str, ...]


# --- per joint ---------------------------------------------------------------------------
def q_ref(j: str) -> str:
    return f"q_ref_{j}_rad"


def qd_ref(j: str) -> str:
    return f"qd_ref_{j}_radps"


def q(j: str) -> str:
    """Joint angle from the output encoder (rad)."""
    return f"q_{j}_rad"


def qd(j: str) -> str:
    return f"qd_{j}_radps"


def tau_ref(j: str) -> str:
    """Impedance controller output: the net torque wanted at the joint (N m)."""
    return f"tau_ref_{j}_Nm"


def tau_pb(j: str) -> str:
    """SEA (power branch) spring torque on the joint (N m)."""
    return f"tau_pb_{j}_Nm"


def tau_esb_total(j: str) -> str:
    """Sum of the torques of every ESB tendon on the joint (N m)."""
    return f"tau_esb_total_on_{j}_Nm"


def tau_net(j: str) -> str:
    """SEA + all ESB torques on the joint (N m)."""
    return f"tau_net_{j}_Nm"


def motor_angle(j: str) -> str:
    """PB motor angle after the gear, in joint radians."""
    return f"theta_m_{j}_rad"


def motor_rate(j: str) -> str:
    return f"thetad_m_{j}_radps"


def deflection(j: str) -> str:
    """SEA spring deflection θ_m − q (rad)."""
    return f"defl_pb_{j}_rad"


# --- per motor: branch 'pb' (slot = joint) or 'esb' (slot = ESB slot) ----------------------
def current(branch: str, slot: str) -> str:
    return f"i_{branch}_{slot}_A"


def voltage(branch: str, slot: str) -> str:
    return f"v_{branch}_{slot}_V"


def power(branch: str, slot: str) -> str:
    """Electrical power v·i of one motor (W), negative while regenerating."""
    return f"power_{branch}_{slot}_W"


def motor_key(branch: str, slot: str) -> str:
    """`knee_pb`, `ankle_esb`: how summaries and tables name a motor."""
    return f"{slot}_{branch}"


# --- per ESB slot ---------------------------------------------------------------------------
def pretension(e: str) -> str:
    """Slider (pretension) position p (m)."""
    return f"p_{e}_m"


def pretension_rate(e: str) -> str:
    return f"pd_{e}_mps"


def pretension_ref(e: str) -> str:
    return f"p_ref_{e}_m"


def elongation(e: str) -> str:
    """Tendon elongation Δ = p + t·q (m); slack while ≤ 0."""
    return f"elong_{e}_m"


def tendon_force(e: str) -> str:
    """Tendon force from the ball-screw nut's strain gauge (N)."""
    return f"force_{e}_N"


def tau_esb_on(e: str, j: str) -> str:
    """Torque of the tendon in ESB slot e on joint j (N m)."""
    return f"tau_{e}_esb_on_{j}_Nm"


# --- whole leg -------------------------------------------------------------------------------
FOOT_PITCH = "foot_pitch_rad"  # what the controller takes the foot pitch to be (IMU, or flat)
POWER_POSITIVE = "power_positive_W"  # Σ over motors of max(P, 0)
POWER_NET = "power_net_W"
HIP_REF = ("hip_ref_x_m", "hip_ref_y_m")
BASE = (
    "base_x_m",
    "base_y_m",
    "base_pitch_rad",
    "base_vx_mps",
    "base_vy_mps",
    "base_pitch_rate_radps",
)
GRF = ("grf_heel_x_N", "grf_heel_y_N", "grf_toe_x_N", "grf_toe_y_N")
COP = "cop_x_m"


def present_esb_slots(esb_tables) -> tuple[str, ...]:
    """The ESB slots a config's `[esb]` tables fill (named after the motor driving each), in a
    fixed order."""
    return tuple(name for name in ESB_SLOTS if name in esb_tables)


def motors(esb_slots: tuple[str, ...]) -> list[tuple[str, str]]:
    """(branch, slot) of every motor present: three PBs, then one per ESB."""
    return [("pb", j) for j in JOINTS] + [("esb", e) for e in esb_slots]


def joint_columns() -> tuple[str, ...]:
    """References, joint state and joint torques, in row order."""
    cols = [*HIP_REF]
    for name in (q_ref, qd_ref, q, qd, tau_ref, tau_pb, tau_esb_total, tau_net):
        cols += [name(j) for j in JOINTS]
    return (*cols, FOOT_PITCH)


def actuator_columns(esb_slots: tuple[str, ...]) -> tuple[str, ...]:
    """PB motors, then per ESB slider, tendon and motor, then the power totals, in row order."""
    cols = []
    for name in (motor_angle, motor_rate, deflection):
        cols += [name(j) for j in JOINTS]
    for name in (current, voltage, power):
        cols += [name("pb", j) for j in JOINTS]
    for e in esb_slots:
        cols += [pretension(e), pretension_rate(e), pretension_ref(e), elongation(e)]
        cols += [tendon_force(e), *(tau_esb_on(e, j) for j in JOINTS)]
        cols += [current("esb", e), voltage("esb", e), power("esb", e)]
    return (*cols, POWER_POSITIVE, POWER_NET)


def base_columns() -> tuple[str, ...]:
    return (*BASE, *GRF, COP)


# hardware, per tick: period, how late its commands left, the wait for its feedback, and the
# host's own work from feedback in hand to commands written (the compiled tick and the I/O)
TIMING = ("tick_period_s", "tick_lateness_s", "round_trip_s", "host_work_s")


def signal_groups(esb_slots: tuple[str, ...], with_truth: bool = True) -> list[Group]:
    """The groups of a run in row order after `t_s`. The last group is the backend's own: the
    plant truth of a simulation, or the tick timing of a hardware run (period, how late its
    commands left, SYNC-to-feedback round trip, the host's own work)."""
    groups = [
        Group("joints", MEASURED, joint_columns()),
        Group("actuators", MEASURED, actuator_columns(esb_slots)),
    ]
    if with_truth:
        groups.append(Group("base", TRUTH, base_columns()))
    else:
        groups.append(Group("timing", MEASURED, TIMING))
    return groups


def columns(esb_slots: tuple[str, ...], with_truth: bool = True) -> list[str]:
    """Every samples column in row order."""
    return [TIME] + [c for g in signal_groups(esb_slots, with_truth) for c in g.columns]


UNITS = {
    "_rad": "rad",
    "_radps": "rad/s",
    "_Nm": "N m",
    "_N": "N",
    "_m": "m",
    "_mps": "m/s",
    "_A": "A",
    "_V": "V",
    "_W": "W",
    "_J": "J",
    "_s": "s",
}


def unit_of(column: str) -> str:
    """The SI unit a column name ends with (`tau_net_knee_Nm` → `N m`)."""
    suffix = "_" + column.rsplit("_", 1)[-1]
    if suffix not in UNITS:
        raise ValueError(f"column {column!r} does not end with a known unit")
    return UNITS[suffix]
