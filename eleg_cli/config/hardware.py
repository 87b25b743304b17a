"""The hardware config of `eleg run-hardware` and `eleg emulate`: buses, nodes, scaling, limits,
timing and safety (../shared/docs/HARDWARE.md). Validated like the leg configs."""

from pathlib import Path
from typing import Annotated, Literal

from pydantic import AfterValidator, Field, model_validator

from eleg_cli.config.schema import Description, Name, Number, Positive, Strict

ROLES = ("ankle_pb", "knee_pb", "hip_pb", "ankle_esb", "knee_esb")  # the drives
IMU = "imu"  # the foot's inclinometer node, when foot_pitch.source = "imu"
NodeId = Annotated[int, Field(strict=True, ge=1, le=127)]


def _no_nul(text: str) -> str:
    if "\x00" in text:
        raise ValueError("a file or device name cannot hold a NUL character")
    return text


PathText = Annotated[str, AfterValidator(_no_nul)]  # a file, a device or a port
# python-can's keyword arguments that a [[buses]] entry sets by its own keys
BUS_KEYS = {
    "interface": "interface",
    "bustype": "interface",
    "channel": "channel",
    "bitrate": "bitrate_bps",
    "fd": "fd",
    "data_bitrate": "data_bitrate_bps",
}


class Bus(Strict):
    """One CAN bus, opened with python-can: any interface it supports, chosen here."""

    name: str  # what [[nodes]] call this bus
    interface: str  # socketcan, pcan, kvaser, udp_multicast, virtual, slcan, ...
    channel: PathText  # the interface's channel: can0, a port, a multicast group
    bitrate_bps: Annotated[int, Field(strict=True, ge=10_000, le=8_000_000)]  # nominal bit rate
    fd: bool = False  # CAN FD
    # CAN FD's data phase
    data_bitrate_bps: Annotated[int, Field(strict=True, ge=10_000, le=8_000_000)] | None = None
    # further keyword arguments of can.Bus for this interface (e.g. udp_multicast's port)
    options: dict[str, int | float | str | bool] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _options_are_further(self):
        named = {k: v for k, v in BUS_KEYS.items() if k in self.options}
        if named:
            shown = ", ".join(f"{k} (set {v})" for k, v in named.items())
            raise ValueError(f"options repeats what the bus's own keys say: {shown}")
        return self


class SerialLink(Strict):
    """A microcontroller bridge to the drives on a serial line (pyserial): one command frame
    and one state frame per tick (hardware/serial_frames.py)."""

    port: PathText  # /dev/ttyACM0, or the link `eleg emulate` creates to its pty
    baudrate: Annotated[int, Field(strict=True, ge=9600, le=12_000_000)]
    vendor_id: Annotated[int, Field(strict=True, ge=0, le=0xFFFFFFFF)]  # what IDENTITY reports
    product_code: Annotated[int, Field(strict=True, ge=0, le=0xFFFFFFFF)]  # and IDENTITY too


class Node(Strict):
    """A drive (its role: the motor it drives) or the foot's IMU: bus, node id, EDS and
    expected identity."""

    # the motor it drives, or the foot's IMU
    role: Literal["ankle_pb", "knee_pb", "hip_pb", "ankle_esb", "knee_esb", "imu"]
    bus: str  # the name of its [[buses]] entry
    node_id: NodeId  # its CANopen node id
    eds: PathText  # relative to the hardware config
    vendor_id: Annotated[int, Field(strict=True, ge=0, le=0xFFFFFFFF)]  # 0x1018:1, 32-bit
    product_code: Annotated[int, Field(strict=True, ge=0, le=0xFFFFFFFF)]  # 0x1018:2


class Scaling(Strict):
    """Counts and units of the cyclic PDOs (see the EDS)."""

    joint_counts_per_rad: Positive  # output encoder, int32
    motor_counts_per_rad: Positive  # PB motor encoder after the gear, int32
    velocity_counts_per_radps: Positive  # int16 velocities of PB drives
    slider_counts_per_m: Positive  # ESB slider, int32
    slider_velocity_counts_per_mps: Positive  # int16
    force_counts_per_N: Positive  # tendon force, int32
    current_counts_per_A: Positive  # current actual (0x2003), int16
    # target torque 0x6071 is in ‰ of the rated torque 0x6076 = k_t × rated current 0x6075:
    # one ‰ commands one thousandth of the rated current
    pb_rated_current_A: Positive
    esb_rated_current_A: Positive
    imu_counts_per_rad: Positive = 1.0e6  # foot pitch 0x2100 of the IMU, int32 (µrad)


