"""What every hardware backend shares, whatever carries its frames (CANopen, the serial bridge):
the host's state (host_tick.HostState: measurements, fault latch, commands), the loop over a
chunk of ticks with its schedule (sleep, then spin) and timing, and the sentences of the trips
the compiled tick latches (HARDWARE.md, "Safety"). Per tick, Python here only reads and writes
the link; everything between is one compiled call."""

import time
from pathlib import Path

import numpy as np

from eleg_cli.config.hardware import IMU, Hardware
from eleg_cli.config.schema import Config
from eleg_cli.control.records import ControlOutput, Measurements
from eleg_cli.control.safety import OK
from eleg_cli.errors import ElegError
from eleg_cli.hardware import cia402
from eleg_cli.hardware.budget import check_budget
from eleg_cli.hardware.channels import CHANNELS, FIRST_ESB, N_CHANNELS, channel_name
from eleg_cli.hardware.host_tick import (
    BUS_ERROR,
    CURRENT_FAULT,
    DEADLINES,
    DEFLECTION,
    DRIVE_FAULT,
    EMCY,
    ENABLED,
    ENABLING_TICKS,
    FAULT_CODE,
    FAULT_INDEX,
    HEARTBEAT_LOST,
    HOST_WORK,
    LATENESS,
    PERIOD,
    ROUND_TRIP,
    STALE,
    HostState,
    measure,
    measurements_of,
    new_host_state,
)
from eleg_cli.hardware.realtime import check_cpu, pin_thread, tight_timer_slack
from eleg_cli.kernel_cache import compiled_call
from eleg_cli.names import JOINTS

CURRENT = CURRENT_FAULT  # the name the run's exit codes know it by
COMMUNICATION_FAULTS = (STALE, HEARTBEAT_LOST, BUS_ERROR, DEADLINES)
DRIVE_FAULTS = (EMCY, DRIVE_FAULT)
__all__ = ["BUS_ERROR", "CURRENT", "DEADLINES", "DEFLECTION", "DRIVE_FAULT", "EMCY", "STALE"]


class CommissioningError(ElegError):
    """The leg cannot be started safely; nothing was enabled."""

    exit_code = 2


