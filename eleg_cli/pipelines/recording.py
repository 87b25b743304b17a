"""One recorded run, whatever runs inside it (`simulate`, `run-hardware`, a sweep point that
keeps its run): the settings a user chose, the run directory and its metadata, the streaming
recorder (a thread, or a process for a loop that must keep a deadline) with the run's identity,
config texts and summary consumers, the per-chunk callback that puts each profile segment's
start event in the log before the chunk that reaches it, the summary and the final status."""

import contextlib
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from eleg_cli import __version__, names
from eleg_cli.analysis.accumulate import RunAccumulator
from eleg_cli.config.loader import dotted_values, dump_toml
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.profile import ReferenceStream
from eleg_cli.errors import ElegError, StoppedBeforeStart
from eleg_cli.loop import CHUNK_TICKS
from eleg_cli.model.params import leg_params
from eleg_cli.model.urdf import leg_urdf
from eleg_cli.names import Group
from eleg_cli.stop import StopRequest
from eleg_cli.store import layout
from eleg_cli.store.layout import SIGNALS_RATE_HZ
from eleg_cli.store.live import LIVE_RATE_HZ, LiveAddress, LiveError
from eleg_cli.store.mcap_log import Robot
from eleg_cli.store.recorder import Recorder, RecorderError, describe_os_error
from eleg_cli.store.recorder_process import RecorderProcess
from eleg_cli.store.rundir import RunDir

SQUAT_WINDOW_S = (80.0, 120.0)


@dataclass(frozen=True)
class RunSettings:
    """What a user chose about a run besides its config and profile: where it goes, what it
    is called, how much of the profile, how often the log's signals, and the CLI's hooks (a
    stop request, armed by `on_start(run, ticks)`; progress in ticks); whether it is served
    live (`live`) and, for a simulation, paced at `pace` × real time (None: as fast as it
    goes)."""

    out_root: Path
    command: list[str]
    duration_s: float | None = None
    label: str | None = None
    log_rate_hz: float = SIGNALS_RATE_HZ  # of the log's /eleg/* topics; inf: every tick
    stop: StopRequest = field(default_factory=StopRequest)
    on_start: Callable[[RunDir, int], None] | None = None
    on_progress: Callable[[int], None] | None = None
    live: LiveAddress | None = None
    pace: float | None = None

    def chunk_ticks(self, period_s: float) -> int:
        """Ticks the loop hands the recorder at once: CHUNK_TICKS, or one live frame's worth
        (1 / the live rate) when the run is watched or paced, so that a viewer sees it move
        smoothly; the recorder gathers those into parts of CHUNK_TICKS."""
        if self.live is None and self.pace is None:
            return CHUNK_TICKS
        rate = self.live.rate_hz if self.live is not None else LIVE_RATE_HZ
        return max(1, min(CHUNK_TICKS, int(1.0 / (rate * period_s) + 1e-9)))


@dataclass(frozen=True)
class HardwareRecord:
    """What a hardware run adds to its record: its hardware config's TOML, what commissioning
    found (for metadata.json) and the CPUs its writer process may use (None: any)."""

    hardware_toml: str
    report: dict
    writer_cpus: set[int] | None = None


