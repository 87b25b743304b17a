"""`eleg run-hardware`: the controllers and profile of `simulate` on a real (or emulated) leg,
through the backend of its transport (CANopen, or the serial bridge), recorded into the same
run directory as a simulation."""

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from eleg_cli import names
from eleg_cli.backend import create_backend
from eleg_cli.config.hardware import Hardware
from eleg_cli.config.loader import dump_toml
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.controller import initial_controller_state
from eleg_cli.control.params import control_params
from eleg_cli.control.profile import References, StartRamp, references_for
from eleg_cli.control.safety import OK, SafetyLimits, safety_limits
from eleg_cli.hardware.cyclic import (
    COMMUNICATION_FAULTS,
    DRIVE_FAULTS,
    CommissioningError,
    CyclicBackend,
)
from eleg_cli.hardware.realtime import cpus_except, without_gc_pauses
from eleg_cli.loop import (
    CHUNK_TICKS,
    Controller,
    StopRequest,
    controlled_stop,
    describe_outcome,
    run_loop,
)
from eleg_cli.model.params import actuator_params, esb_slots
from eleg_cli.pipelines.recording import chunk_recorder, recorder_kwargs
from eleg_cli.pipelines.simulate import finite_or_none, new_accumulator
from eleg_cli.store import layout
from eleg_cli.store.layout import SIGNALS_RATE_HZ
from eleg_cli.store.recorder import RecorderError, describe_os_error
from eleg_cli.store.recorder_process import RecorderProcess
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
) -> CyclicBackend:
    """The backend of the config's transport: CAN buses, or the serial bridge."""
    kwargs = {"hw": hw, "hw_file": hw_file, "config": config, "step_locked": step_locked}
    kwargs["esb_slots"] = esb_slots(config)
    if hw.serial is not None:
        return create_backend("serial", **kwargs)
    return create_backend("canopen", **kwargs, buses=buses)


def commissioning_report(backend: CyclicBackend) -> dict:
    return {
        "buses": [
            {"bus": b.bus, "drives": b.drives, "load": round(b.load, 4)} for b in backend.loads
        ],
        "nodes": [{"role": d.role, "bus": d.bus, "node_id": d.node_id} for d in backend.drives],
    }


def run_hardware(
    config: Config,
    profile: Profile,
    hw: Hardware,
    hw_file: Path,
    out_root: Path,
    command: list[str],
    duration_s: float | None = None,
    stop: StopRequest | None = None,
    dry_run: bool = False,
    confirm: Callable[[], bool] = lambda: True,
    step_locked: bool = False,
    buses: dict | None = None,
    on_start: Callable[[RunDir, int], None] | None = None,
    label: str | None = None,
    log_rate_hz: float = SIGNALS_RATE_HZ,
) -> HardwareOutcome:
    """Commission, check, run the profile, stop under control, and write the run directory
    (`label`: how tables and figures name it; `log_rate_hz`: of the log's /eleg/* topics)."""
    stop = stop if stop is not None else StopRequest()
    slots = esb_slots(config)
    refs = references_for(config, profile, duration_s)
    backend = hardware_backend(hw, hw_file, config, step_locked, buses)
    controller = Controller(
        control_params(config),
        initial_controller_state(np.zeros(len(slots))),
        hardware_limits(config, hw),
        actuator_params(config),
    )
    backend.prepare(controller, len(names.columns(slots, with_truth=False)))
    try:
        backend.open()
        backend.commission()
        report = commissioning_report(backend)
        if dry_run:
            return HardwareOutcome(None, {}, "commissioned", None, 0, report)
        with without_gc_pauses():  # from before enabling: a collection takes ~ the watchdog
            return _run(
                config,
                profile,
                hw,
                backend,
                refs,
                out_root,
                command,
                stop,
                on_start,
                report,
                confirm,
                label,
                log_rate_hz,
            )
    finally:
        backend.close()