class CyclicBackend:
    """The shared half of a hardware backend. A transport adds `drives` (each with role, bus,
    node_id, channel), open, commission, disable and close, and the three steps of a tick:
    `_receive(deadline)` (this tick's counts into `self.host`), `_tick_function()` with
    `_tick_head()` (the compiled tick, host_tick with the transport's encoding, and its own
    leading arguments), `_send_tick()` (what the tick encoded, out) and `_send(controlword)`
    (`host.permille` with that controlword, out)."""

    with_truth = False

    def __init__(
        self,
        hw: Hardware,
        hw_file: Path,
        config: Config,
        esb_slots: tuple[str, ...],
        step_locked: bool = False,
        **link,
    ):
        """`link`: what the transport's `_setup` takes (CAN: buses already open)."""
        self.hw, self.hw_file, self.config = hw, hw_file, config
        self.name = "emulated" if hw.emulated else "hw"
        self.step_locked = step_locked
        self.esb_slots = esb_slots
        self.period_s = 1.0 / hw.timing.rate_Hz
        if abs(self.period_s - config.simulation.control_period_s) > 1e-12:
            raise CommissioningError(
                f"{hw_file}: timing.rate_Hz = {hw.timing.rate_Hz:g} does not match the "
                f"controller's period simulation.control_period_s = "
                f"{config.simulation.control_period_s:g} s of {config.name}"
            )
        self.fault_detail = ""  # the sentence of a trip Python latched (the link's own)
        self.bus_errors: dict[str, int] = {}  # frames lost to errors the link recovered from
        self.meas: Measurements | None = None
        self.deadline: float | None = None
        self.last_tick_start: float | None = None
        self.late_ticks = 0
        pb, em, sc, t = config.power_branch, config.esb_motor, hw.scaling, hw.safety
        self.i_max = {"pb": pb.current_max_A, "esb": em.current_max_A}
        per = (sc.joint_counts_per_rad, sc.motor_counts_per_rad, sc.velocity_counts_per_radps)
        per += (sc.slider_counts_per_m, sc.force_counts_per_N, sc.slider_velocity_counts_per_mps)
        per += (sc.current_counts_per_A, sc.imu_counts_per_rad)
        limits = (hw.timing.stale_ticks_max, t.sea_deflection_max_rad, t.current_margin)
        limits += (pb.current_max_A, em.current_max_A)
        limits += (1000.0 / sc.pb_rated_current_A, 1000.0 / sc.esb_rated_current_A)
        limits += (hw.timing.heartbeat_timeout_s,)
        esb_channels = [CHANNELS.index(f"{slot}_esb") for slot in esb_slots]
        imu = hw.foot_pitch.source == "imu"
        self.host: HostState = new_host_state(
            esb_channels, imu, tuple(1.0 / x for x in per), limits
        )
        self._measure = compiled_call(measure, self.host)
        self._tick = None  # the compiled tick, once `prepare` knows the controller
        self.loads = check_budget(hw, str(hw_file))
        check_cpu(hw.timing.loop_cpu, f"{hw_file}: timing.loop_cpu")
        roles = [(f"{j}_pb", "pb", k) for k, j in enumerate(JOINTS)]
        roles += [(f"{slot}_esb", "esb", e) for e, slot in enumerate(esb_slots)]
        if imu:  # read like a drive, commanded never
            roles.append((IMU, IMU, 0))
        self.drives = [self._drive(role, branch, index) for role, branch, index in roles]
        self._setup(**link)

    def _drive(self, role: str, branch: str, index: int):
        """The transport's record of one drive (or the IMU): role, bus, node_id, channel."""
        raise NotImplementedError

    def _setup(self, **link) -> None:
        """The transport's own state, before anything is opened."""

    @property
    def enabled(self) -> bool:
        return bool(self.host.flags[ENABLED])

    def zero_output(self) -> ControlOutput:
        n = len(self.esb_slots)
        return ControlOutput(np.zeros(3), np.zeros(n), np.zeros(3), np.zeros(3))

    # --- enabling ---------------------------------------------------------------------------
    def prepare(self, ctl, n_columns: int) -> None:
        """Compile (or load) the tick for this controller and row width now, before anything
        is commissioned: a run must not spend its first ticks in the compiler."""
        refs = (np.zeros(1), np.zeros((1, 2)), np.zeros((1, 3)), np.zeros((1, 3)))
        self._out = self.zero_output()
        args = (0, refs, 1.0, 0.0, self.host, ctl, self._out, np.zeros(n_columns))
        self._tick = compiled_call(self._tick_function(), *self._tick_head(), *args)

    def enable(self) -> None:
        """Hand the link to this thread and run the cyclic exchange with the drives
        still Switched On (`preroll_s`: warms every path of the exchange, so that the profile's
        first ticks are not its slowest). The first command of the loop enables operation
        (controlword 0x0F, taken at the drives' next tick), and from then on the exchange must
        not stop for longer than the drives' watchdog."""
        tight_timer_slack()
        pin_thread(self.hw.timing.loop_cpu)
        self._take_over()
        preroll = 0 if self.step_locked else round(self.hw.timing.preroll_s / self.period_s)
        for _ in range(preroll):
            self.observe()
            self.hold(cia402.SWITCH_ON)
            self.advance()
        self.host.flags[ENABLED] = 1
        self.host.flags[ENABLING_TICKS] = 0

    def _take_over(self) -> None:
        """What a transport does before its loop owns the link (CANopen: stop the notifiers)."""

    # --- the cyclic exchange ----------------------------------------------------------------
    def observe(self, timeout_s: float | None = None) -> Measurements:
        """This tick's feedback (until `timeout_s`, by default the feedback timeout), measured
        and checked by the compiled tick's own code; stale channels keep their last values."""
        start = self._start_tick()
        self._receive(start + (timeout_s or self._feedback_timeout()))
        self.host.timing[ROUND_TRIP] = time.perf_counter() - start
        self._measure(self.host)
        self.meas = measurements_of(self.host)
        return self.meas

    def disable(self) -> None:
        """Quick stop, then disable voltage, in the cyclic exchange (the drives hold nothing),
        and the exchange that carries the last command to them."""
        for controlword in (cia402.QUICK_STOP, cia402.DISABLE_VOLTAGE):
            self.observe()
            self.hold(controlword)
        self.observe()
        self.host.flags[ENABLED] = 0

    def hold(self, controlword: int) -> None:
        """No current on any drive, with `controlword` (commissioning, pre-roll, disabling)."""
        self.host.permille[:] = 0
        self._send(controlword)
        self._commands_left(time.perf_counter())

    def run_chunk(self, refs, ctl, rows, stop=lambda: False, scale=None, until_fault=True):
        """The ticks of one chunk of references: per tick Python receives, the compiled tick
        measures, checks, controls, encodes and records rows[k], Python sends. `scale`: a
        factor on the currents per tick (the controlled stop's ramp); `until_fault`: a trip
        ends the chunk (not so in the stop). Returns (ticks done, fault code, index)."""
        arrays = (refs.t_s, refs.hip_m, refs.q_ref_rad, refs.qd_ref_radps)
        scale = np.ones(refs.t_s.size) if scale is None else scale
        h, tick, out, head = self.host, self._tick, self._out, self._tick_head()
        code, index, done = OK, -1, refs.t_s.size
        for k in range(refs.t_s.size):
            if k and stop():
                done = k
                break
            start = self._start_tick()
            self._receive(start + self._feedback_timeout())
            in_hand = time.perf_counter()
            h.timing[ROUND_TRIP] = in_hand - start
            code, index = tick(*head, k, arrays, scale[k], in_hand, h, ctl, out, rows[k])
            self._send_tick()
            sent = time.perf_counter()
            self._commands_left(sent)
            row = rows[k]
            row[-4 + LATENESS] = h.timing[LATENESS]
            row[-4 + HOST_WORK] = sent - in_hand
            if code != OK and until_fault:
                done = k + 1
                break
            self.advance()
        self.meas = measurements_of(h)
        return done, code, index

    def _feedback_timeout(self) -> float:
        t = self.hw.timing
        return t.commissioning_timeout_s if self.step_locked else t.feedback_timeout_s

    def _given_up(self) -> bool:
        """Every channel stale past the limit: the link is not waited for (the stop must not
        stall on a dead link)."""
        h = self.host
        return bool(np.all(h.stale[h.present == 1] >= self.hw.timing.stale_ticks_max))

    # --- faults -----------------------------------------------------------------------------
    def _trip(self, code: int, index: int, detail: str) -> None:
        """A trip the link found (Python's): latched like the compiled tick's, first one wins."""
        flags = self.host.flags
        if flags[FAULT_CODE] == OK:
            flags[FAULT_CODE], flags[FAULT_INDEX] = code, index
            self.fault_detail = detail

    def fault(self) -> tuple[int, int]:
        return int(self.host.flags[FAULT_CODE]), int(self.host.flags[FAULT_INDEX])

    def clear_faults(self) -> None:
        self.host.flags[FAULT_CODE], self.host.flags[FAULT_INDEX] = OK, -1
        self.fault_detail = ""

    def describe_fault(self, code: int, index: int) -> str:
        """The sentence of a trip, with the value the compiled tick latched with it."""
        if self.fault_detail:
            return self.fault_detail
        h, value = self.host, float(self.host.fault_value[0])
        t = self.hw.safety
        if code == STALE:
            return f"no fresh feedback from {channel_name(index)} for {int(value)} ticks"
        if code == EMCY:
            return f"EMCY 0x{int(value):04X} from {channel_name(index)}"
        if code == DRIVE_FAULT:
            state = cia402.state_of(int(h.status[index]))
            if state == cia402.State.FAULT:
                return f"{channel_name(index)} reports FAULT"
            shown = state.name if state is not None else hex(int(h.status[index]))
            return f"{channel_name(index)} is {shown}, not OPERATION_ENABLED"
        if code == HEARTBEAT_LOST:
            return f"heartbeat of {channel_name(index)} lost ({value:.2f} s)"
        if code == DEFLECTION:
            return (
                f"{JOINTS[index]} SEA deflection {value:.4f} rad beyond "
                f"{t.sea_deflection_max_rad} rad"
            )
        if code == CURRENT:
            branch = "pb" if index < FIRST_ESB else "esb"
            return (
                f"{branch} current {value:.2f} A above {t.current_margin} × {self.i_max[branch]} A"
            )
        return f"backend fault {code}"

    # --- the schedule -----------------------------------------------------------------------
    def _start_tick(self) -> float:
        start = time.perf_counter()
        if self.last_tick_start is not None:
            self.host.timing[PERIOD] = start - self.last_tick_start
        self.last_tick_start = start
        return start

    def _commands_left(self, sent: float) -> None:
        """The tick's commands left at `sent`: its lateness, and the missed-deadlines trip."""
        if self.deadline is None:
            return
        late = max(0.0, sent - self.deadline)
        self.host.timing[LATENESS] = late
        self.late_ticks = self.late_ticks + 1 if late > 0.5 * self.period_s else 0
        if self.late_ticks >= self.hw.timing.missed_deadlines_max and not self.step_locked:
            self._trip(DEADLINES, -1, f"{self.late_ticks} consecutive missed deadlines")

    def first_feedback(self) -> np.ndarray:
        """The joint angles of the first exchange in which every drive answered (within the
        commissioning timeout); CommissioningError naming the drives that never did."""
        h = self.host
        give_up = time.perf_counter() + self.hw.timing.commissioning_timeout_s
        while True:
            h.stale[:] = 0  # wait for every drive each time, however long it was silent
            meas = self.observe(self.hw.timing.commissioning_timeout_s)
            silent = [CHANNELS[c] for c in range(N_CHANNELS) if h.present[c] and not h.fresh[c]]
            if not silent:
                break
            if time.perf_counter() > give_up:
                raise CommissioningError(f"no cyclic feedback (TPDO) from {', '.join(silent)}")
        h.stale[:] = 0
        self.clear_faults()
        self.last_tick_start = self.deadline = None  # the loop's schedule starts afresh
        self.late_ticks = 0
        return meas.q_rad.copy()

    def advance(self) -> None:
        """Wait for the next tick: sleep, then spin the last `spin_s` (no wait when step-locked)."""
        now = time.perf_counter()
        self.deadline = (self.deadline or now) + self.period_s
        if self.step_locked:
            return
        if self.deadline < now:  # far behind: do not try to catch up in a burst
            self.deadline = now
            return
        sleep = self.deadline - now - self.hw.timing.spin_s
        if sleep > 0:
            time.sleep(sleep)
        while time.perf_counter() < self.deadline:
            continue  # spin: sleep() wakes up too late for the last few hundred µs
