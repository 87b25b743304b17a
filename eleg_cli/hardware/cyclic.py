"""What every hardware backend shares, whatever carries its frames (CANopen, the serial bridge):
the fault codes and their latch, the loop's schedule (sleep, then spin) with its lateness,
current commands clamped to the limits, the electrical power from the motor model, and the
checks of measured deflection, current and drive state (HARDWARE.md, "Safety")."""

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from eleg_cli.config.hardware import Hardware
from eleg_cli.config.schema import Config
from eleg_cli.control.records import Applied, ControlOutput, Measurements
from eleg_cli.control.safety import BACKEND_FAULT, OK
from eleg_cli.errors import ElegError
from eleg_cli.hardware import cia402
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.realtime import pin_thread, tight_timer_slack
from eleg_cli.names import JOINTS

STALE, EMCY, DRIVE_FAULT, HEARTBEAT_LOST, BUS_ERROR, DEADLINES, CURRENT, DEFLECTION = range(
    BACKEND_FAULT, BACKEND_FAULT + 8
)
ENABLE_TICKS_MAX = 3  # ticks a drive may take to show Operation Enabled once commanded
COMMUNICATION_FAULTS = (STALE, HEARTBEAT_LOST, BUS_ERROR, DEADLINES)
DRIVE_FAULTS = (EMCY, DRIVE_FAULT)


class CommissioningError(ElegError):
    """The leg cannot be started safely; nothing was enabled."""

    exit_code = 2


