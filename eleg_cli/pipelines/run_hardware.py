"""`eleg run-hardware`: the controllers and profile of `simulate` on a real (or emulated) leg,
through the backend of its transport (CANopen, or the serial bridge), recorded into the same
run directory as a simulation."""

from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from eleg_cli import names
from eleg_cli.backend import Backend, create_backend
from eleg_cli.config.hardware import Hardware
from eleg_cli.config.loader import dump_toml
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.controller import initial_controller_state
from eleg_cli.control.params import control_params
from eleg_cli.control.profile import Precomputed, References, StartRamp, references_for
from eleg_cli.control.safety import OK, SafetyLimits, safety_limits
from eleg_cli.errors import StoppedBeforeStart
from eleg_cli.hardware.cyclic import (
    COMMUNICATION_FAULTS,
    DRIVE_FAULTS,
    CommissioningError,
)
from eleg_cli.hardware.realtime import cpus_except, helpers_kept_off, without_gc_pauses
from eleg_cli.loop import (
    Controller,
    controlled_stop,
    describe_outcome,
    run_loop,
)
from eleg_cli.model.params import actuator_params, esb_slots
from eleg_cli.pipelines.recording import PROFILE, HardwareRecord, RecordedRun, RunSettings
from eleg_cli.store.recorder import RecorderError
from eleg_cli.store.rundir import RunDir

EXIT_SAFETY, EXIT_COMMUNICATION, EXIT_DRIVE = 3, 4, 5
START_POSE_TOLERANCE_RAD = np.radians(3.0)


@dataclass
class HardwareOutcome:
    run: RunDir | None
    summary: dict
    status: str  # completed | failed | aborted | commissioned (a dry run)
    failure: str | None
    exit_code: int
    report: dict = field(default_factory=dict)


def hardware_limits(config: Config, hw: Hardware) -> SafetyLimits:
    """The config's limits, tightened by the hardware's joint-limit margin."""
    lim = safety_limits(config)
    margin = np.radians(hw.safety.joint_limit_margin_deg)
    return lim._replace(q_min=lim.q_min + margin, q_max=lim.q_max - margin)


def exit_code_of(code: int) -> int:
    if code in COMMUNICATION_FAULTS:
        return EXIT_COMMUNICATION
    if code in DRIVE_FAULTS:
        return EXIT_DRIVE
    return EXIT_SAFETY


def hardware_backend(
    hw: Hardware, hw_file: Path, config: Config, step_locked: bool, buses: dict | None
) -> Backend:
    """The backend of the config's transport: CAN buses, or the serial bridge."""
    kwargs = {"hw": hw, "hw_file": hw_file, "config": config, "step_locked": step_locked}
    kwargs["esb_slots"] = esb_slots(config)
    if hw.serial is not None:
        return create_backend("serial", **kwargs)
    return create_backend("canopen", **kwargs, buses=buses)


def commissioning_report(backend: Backend) -> dict:
    return {
        "buses": [
            {"bus": b.bus, "drives": b.drives, "load": round(b.load, 4)} for b in backend.loads
        ],
        "nodes": [{"role": d.role, "bus": d.bus, "node_id": d.node_id} for d in backend.drives],
    }


@dataclass(frozen=True)
class HardwareOptions:
    """How run-hardware meets the leg: stop after commissioning (`dry_run`), ask before
    enabling (`confirm`), one period per exchange (`step_locked`: tests, commissioning), buses
    already opened by the caller (tests)."""

    dry_run: bool = False
    confirm: Callable[[], bool] = lambda: True
    step_locked: bool = False
    buses: dict | None = None


def new_controller(config: Config, hw: Hardware, pretension_m: np.ndarray) -> Controller:
    """The controller of `simulate` with the hardware's limits, p_ref(0) = `pretension_m`."""
    return Controller(
        control_params(config),
        initial_controller_state(pretension_m),
        hardware_limits(config, hw),
        actuator_params(config),
    )


def run_hardware(
    config: Config,
    profile: Profile,
    hw: Hardware,
    hw_file: Path,
    settings: RunSettings,
    options: HardwareOptions = HardwareOptions(),  # noqa: B008 - frozen
) -> HardwareOutcome:
    """Commission, check, run the profile, stop under control, and write the run directory."""
    refs = Precomputed(references_for(config, profile, settings.duration_s))
    backend = hardware_backend(hw, hw_file, config, options.step_locked, options.buses)
    n_columns = len(names.columns(backend.esb_slots, with_truth=False))
    backend.prepare(new_controller(config, hw, np.zeros(len(backend.esb_slots))), n_columns)
    try:
        backend.open()
        backend.commission()
        report = commissioning_report(backend)
        if options.dry_run:
            return HardwareOutcome(None, {}, "commissioned", None, 0, report)
        # asked before the run directory exists: a signal at the question ends the command
        if not options.confirm():
            raise CommissioningError("not confirmed: the drives were not enabled")
        loop_cpu = hw.timing.loop_cpu
        record = HardwareRecord(dump_toml(hw), {"name": hw.name, **report}, cpus_except(loop_cpu))
        with without_gc_pauses():  # from before enabling: a collection takes ~ the watchdog
            with RecordedRun(config, profile, backend, settings, refs.n_ticks, record) as rec:
                rec.extra["bus_errors"] = backend.bus_errors  # error frames recovered from
                # in real time the loop's CPU is its own (step-locked, nothing is moved)
                real_time = nullcontext() if options.step_locked else helpers_kept_off(loop_cpu)
                with real_time:
                    _run(backend, config, hw, refs, rec)
        return HardwareOutcome(rec.run, rec.summary, rec.status, rec.reason, rec.exit_code, report)
    finally:
        backend.close()