def finite_or_none(value):
    """JSON-safe numbers: NaN and ±inf become None (null), containers recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [finite_or_none(v) for v in value]
    return value


def new_accumulator(esb_slots: tuple[str, ...], period_s: float) -> RunAccumulator:
    """The summary accumulator of a run with these ESBs at this control period."""
    return RunAccumulator(names.motors(esb_slots), period_s, SQUAT_WINDOW_S)


PROFILE = "profile"
HARDWARE_PHASES = ("start_ramp", "controlled_stop")  # before and after a hardware run's profile


class PhasedSummary:
    """The summary of each phase of a run, fed chunk by chunk: the profile's is the run's
    headline (what `analyze` and `simulate` report); a hardware run's start ramp and controlled
    stop each add their duration and consumed energy (`controlled_stop_s`,
    `controlled_stop_energy_consumed_J`). `set_phase` comes from the recorder, in order with
    the rows."""

    def __init__(self, slots, period_s: float, index: dict[str, int], phases=()):
        self.index = index
        self.new = partial(new_accumulator, slots, period_s)
        self.phases = {PROFILE: self.new(), **{p: self.new() for p in phases}}
        self.current = self.phases[PROFILE]

    def set_phase(self, phase: str) -> None:
        self.current = self.phases.setdefault(phase, self.new())

    def __call__(self, rows: np.ndarray) -> None:
        self.current.feed_rows(rows, self.index)

    def summary(self) -> dict:
        out = self.phases[PROFILE].summary()
        for phase, acc in self.phases.items():
            if phase != PROFILE:
                part = acc.summary()
                out[f"{phase}_s"] = part["duration_s"]
                out[f"{phase}_energy_consumed_J"] = part["energy_consumed_J"]
        return out


def summary_consumers(slots, period_s: float, index: dict[str, int], timing: bool):
    """What the recorder computes from every chunk: the energy summary per phase, and a
    hardware run's (`timing`) tick timing statistics over every tick. Returns (consumers,
    finisher); the finisher gives {"summary": …, "timing": …}. A `partial` of it is the
    factory a writer process builds them with."""
    summary = PhasedSummary(slots, period_s, index, HARDWARE_PHASES if timing else ())
    stats = TimingStats(index) if timing else None
    consumers = [summary] + ([stats.feed] if stats is not None else [])
    return tuple(consumers), lambda: {
        "summary": summary.summary(),
        "timing": stats.summary() if stats is not None else {},
    }


class TimingStats:
    """Per-tick period, lateness, round trip and host work: percentiles and missed deadlines."""

    def __init__(self, column_index: dict[str, int]):
        self.cols = [column_index[c] for c in names.TIMING]
        self.chunks: list[np.ndarray] = []  # four float32 per tick: small even for hours

    def feed(self, rows: np.ndarray) -> None:
        self.chunks.append(rows[:, self.cols].astype(np.float32))

    def summary(self) -> dict:
        if not self.chunks:
            return {}
        t = np.concatenate(self.chunks)
        period = t[1:, 0]
        nominal = float(np.median(period)) if period.size else float("nan")
        out = {"ticks": int(len(t)), "missed_deadlines": int(np.sum(t[:, 1] > 0.5 * nominal))}
        out["missed_deadlines_fraction"] = out["missed_deadlines"] / max(len(t), 1)
        series = (period, t[:, 1], t[:, 2], t[:, 3])
        for name, x in zip(
            ("period_s", "lateness_s", "round_trip_s", "host_work_s"), series, strict=True
        ):
            if x.size:
                out[name] = {
                    "p50": float(np.percentile(x, 50)),
                    "p99": float(np.percentile(x, 99)),
                    "max": float(np.max(x)),
                }
        return out


class RecordedRun:
    """A run directory from its creation to its final status, around whatever runs the ticks:

        with RecordedRun(config, profile, backend, settings, n_ticks) as rec:
            ...  # the loop, recording through rec.recorder_for(refs)
            rec.end(status, reason, t_s)

    On entering: the directory (`running`), config, profile (and hardware) TOML, URDF, the
    recorder, then `settings.on_start`. `end` closes the recorder, writes `summary.json` and
    the status, and sets the run's `exit_code` (0 unless it failed; the code given for a
    failure, 1 by default and for a recorder error; a signal's code is the CLI's). A recorder
    error (a full disk) inside ends the run `failed` with its cause and is not raised again
    (`status` says so); a refusal before the first row (exit code 2: not confirmed, no terminal
    to ask on, a leg too far from its first pose) removes the directory, which holds nothing;
    any other exception ends it `failed` naming it, with every chunk sent so far written, and
    goes on."""

    def __init__(
        self, config, profile, backend, settings: RunSettings, n_ticks: int, hardware=None,
        plant: Config | None = None,
    ):  # fmt: skip
        self.config, self.profile, self.backend = config, profile, backend
        self.plant = plant  # the simulated leg, where it differs from `config` (--plant-set)
        self.settings, self.n_ticks, self.hardware = settings, n_ticks, hardware
        self.columns = names.columns(backend.esb_slots, backend.with_truth)
        self.groups = names.signal_groups(backend.esb_slots, backend.with_truth)
        self.run: RunDir | None = None
        self.recorder: Recorder | RecorderProcess | None = None
        self.summary: dict = {}
        self.status, self.reason = "running", None
        self.recorder_failed = False  # the run ended on a recorder error (a full disk)
        self.exit_code = 1  # until the run ends otherwise
        self.extra: dict = {}  # more of summary.json and metadata.json (bus errors), kept live

    def __enter__(self) -> "RecordedRun":
        s, config, hw = self.settings, self.config, self.hardware
        self.run = run = RunDir.create(
            s.out_root, config.name, self.backend.name, s.command, s.label
        )
        s.stop.setting_up(run.path)  # until on_start: a signal removes it, and ends the command
        texts = {"config.toml": dump_toml(config), "profile.toml": dump_toml(self.profile)}
        run.write(layout.CONFIG, texts["config.toml"])
        run.write(layout.PROFILE, texts["profile.toml"])
        if self.plant is not None:
            texts["plant.toml"] = dump_toml(self.plant)
            run.write(layout.PLANT, texts["plant.toml"])
            run.metadata["plant_differs"] = plant_difference(config, self.plant)
            run.save_metadata()
        if hw is not None:
            texts["hardware.toml"] = hw.hardware_toml
            run.write("hardware.toml", hw.hardware_toml)
            run.metadata["hardware"] = hw.report
            run.save_metadata()
        kwargs = recorder_kwargs(
            run, config, self.profile, self.backend.name, self.columns, self.groups, texts,
            s.log_rate_hz, s.live, self.plant,
        )  # fmt: skip
        run.write(layout.URDF, kwargs["robot"].urdf)
        index = {c: i for i, c in enumerate(self.columns)}
        period = config.simulation.control_period_s
        factory = partial(summary_consumers, self.backend.esb_slots, period, index, hw is not None)
        try:
            if hw is None:
                consumers, self._finisher = factory()
                self.recorder = Recorder(**kwargs, consumers=consumers)
            else:  # the writer in a process of its own: its GIL is not the loop's
                self.recorder = RecorderProcess(
                    CHUNK_TICKS, len(self.columns), kwargs, factory, cpus=hw.writer_cpus
                )
                self._finisher = None
        except LiveError:  # the port was taken since it was checked: nothing has run
            shutil.rmtree(run.path, ignore_errors=True)
            raise
        s.stop.setting_up(None)
        if s.on_start is not None:
            s.on_start(run, self.n_ticks)
        return self

    def recorder_for(self, refs: ReferenceStream) -> Callable[[np.ndarray], None]:
        """The loop's `record` for a run through `refs` (its segment events, its progress)."""
        return chunk_recorder(self.recorder, refs, self.settings.on_progress)

    def add_events(self, events: list[dict]) -> None:
        self.recorder.add_events(events)

    def set_phase(self, phase: str) -> None:
        """The rows recorded from now on are `phase`'s (PhasedSummary)."""
        self.recorder.set_phase(phase)

    def end(self, status: str, reason: str | None, t_s: float, failure_code: int = 1, **meta):
        """The run's status event at `t_s`, then the recorder closed, `summary.json` and the
        final status written (with `meta` in metadata.json); `failure_code`: the exit code if
        it failed."""
        self.add_events([{"t_s": t_s, "kind": "status", "message": status}])
        try:
            self.recorder.close()
        except RecorderError as e:
            status, reason, self.recorder_failed = "failed", str(e), True
        self._finish(status, reason, meta)
        failed = self.status == "failed"
        self.exit_code = (1 if self.recorder_failed else failure_code) if failed else 0

    def _finish(self, status: str, reason: str | None, meta: dict) -> None:
        results = self._finisher() if self._finisher else self.recorder.results
        results = results or {"summary": {}, "timing": {}}
        summary = {**results["summary"], "status": status, "failure_reason": reason}
        if self.hardware is not None:
            summary |= {"timing": results["timing"], **self.extra}
        self.summary = finite_or_none(summary)
        if self.hardware is not None:
            extra = {k: self.summary[k] for k in ("timing", *self.extra)}
            meta = extra | meta
        run = self.run
        run.release_reserve()  # the summary and the final metadata fit even on a full disk
        try:
            run.write_json(layout.SUMMARY, self.summary)
        except OSError as e:
            status, reason = "failed", f"writing {layout.SUMMARY} failed: {describe_os_error(e)}"
        run.finish(status, reason, ticks=self.recorder.rows_written, **meta)
        self.status, self.reason = status, reason

    def __exit__(self, kind, error, traceback) -> bool:
        if error is None or self.status != "running":
            return False
        with contextlib.suppress(RecorderError):
            self.recorder.close()  # what was sent is still written
        if isinstance(error, RecorderError):
            self.recorder_failed = True
            self._finish("failed", str(error), {})
            return True
        refused = isinstance(error, ElegError) and error.exit_code == 2
        stopped = isinstance(error, StoppedBeforeStart)
        if (refused or stopped) and self.recorder.rows_written == 0:
            shutil.rmtree(self.run.path, ignore_errors=True)  # ours, made for this run
            self.status, self.reason = "aborted" if stopped else "refused", str(error)
            return False
        reason = str(error) if isinstance(error, ElegError) else f"{type(error).__name__}: {error}"
        self.run.finish("failed", reason, ticks=self.recorder.rows_written)
        self.status, self.reason = "failed", reason
        return False