def _start_check(
    backend: CyclicBackend, first: References, hw: Hardware, leg: tuple[float, float]
) -> StartRamp | None:
    """Every drive must answer. A leg within 3° of the profile's first pose starts at once; one
    farther off but within `safety.start_ramp_max_deg` is first ramped there from where it is
    (the ramp to run); farther than that is refused."""
    q = backend.first_feedback()
    err = np.abs(q - first.q_ref_rad[0])
    if err.max() <= START_POSE_TOLERANCE_RAD:
        return None
    if err.max() <= np.radians(hw.safety.start_ramp_max_deg):
        return StartRamp(q, first, backend.period_s, *leg, hw.safety.start_ramp_speed_radps)
    backend.disable()
    j = int(err.argmax())
    raise CommissioningError(
        f"the leg is too far from the profile's first pose to ramp there: {names.JOINTS[j]} "
        f"measured {np.degrees(q[j]):.1f}°, first pose {np.degrees(first.q_ref_rad[0, j]):.1f}° "
        f"(safety.start_ramp_max_deg = {hw.safety.start_ramp_max_deg:g}): move it closer first"
    )


def _run(
    config,
    profile,
    hw,
    backend,
    refs,
    out_root,
    command,
    stop,
    on_start,
    report,
    confirm,
    label,
    log_rate_hz,
):
    slots = backend.esb_slots
    groups = names.signal_groups(slots, with_truth=False)
    columns = names.columns(slots, with_truth=False)
    index = {c: i for i, c in enumerate(columns)}
    run = RunDir.create(out_root, config.name, backend.name, command, label)
    config_toml, profile_toml = dump_toml(config), dump_toml(profile)
    hw_toml = dump_toml(hw)
    run.write(layout.CONFIG, config_toml)
    run.write(layout.PROFILE, profile_toml)
    run.write("hardware.toml", hw_toml)
    run.metadata["hardware"] = {"name": hw.name, **report}
    run.save_metadata()
    texts = {"config.toml": config_toml, "profile.toml": profile_toml, "hardware.toml": hw_toml}
    # the writer runs in a process of its own: its GIL is not the loop's (recorder_process.py)
    kwargs = recorder_kwargs(
        run, config, profile, backend.name, columns, groups, texts, log_rate_hz
    )
    run.write(layout.URDF, kwargs["robot"].urdf)
    recorder = RecorderProcess(
        CHUNK_TICKS,
        len(columns),
        kwargs,
        partial(hardware_consumers, slots, refs.period_s, index),
        cpus=cpus_except(hw.timing.loop_cpu),
    )
    if on_start is not None:
        on_start(run, refs.n_ticks)  # signals now ask for a controlled stop
    try:
        backend.enable(confirm)
        leg = (refs.shank_m, refs.thigh_m)
        ramp = _start_check(backend, refs.chunk(0, 1), hw, leg)  # the loop follows: no SYNC gap
    except BaseException as e:
        recorder.close()
        run.finish("failed", str(e), ticks=0)
        raise
    controller = Controller(
        control_params(config),
        initial_controller_state(backend.meas.slider_m.copy()),  # p_ref(0) = measured p
        hardware_limits(config, hw),
        actuator_params(config),
    )
    record = chunk_recorder(recorder, refs)

    try:
        outcome, ramp_ticks, ran = None, 0, refs
        if ramp is not None:  # t < 0: into the first pose, recorded, then the profile
            outcome = run_loop(
                backend,
                controller,
                ramp,
                chunk_recorder(recorder, ramp),
                len(columns),
                stop,
            )
            ramp_ticks, ran = outcome.ticks, ramp
            if outcome.code == OK and not outcome.stopped:
                outcome, ran = None, refs
        if outcome is None:
            outcome = run_loop(backend, controller, refs, record, len(columns), stop)
        exit_code, status, reason = 0, "completed", None
        last_t = ran.chunk(max(outcome.ticks - 1, 0), max(outcome.ticks, 1)).t_s
        end_t = float(last_t[0]) if outcome.ticks else 0.0
        if outcome.code != OK:
            status, exit_code = "failed", exit_code_of(outcome.code)
            reason = f"t = {end_t:.3f} s: " + describe_outcome(
                backend, outcome, controller, slots, backend.meas
            )
        elif outcome.stopped:
            status, exit_code = "aborted", 0
            reason = f"interrupted by {stop.reason} at t = {end_t:.3f} s"
        if status != "completed":
            recorder.add_events([{"t_s": end_t, "kind": "fault", "message": reason}])
        last = ran.chunk(max(outcome.ticks - 1, 0), max(outcome.ticks, 1))
        hold = replace(last, q_ref_rad=backend.meas.q_rad.reshape(1, 3).copy())
        stop_ticks = controlled_stop(
            backend, controller, hold, hw.safety.stop_ramp_s, record, len(columns)
        )
        backend.disable()
        recorder.add_events(
            [{"t_s": end_t + stop_ticks * refs.period_s, "kind": "status", "message": status}]
        )
        recorder.close()
    except RecorderError as e:
        status, reason, exit_code = "failed", str(e), 1
        with contextlib.suppress(RecorderError):
            recorder.close()
    except BaseException as e:
        with contextlib.suppress(RecorderError):
            recorder.close()  # what was sent is still written
        run.finish("failed", f"{type(e).__name__}: {e}", ticks=recorder.rows_written)
        raise
    results = recorder.results or {"summary": {}, "timing": {}}
    summary = finite_or_none(
        {
            **results["summary"],
            "status": status,
            "failure_reason": reason,
            "timing": results["timing"],
            "bus_errors": dict(backend.bus_errors),  # error frames recovered from, per bus
        }
    )
    run.release_reserve()  # the summary and the final metadata fit even on a full disk
    try:
        run.write_json(layout.SUMMARY, summary)
    except OSError as e:
        status, reason = "failed", f"writing {layout.SUMMARY} failed: {describe_os_error(e)}"
    run.metadata["timing"] = summary["timing"]
    run.metadata["bus_errors"] = summary["bus_errors"]
    # profile_ticks: the ticks of the profile proper; the controlled stop follows them
    run.finish(
        status,
        reason,
        ticks=recorder.rows_written,
        start_ramp_ticks=ramp_ticks,
        profile_ticks=outcome.ticks if ran is refs else 0,
    )
    return HardwareOutcome(run, summary, status, reason, exit_code, report)


