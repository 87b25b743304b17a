"""The Backend protocol every leg speaks, with its whole lifecycle, and a name → implementation
registry.

A backend is opened, commissioned and enabled (a simulation has nothing to do there; a hardware
backend opens its link, checks and configures every drive, and switches them on), then ticks:
it gives `Measurements`, takes the controller's `ControlOutput` and returns what the drives
`Applied`, reports its own faults (a diverged plant, a lost drive) and moves to the next tick
(`advance`: integrate one period, or wait for the next deadline) — or runs a chunk of ticks at
once (`run_chunk`, the compiled path both kinds take); then it is disabled and closed. Like
python-can's interface table, the registry names modules, imported only when that backend is
built, so `eleg --help` loads no physics and the simulator loads no CAN stack.
"""

import importlib
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from eleg_cli.control.records import Applied, ControlOutput, Measurements
from eleg_cli.errors import ConfigError

BACKENDS: dict[str, str] = {
    "sim": "eleg_cli.sim.backend:SimBackend",
    "canopen": "eleg_cli.hardware.canopen_backend:CanopenBackend",  # a real or emulated leg
    "serial": "eleg_cli.hardware.serial_backend:SerialBackend",  # the same behind a serial bridge
}


@runtime_checkable
class Backend(Protocol):
    name: str  # what the run directory is named after: sim, hw, emulated (not the key)
    with_truth: bool  # whether rows carry the plant-truth columns (names.TRUTH)
    esb_slots: tuple[str, ...]  # the ESB slots of the leg, in row order

    # --- the lifecycle (ElegError subclasses with exit code 2: nothing was enabled) ----------
    def open(self) -> None:
        """Open the link (a bus, a port); an error naming the config key if it cannot."""

    def commission(self) -> None:
        """Find, check and configure every drive, up to Switched On; nothing moves yet."""

    def prepare(self, ctl, n_columns: int) -> None:
        """Compile (or load) the tick for this controller and row width before anything moves."""

    def enable(self) -> None:
        """Switch the drives on (the run has asked its user before making its directory)."""

    def first_feedback(self) -> np.ndarray:
        """The joint angles (rad) once every drive has answered; refused if one never does."""

    def disable(self) -> None:
        """Quick stop, then disable the drives (after the controlled stop)."""

    def close(self) -> None:
        """Close the link; safe to call at any point of the lifecycle, and twice."""

    # --- the tick --------------------------------------------------------------------------
    def observe(self) -> Measurements:
        """The sensors' readings for this tick."""

    def fault(self) -> tuple[int, int]:
        """(code, index) of a fault the backend itself detected, (OK, −1) if none."""

    # the generic tick's two steps of its own, for a backend without `run_chunk` (the loop
    # hands a backend that has one whole chunks: the hardware transports do not need them)
    def actuate(self, out: ControlOutput) -> Applied:
        """Send the commands; return the currents and voltages the drives delivered."""

    def record_truth(self, row: np.ndarray) -> None:
        """Fill the truth columns (a backend without truth fills nothing)."""

    def advance(self) -> None:
        """Move to the next tick."""

    def run_chunk(self, refs, ctl, rows: np.ndarray, stop: Callable[[], bool]) -> tuple:
        """The ticks of a chunk of references, rows[k] each: (ticks done, fault code, index)."""

    def describe_fault(self, code: int, index: int) -> str:
        """A sentence for a fault code this backend returned."""


def backend_class(name: str) -> type:
    """The implementation registered under `name`, imported now."""
    if name not in BACKENDS:
        raise ConfigError("backend", f"unknown backend {name!r}; known: {', '.join(BACKENDS)}")
    module, _, attr = BACKENDS[name].partition(":")
    return getattr(importlib.import_module(module), attr)


def create_backend(name: str, **kwargs: Any) -> Backend:
    """Build the backend registered under `name`."""
    return backend_class(name)(**kwargs)