class Timing(Strict):
    rate_Hz: Annotated[Number, Field(ge=1, le=10_000)]  # must match the control period
    feedback_timeout_s: Annotated[Number, Field(ge=1e-5, le=1)]  # a tick's wait for feedback
    # a safety check must stay one: at most 1000 ticks (1 s at 1 kHz) without fresh feedback
    # from a drive, or late in a row, before the leg is stopped
    stale_ticks_max: Annotated[int, Field(strict=True, ge=1, le=1000)]
    missed_deadlines_max: Annotated[int, Field(strict=True, ge=1, le=1000)]
    spin_s: Annotated[Number, Field(ge=0, le=0.01)]  # busy-wait this long before each deadline
    # CiA 301 keeps heartbeat times in 16-bit milliseconds, where 0 switches the heartbeat off:
    # 1 ms to 65.535 s, so that no value silently disables a safety check or wraps around
    heartbeat_period_s: Annotated[Number, Field(ge=0.001, le=65.535)]  # host heartbeat (0x1017)
    heartbeat_timeout_s: Annotated[Number, Field(ge=0.001, le=65.535)]  # consumed (0x1016)
    # 0x1006 is 32-bit microseconds (0 would switch the SYNC watchdog off)
    sync_watchdog_s: Annotated[Number, Field(ge=1e-6, le=4294.967295)]
    # SDO and state-machine answers: a real drive answers in ~1 ms; below 10 ms a healthy
    # drive would look unwired, above a minute a dead one would look like a hang
    commissioning_timeout_s: Annotated[Number, Field(ge=0.01, le=60)]
    # real time: the cyclic exchange runs this long, drives Switched On (no torque), before
    # operation is enabled; short, since an unpowered leg sags under gravity meanwhile
    preroll_s: Annotated[Number, Field(ge=0, le=0.1)] = 0.02
    # pin the host's loop thread (and keep the recorder process off it), and the emulator's
    # serving thread, to these CPUs: two processes on one CPU preempt each other at every frame
    loop_cpu: Annotated[int, Field(strict=True, ge=0)] | None = None
    emulator_cpu: Annotated[int, Field(strict=True, ge=0)] | None = None


class Safety(Strict):
    joint_limit_margin_deg: Annotated[Number, Field(ge=0)]
    sea_deflection_max_rad: Positive
    # torque ramp to zero of the controlled stop; its rows are allocated up front (1e5 s
    # would be 54 GiB), and a stop that takes longer than 10 s is not a stop
    stop_ramp_s: Annotated[Number, Field(gt=0, le=10)]
    bus_load_max: Annotated[Number, Field(gt=0, le=1)]  # refuse a bus above this load
    current_margin: Annotated[Number, Field(ge=1)]  # measured |i| > margin · i_max trips
    # a leg more than 3° from the profile's first pose is ramped there (joint space, at rest
    # at both ends) when no joint is farther off than this; else the start is refused
    start_ramp_max_deg: Annotated[Number, Field(ge=3, le=90)] = 30.0
    start_ramp_speed_radps: Annotated[Number, Field(gt=0, le=2)] = 0.2  # fastest joint's peak


class FootPitch(Strict):
    """How the controller knows the foot's pitch: "flat" (it rests on level ground: 0), or
    "imu" (the [[nodes]] entry with role = "imu" reports it every tick)."""

    source: Literal["flat", "imu"]


class Hardware(Strict):
    name: Name
    description: Description = ""  # the leg and its wiring, in words
    # the drives on CAN buses ([[buses]] and [[nodes]]), or behind a serial bridge ([serial])
    buses: list[Bus] = Field(default_factory=list)
    nodes: list[Node] = Field(default_factory=list)
    serial: SerialLink | None = None
    scaling: Scaling
    timing: Timing
    safety: Safety
    foot_pitch: FootPitch
    confirm_before_enable: bool = True  # a real leg asks first; `--yes` skips it
    emulated: bool = False  # the drives are `eleg emulate`: the run directory says `_emulated`

    @model_validator(mode="after")
    def _consistent(self):
        if self.serial is not None:
            if self.buses or self.nodes:
                raise ValueError(
                    "[serial] and [[buses]]/[[nodes]] exclude each other: the serial bridge "
                    "serves every drive (and the IMU); remove one of them"
                )
            return self
        if not self.buses or len(self.nodes) < 3:
            raise ValueError(
                "the drives are on CAN ([[buses]] and at least the three PB [[nodes]]) or "
                "behind a serial bridge ([serial] port, baudrate, vendor_id, product_code)"
            )
        buses = [b.name for b in self.buses]
        if len(set(buses)) != len(buses):
            raise ValueError(f"bus names must be unique, got {buses}")
        roles = [n.role for n in self.nodes]
        if len(set(roles)) != len(roles):
            raise ValueError(f"each role once: got {roles}")
        for n in self.nodes:
            if n.bus not in buses:
                raise ValueError(f"node {n.role} is on bus {n.bus!r}, which is not in [[buses]]")
        ids = [(n.bus, n.node_id) for n in self.nodes]
        if len(set(ids)) != len(ids):
            raise ValueError("two nodes share a node id on one bus")
        has_imu = IMU in roles
        if self.foot_pitch.source == "imu" and not has_imu:
            raise ValueError(
                "foot_pitch.source = 'imu' needs the IMU in [[nodes]] (role = 'imu', its bus, "
                "node_id, eds = 'eleg-imu.eds', vendor_id, product_code)"
            )
        if self.foot_pitch.source == "flat" and has_imu:
            raise ValueError(
                "a node has role = 'imu' but foot_pitch.source = 'flat': set source = 'imu' to "
                "use it, or remove the node"
            )
        return self

    def node(self, role: str) -> Node | None:
        return next((n for n in self.nodes if n.role == role), None)


def eds_path(hardware_file: Path, node: Node) -> Path:
    return (hardware_file.parent / node.eds).resolve()