def hardware_consumers(slots, period_s: float, index: dict[str, int]):
    """What the recorder's process computes from every chunk: the energy summary and the
    timing statistics (returned by the finisher when the recorder closes)."""
    acc = new_accumulator(slots, period_s)
    timing = TimingStats(index)
    consumers = (lambda rows: acc.feed_rows(rows, index), timing.feed)
    return consumers, lambda: {"summary": acc.summary(), "timing": timing.summary()}


class TimingStats:
    """Per-tick period, lateness and round trip: percentiles and missed deadlines of a run."""

    def __init__(self, column_index: dict[str, int]):
        self.cols = [column_index[c] for c in names.TIMING]
        self.chunks: list[np.ndarray] = []  # three float32 per tick: small even for hours

    def feed(self, rows: np.ndarray) -> None:
        self.chunks.append(rows[:, self.cols].astype(np.float32))

    def summary(self) -> dict:
        if not self.chunks:
            return {}
        t = np.concatenate(self.chunks)
        period, late, trip, work = t[1:, 0], t[:, 1], t[:, 2], t[:, 3]
        nominal = float(np.median(period)) if period.size else float("nan")
        out = {"ticks": int(len(t)), "missed_deadlines": int(np.sum(late > 0.5 * nominal))}
        out["missed_deadlines_fraction"] = out["missed_deadlines"] / max(len(t), 1)
        for name, x in (
            ("period_s", period),
            ("lateness_s", late),
            ("round_trip_s", trip),
            ("host_work_s", work),
        ):
            if x.size:
                out[name] = {
                    "p50": float(np.percentile(x, 50)),
                    "p99": float(np.percentile(x, 99)),
                    "max": float(np.max(x)),
                }
        return out