class CyclicBackend:
    """The shared half of a hardware backend; a transport adds `drives` (each with role, bus,
    node_id, fresh, stale_ticks), open, commission, observe, actuate, disable and close."""

    with_truth = False

    def __init__(
        self,
        hw: Hardware,
        hw_file: Path,
        config: Config,
        esb_slots: tuple[str, ...],
        step_locked: bool = False,
    ):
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
        self.fault_code, self.fault_index, self.fault_detail = OK, -1, ""
        self.bus_errors: dict[str, int] = {}  # frames lost to errors the link recovered from
        self.meas: Measurements | None = None
        self.applied: Applied | None = None
        self.deadline: float | None = None
        self.last_tick_start: float | None = None
        self.late_ticks = 0
        self.timing = np.zeros(3)  # period, lateness, round trip (s) of the last tick
        self.enabled = False
        self.enabling_ticks = 0  # ticks since operation was commanded
        self._measured_current = {"pb": np.zeros(3), "esb": np.zeros(len(esb_slots))}
        pb, em = config.power_branch, config.esb_motor
        self.i_max = {"pb": pb.current_max_A, "esb": em.current_max_A}
        self.resistance = {"pb": pb.resistance_ohm, "esb": em.resistance_ohm}
        self.bemf = {
            "pb": pb.torque_constant_Nm_per_A * pb.gear_ratio,
            "esb": em.torque_constant_Nm_per_A * em.ratio_rad_per_m,
        }
        rated = {"pb": hw.scaling.pb_rated_current_A, "esb": hw.scaling.esb_rated_current_A}
        self.permille_per_A = {branch: 1000.0 / amps for branch, amps in rated.items()}

    def zero_output(self) -> ControlOutput:
        n = len(self.esb_slots)
        return ControlOutput(np.zeros(3), np.zeros(n), np.zeros(3), np.zeros(3))

    # --- enabling ---------------------------------------------------------------------------
    def enable(self, confirm: Callable[[], bool] = lambda: True) -> None:
        """Ask; then hand the link to this thread and run the cyclic exchange with the drives
        still Switched On (`preroll_s`: warms every path of the exchange, so that the profile's
        first ticks are not its slowest). The first command of the loop enables operation
        (controlword 0x0F, taken at the drives' next tick), and from then on the exchange must
        not stop for longer than the drives' watchdog."""
        if not confirm():
            raise CommissioningError("not confirmed: the drives were not enabled")
        tight_timer_slack()
        pin_thread(self.hw.timing.loop_cpu)
        self._take_over()
        zero = self.zero_output()
        preroll = 0 if self.step_locked else round(self.hw.timing.preroll_s / self.period_s)
        for _ in range(preroll):
            self.observe()
            self.actuate(zero, controlword=cia402.SWITCH_ON)
            self.advance()
        self.enabled = True
        self.enabling_ticks = 0

    def _take_over(self) -> None:
        """What a transport does before its loop owns the link (CANopen: stop the notifiers)."""

    # --- faults -----------------------------------------------------------------------------
    def _trip(self, code: int, index: int, detail: str) -> None:
        if self.fault_code == OK:  # the first trip latches
            self.fault_code, self.fault_index, self.fault_detail = code, index, detail

    def describe_fault(self, code: int, index: int) -> str:
        return self.fault_detail or f"backend fault {code}"

    def fault(self) -> tuple[int, int]:
        if self.enabled and self.fault_code == OK:
            self._link_faults()
        if self.meas is not None and self.fault_code == OK:
            self._limit_faults(self.meas)
        return self.fault_code, self.fault_index

    def _link_faults(self) -> None:
        """A transport's own supervision (the CAN heartbeats), checked every tick."""

    def _limit_faults(self, meas: Measurements) -> None:
        """SEA deflection and measured currents (in plain floats: three- and two-element
        arrays cost numpy more than Python, and this is on every tick's path)."""
        t = self.hw.safety
        defl = [
            abs(a - b) for a, b in zip(meas.motor_rad.tolist(), meas.q_rad.tolist(), strict=True)
        ]
        worst = max(defl)
        if worst > t.sea_deflection_max_rad:
            j = defl.index(worst)
            self._trip(
                DEFLECTION,
                j,
                f"{JOINTS[j]} SEA deflection {worst:.4f} rad beyond {t.sea_deflection_max_rad} rad",
            )
        for branch, amps in self._measured_current.items():
            limit = t.current_margin * self.i_max[branch]
            for k, a in enumerate(amps.tolist()):
                if abs(a) > limit:
                    self._trip(
                        CURRENT,
                        k,
                        f"{branch} current {a:.2f} A above "
                        f"{t.current_margin} × {self.i_max[branch]} A",
                    )
                    break

    def _still_fresh(self, k: int, d) -> bool:
        """Whether drive `k` answered this tick; `stale_ticks_max` ticks in a row without an
        answer trip the run."""
        if d.fresh:
            d.stale_ticks = 0
            return True
        d.stale_ticks += 1
        if d.stale_ticks >= self.hw.timing.stale_ticks_max:
            self._trip(STALE, k, f"no fresh feedback from {d.role} for {d.stale_ticks} ticks")
        return False

    def _previous(self) -> Measurements:
        """The last tick's measurements (zeros before the first): a stale drive keeps its."""
        if self.meas is not None:
            return self.meas
        n = len(self.esb_slots)
        return Measurements(*(np.zeros(k) for k in (3, 3, 3, 3, n, n, n)), 0.0)

    def _check_state(self, k: int, role: str, state: State | None, status: int) -> None:
        """Once enabled, a drive must show Operation Enabled (within ENABLE_TICKS_MAX ticks of
        being commanded), and FAULT trips at once."""
        if not self.enabled:
            return
        if state == State.FAULT:
            self._trip(DRIVE_FAULT, k, f"{role} reports FAULT")
        elif state != State.OPERATION_ENABLED and self.enabling_ticks > ENABLE_TICKS_MAX:
            shown = state.name if state else hex(status)
            self._trip(DRIVE_FAULT, k, f"{role} is {shown}, not OPERATION_ENABLED")

    # --- commands and power -----------------------------------------------------------------
    def _permille(self, branch: str, amps: float) -> float:
        """A current command clamped to its limit, in ‰ of the rated current (NaN: none)."""
        limit = self.i_max[branch]
        amps = 0.0 if amps != amps else max(-limit, min(limit, amps))
        return amps * self.permille_per_A[branch]

    def _applied(self) -> Applied:
        """What the drives delivered: the measured winding currents, and v = R i + kₑ ω from
        the motor model (the paper's electrical power), so that energy means what it means in
        a simulated run."""
        meas = self.meas
        i_pb, i_esb = self._measured_current["pb"], self._measured_current["esb"]
        v_pb = self.resistance["pb"] * i_pb + self.bemf["pb"] * meas.motor_radps
        v_esb = self.resistance["esb"] * i_esb + self.bemf["esb"] * meas.slider_mps
        self.applied = Applied(i_pb, v_pb, i_esb, v_esb)
        return self.applied

    # --- the schedule -----------------------------------------------------------------------
    def _start_tick(self) -> float:
        start = time.perf_counter()
        if self.last_tick_start is not None:
            self.timing[0] = start - self.last_tick_start
        self.last_tick_start = start
        return start

    def _commands_left(self, sent: float) -> None:
        """The tick's commands left at `sent`: its lateness, and the missed-deadlines trip."""
        if self.deadline is None:
            return
        self.timing[1] = max(0.0, sent - self.deadline)
        late = self.timing[1] > 0.5 * self.period_s
        self.late_ticks = self.late_ticks + 1 if late else 0
        if self.late_ticks >= self.hw.timing.missed_deadlines_max and not self.step_locked:
            self._trip(DEADLINES, -1, f"{self.late_ticks} consecutive missed deadlines")

    def first_feedback(self) -> np.ndarray:
        """The joint angles of the first exchange in which every drive answered (within the
        commissioning timeout); CommissioningError naming the drives that never did."""
        give_up = time.perf_counter() + self.hw.timing.commissioning_timeout_s
        while True:
            for d in self.drives:
                d.stale_ticks = 0  # wait for every drive each time, however long it was silent
            meas = self.observe(self.hw.timing.commissioning_timeout_s)
            silent = [d.role for d in self.drives if not d.fresh]
            if not silent:
                break
            if time.perf_counter() > give_up:
                raise CommissioningError(f"no cyclic feedback (TPDO) from {', '.join(silent)}")
        for d in self.drives:
            d.stale_ticks = 0
        self.fault_code, self.fault_index, self.fault_detail = OK, -1, ""
        self.last_tick_start = self.deadline = None  # the loop's schedule starts afresh
        self.late_ticks = 0
        return meas.q_rad.copy()

    def record_truth(self, row: np.ndarray) -> None:
        """The backend's own columns: tick period, lateness and round trip (s)."""
        row[:3] = self.timing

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
