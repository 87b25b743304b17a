"""One simulated experiment from validated inputs to a finished run directory, and the pure
`simulate_one` (inputs → summary, no files) that sweeps run on their workers."""

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.safety import OK
from eleg_cli.loop import LoopOutcome, StopRequest
from eleg_cli.pipelines.recording import (  # noqa: F401 - re-exported
    RecordedRun,
    RunSettings,
    finite_or_none,
    new_accumulator,
)
from eleg_cli.sim.simulator import Simulation
from eleg_cli.store.rundir import RunDir


@dataclass
class SimulationOutcome:
    run: RunDir
    summary: dict
    status: str  # completed | failed | aborted
    failure: str | None
    exit_code: int = 0  # 1 if it failed (a signal's code is the CLI's)


def end_of_run(sim: Simulation, outcome: LoopOutcome, failure: str | None, stop: StopRequest):
    """(status, reason) of a finished loop."""
    if outcome.code != OK:
        return "failed", failure
    if outcome.stopped:
        t = sim.time_of_tick(max(outcome.ticks - 1, 0))
        return "aborted", f"interrupted by {stop.reason} at t = {t:.3f} s"
    return "completed", None


def paced(record: Callable[[np.ndarray], None], pace: float, period_s: float):
    """`record`, then a wait until the chunk's end is due at `pace` × real time (from the
    first chunk on), so that a run can be watched as it would happen."""
    origin: tuple[float, float] | None = None  # (monotonic s, run time s) at the first chunk

    def record_paced(rows: np.ndarray) -> None:
        nonlocal origin
        if origin is None:
            origin = (time.monotonic(), float(rows[0, 0]))
        record(rows)
        due = origin[0] + (float(rows[-1, 0]) + period_s - origin[1]) / pace
        time.sleep(max(0.0, due - time.monotonic()))

    return record_paced


def run_simulation(
    config: Config, profile: Profile, settings: RunSettings, plant: Config | None = None
) -> SimulationOutcome:
    """Set up (fails before any directory exists on bad input), run, record while running;
    `plant`: the leg simulated, where it differs from what the controller believes."""
    sim = Simulation(config, profile, settings.duration_s, plant)
    period = config.simulation.control_period_s
    with RecordedRun(config, profile, sim.backend, settings, sim.n_ticks, plant=plant) as rec:
        record = rec.recorder_for(sim.refs)
        if settings.pace is not None:
            record = paced(record, settings.pace, period)
        result = sim.run(record, settings.stop, chunk_ticks=settings.chunk_ticks(period))
        status, reason = end_of_run(sim, result.outcome, result.failure, settings.stop)
        end_t = sim.time_of_tick(max(result.outcome.ticks - 1, 0))
        if result.failure:
            rec.add_events([{"t_s": end_t, "kind": "fault", "message": result.failure}])
        rec.end(status, reason, end_t)
    return SimulationOutcome(rec.run, rec.summary, rec.status, rec.reason, rec.exit_code)


def simulate_one(
    config: Config, profile: Profile, duration_s: float | None = None, plant: Config | None = None
) -> tuple[dict, str | None]:
    """The summary.json numbers of one simulation and its failure reason, without writing
    anything: what a sweep point computes (`plant`: its leg, where it differs)."""
    sim = Simulation(config, profile, duration_s, plant)
    acc = new_accumulator(sim.esb_slots, sim.config.simulation.control_period_s)
    index = {c: i for i, c in enumerate(sim.columns)}
    result = sim.run(lambda rows: acc.feed_rows(rows, index), reuse_rows=True)
    status, reason = end_of_run(sim, result.outcome, result.failure, StopRequest())
    return finite_or_none({**acc.summary(), "status": status}), reason