def segment_events(refs: ReferenceStream, until_s: float, after_s: float = -math.inf) -> list:
    """Events for the profile segments that start in (after_s, until_s]."""
    return [
        {"t_s": float(t), "kind": "segment", "message": label}
        for t, label in zip(refs.segment_starts_s, refs.segment_labels, strict=True)
        if after_s < t <= until_s
    ]


def recorder_kwargs(
    run: RunDir,
    config: Config,
    profile: Profile,
    backend_name: str,
    columns: list[str],
    groups: list[Group],
    texts: dict[str, str],
    log_rate_hz: float = SIGNALS_RATE_HZ,
    live: LiveAddress | None = None,
    plant: Config | None = None,
) -> dict:
    """The arguments of a run's `Recorder` but its consumers; `texts` (file name → TOML) go
    into the log as metadata and attachments, and the run's identity into every Parquet part;
    `log_rate_hz`: the rate of the log's /eleg/* topics (inf: every tick); `live`: where the
    run is served as it goes; `plant`: the leg simulated, whose URDF and frames the log
    shows. Parts are gathered to CHUNK_TICKS rows whatever the loop's chunks."""
    identity = {"config": config.name, "profile": profile.name, "backend": backend_name}
    return dict(
        run_path=run.path,
        columns=columns,
        groups=log_groups(config, groups),
        started=run.started,
        file_metadata={
            **identity,
            "format_version": str(layout.FORMAT_VERSION),
            "eleg_version": __version__,
            "git_revision": run.metadata["git_revision"],
            "started_utc": run.metadata["started_utc"],
            "config.toml": texts["config.toml"],  # the resolved config, every value
        },
        log_metadata={
            "eleg": {
                "config_name": config.name,
                "eleg_version": __version__,
                **identity,
                "signals_rate_Hz": "every tick" if math.isinf(log_rate_hz) else f"{log_rate_hz:g}",
            },
            "config": texts,
        },
        attachments=texts,
        robot=robot_of(plant if plant is not None else config),
        signals_rate_hz=log_rate_hz,
        live=live,
        part_rows=CHUNK_TICKS,
        period_s=config.simulation.control_period_s,  # /eleg/energy sums power per tick
    )