def _start_check(
    backend: Backend, first: References, hw: Hardware, leg: tuple[float, float]
) -> Precomputed | None:
    """Every drive must answer. A leg within 3° of the profile's first pose starts at once; one
    farther off but within `safety.start_ramp_max_deg` is first ramped there from where it is
    (the ramp to run); farther than that is refused."""
    q = backend.first_feedback()
    err = np.abs(q - first.q_ref_rad[0])
    if err.max() <= START_POSE_TOLERANCE_RAD:
        return None
    if err.max() <= np.radians(hw.safety.start_ramp_max_deg):
        ramp = StartRamp(q, first, backend.period_s, *leg, hw.safety.start_ramp_speed_radps)
        return Precomputed(ramp)
    backend.disable()
    j = int(err.argmax())
    raise CommissioningError(
        f"the leg is too far from the profile's first pose to ramp there: {names.JOINTS[j]} "
        f"measured {np.degrees(q[j]):.1f}°, first pose {np.degrees(first.q_ref_rad[0, j]):.1f}° "
        f"(safety.start_ramp_max_deg = {hw.safety.start_ramp_max_deg:g}): move it closer first"
    )


def _run(backend: Backend, config: Config, hw: Hardware, refs, rec: RecordedRun):
    """Enable; run the profile (after a start ramp, for a leg off its first pose); stop under
    control, disable and end the record. If the recorder fails (a full disk), the leg is still
    stopped under control before the error ends the run. A stop asked for before the first tick
    (a signal while the run directory is set up, in the pre-roll or the start check) never
    enables the drives: their first command would enable operation, only for the controlled
    stop to ramp them down again."""
    stop = rec.settings.stop
    if stop():
        raise StoppedBeforeStart(stop.reason, stop.exit_code)
    backend.enable()
    leg = (refs.shank_m, refs.thigh_m)
    ramp = _start_check(backend, refs.chunk(0, 1), hw, leg)  # the loop follows: no SYNC gap
    if stop():  # the drives are still Switched On: walk them down
        backend.disable()
        raise StoppedBeforeStart(stop.reason, stop.exit_code)
    controller = new_controller(config, hw, backend.meas.slider_m.copy())  # p_ref(0) = p
    ramp_ticks, ran = 0, refs
    n_columns, record = len(rec.columns), rec.recorder_for(refs)
    # chunks are smaller when watched live; one row buffer for all of them (the recorder
    # process copies a chunk out before `record` returns): no fresh pages between two ticks
    chunk_ticks = rec.settings.chunk_ticks(refs.period_s)
    loop = partial(run_loop, backend, controller, n_columns=n_columns, stop=stop)
    loop = partial(loop, reuse_rows=True, chunk_ticks=chunk_ticks)
    try:
        outcome = None
        if ramp is not None:  # t < 0: into the first pose, recorded, then the profile
            rec.set_phase("start_ramp")
            ramp_record = rec.recorder_for(ramp)
            outcome = loop(ramp, ramp_record)
            ramp_ticks, ran = outcome.ticks, ramp
            if outcome.code == OK and not outcome.stopped:
                outcome, ran = None, refs
        if outcome is None:
            rec.set_phase(PROFILE)
            outcome = loop(refs, record)
    except RecorderError:  # nothing more can be recorded (`len`: rows go nowhere)
        hold = replace(refs.chunk(0, 1), q_ref_rad=backend.meas.q_rad.reshape(1, 3).copy())
        controlled_stop(backend, controller, hold, hw.safety.stop_ramp_s, len, n_columns)
        backend.disable()
        raise
    status, reason, exit_code, end_t = _ending(backend, controller, outcome, ran, stop)
    if status != "completed":
        rec.add_events([{"t_s": end_t, "kind": "fault", "message": reason}])
    last = ran.chunk(max(outcome.ticks - 1, 0), max(outcome.ticks, 1))
    hold = replace(last, q_ref_rad=backend.meas.q_rad.reshape(1, 3).copy())
    rec.set_phase("controlled_stop")
    stop_ticks = controlled_stop(
        backend, controller, hold, hw.safety.stop_ramp_s, record, n_columns
    )
    backend.disable()
    # profile_ticks: the ticks of the profile proper; the controlled stop follows them
    profile_ticks = outcome.ticks if ran is refs else 0
    t_end = end_t + stop_ticks * refs.period_s
    rec.end(
        status, reason, t_end, exit_code, start_ramp_ticks=ramp_ticks, profile_ticks=profile_ticks
    )


def _ending(backend, controller, outcome, ran, stop) -> tuple[str, str | None, int, float]:
    """(status, reason, exit code, time of the last tick) of the profile's loop."""
    last_t = ran.chunk(max(outcome.ticks - 1, 0), max(outcome.ticks, 1)).t_s
    end_t = float(last_t[0]) if outcome.ticks else 0.0
    if outcome.code != OK:
        cause = describe_outcome(backend, outcome, controller, backend.esb_slots, backend.meas)
        return "failed", f"t = {end_t:.3f} s: {cause}", exit_code_of(outcome.code), end_t
    if outcome.stopped:
        return "aborted", f"interrupted by {stop.reason} at t = {end_t:.3f} s", 0, end_t
    return "completed", None, 0, end_t
