"""What `simulate` and `run-hardware` share once their run directory exists: the streaming
recorder with the run's identity, config texts and consumers, and the per-chunk callback that
puts each profile segment's start event in the log before the chunk that reaches it."""

import math
from collections.abc import Callable

import numpy as np

from eleg_cli import __version__, names
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.profile import ReferenceStream
from eleg_cli.model.params import leg_params
from eleg_cli.model.urdf import leg_urdf
from eleg_cli.names import Group
from eleg_cli.store import layout
from eleg_cli.store.layout import SIGNALS_RATE_HZ
from eleg_cli.store.mcap_log import Robot
from eleg_cli.store.recorder import Recorder
from eleg_cli.store.recorder_process import RecorderProcess
from eleg_cli.store.rundir import RunDir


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
) -> dict:
    """The arguments of a run's `Recorder` but its consumers; `texts` (file name → TOML) go
    into the log as metadata and attachments, and the run's identity into every Parquet part;
    `log_rate_hz`: the rate of the log's /eleg/* topics (inf: every tick)."""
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
        robot=robot_of(config),
        signals_rate_hz=log_rate_hz,
    )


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