def plant_difference(config: Config, plant: Config) -> dict[str, dict]:
    """{dotted key: {"plant": value, "config": value}} of every value the simulated plant has
    that its controller's config does not: what `--plant-set` changed, and what follows."""
    believed, actual = dotted_values(config), dotted_values(plant)
    return {
        k: {"plant": v, "config": believed.get(k)}
        for k, v in actual.items()
        if believed.get(k) != v
    }


def log_groups(config: Config, groups: list[Group]) -> list[Group]:
    """The signal groups as the log shows them: without the torque of a tendon on a joint it
    does not span, which is zero for the whole run (it stays in the Parquet, whose columns are
    the same for every config)."""
    never = {
        names.tau_esb_on(slot, joint)
        for slot, esb in config.esb.items()
        for joint, radius in zip(names.JOINTS, esb.topology_m_per_rad, strict=True)
        if radius == 0.0
    }
    return [Group(g.name, g.kind, tuple(c for c in g.columns if c not in never)) for g in groups]


def robot_of(config: Config) -> Robot:
    """The URDF of the config's leg and the offsets its frames sit at, for /tf."""
    lp = leg_params(config)
    return Robot(leg_urdf(config), lp.r1, lp.l2, lp.l3)


def chunk_recorder(
    recorder: Recorder | RecorderProcess,
    refs: ReferenceStream,
    on_progress: Callable[[int], None] | None = None,
) -> Callable[[np.ndarray], None]:
    """The loop's `record`: segment events up to the chunk's last tick, then the chunk."""
    last_t, ticks = -math.inf, 0

    def record(rows: np.ndarray) -> None:
        nonlocal last_t, ticks
        until = float(rows[-1, 0])
        recorder.add_events(segment_events(refs, until, last_t))
        recorder.write(rows)
        last_t, ticks = until, ticks + len(rows)
        if on_progress is not None:
            on_progress(ticks)

    return record
