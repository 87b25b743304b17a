"""A simulated experiment: a config (the numbers), the model (the equations), the profile's
references and the simulation backend, joined and ready for the one loop (PyBaMM's
`Simulation`)."""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from eleg_cli import names
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.controller import initial_controller_state
from eleg_cli.control.params import control_params
from eleg_cli.control.profile import references_for
from eleg_cli.control.safety import OK, safety_limits
from eleg_cli.errors import ModelError
from eleg_cli.loop import CHUNK_TICKS, Controller, LoopOutcome, describe_outcome, run_loop
from eleg_cli.model.params import actuator_params, esb_slots
from eleg_cli.sim.backend import SimBackend


@dataclass
class SimResult:
    """Samples of a run held in memory (tests, benchmarks, sweeps) and how it ended."""

    columns: list[str]
    data: np.ndarray  # (ticks run, columns)
    outcome: LoopOutcome
    failure: str | None = None
    failure_time_s: float | None = None

    @property
    def completed(self) -> bool:
        return self.outcome.code == OK and not self.outcome.stopped

    def to_pandas(self):
        """The samples as a pandas DataFrame with the Parquet column names."""
        import pandas as pd

        return pd.DataFrame(self.data, columns=self.columns)


class Simulation:
    """A configured leg at rest at its profile's first pose, ready to run.

    Construction validates everything and loads the compiled loop, so that a run directory
    is only created once nothing but the run itself can fail.
    """

    def __init__(
        self,
        config: Config,
        profile: Profile,
        duration_s: float | None = None,
        plant: Config | None = None,
    ):
        """`plant`: the leg simulated, when it differs from the `config` its controller (and
        the profile's inverse kinematics) believes in (`--plant-set`); by default the same."""
        self.config = config
        self.plant = plant if plant is not None else config
        self.esb_slots = esb_slots(config)
        try:
            self.refs = references_for(config, profile, duration_s)
            self.backend = self._plant_backend()
        except ArithmeticError as e:  # e.g. a length of 1e154 squared
            raise ModelError(
                f"config {config.name}: the model cannot be set up: {e} (a value far outside "
                "any leg's range?)"
            ) from None
        self.controller = Controller(
            control_params(config),
            initial_controller_state(self.backend.pretension_m),
            safety_limits(config),
            actuator_params(config),  # what the controller records with: its own constants
        )
        self.groups = names.signal_groups(self.esb_slots)
        self.columns = names.columns(self.esb_slots)
        self.backend.run_chunk(self.refs.chunk(0, 0), self.controller, self._rows(0))  # compile

    def _plant_backend(self) -> SimBackend:
        """The simulated leg at rest at the first pose; a plant of --plant-set that cannot
        stand is said to be that plant."""
        try:
            return SimBackend(self.plant, self.refs.chunk(0, 1).q_ref_rad[0])
        except ModelError as e:
            if self.plant is self.config:
                raise
            raise ModelError(f"the plant of --plant-set: {e}") from None

    @property
    def n_ticks(self) -> int:
        return self.refs.n_ticks

    def time_of_tick(self, k: int) -> float:
        return k * self.refs.period_s

    def _rows(self, n: int) -> np.ndarray:
        return np.empty((n, len(self.columns)))

    def run(
        self,
        record: Callable[[np.ndarray], None] | None = None,
        stop: Callable[[], bool] = lambda: False,
        fused: bool = True,
        reuse_rows: bool = False,
        chunk_ticks: int = CHUNK_TICKS,
    ) -> SimResult:
        """Run the loop; chunks of rows (≤ `chunk_ticks`) go to `record`, or are kept in the
        result if None. `reuse_rows`: `record` is done with each chunk when it returns (see
        run_loop)."""
        kept: list[np.ndarray] = []
        sink = record if record is not None else (lambda rows: kept.append(rows.copy()))
        outcome = run_loop(
            self.backend,
            self.controller,
            self.refs,
            sink,
            len(self.columns),
            stop,
            fused,
            reuse_rows and record is not None,
            chunk_ticks,
        )
        data = np.concatenate(kept) if kept else self._rows(0)
        result = SimResult(self.columns, data, outcome)
        if outcome.code != OK:
            result.failure_time_s = self.time_of_tick(outcome.ticks - 1)
            cause = describe_outcome(self.backend, outcome, self.controller, self.esb_slots)
            result.failure = f"t = {result.failure_time_s:.3f} s: {cause}"
        return result
