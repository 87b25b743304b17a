"""The Backend protocol every leg speaks, and a name → implementation registry.

A backend gives `Measurements`, takes the controller's `ControlOutput` and returns what the
drives `Applied`, reports its own faults (a diverged plant, a lost drive) and moves to the next
tick (`advance`: integrate one period, or wait for the next SYNC). Like python-can's interface
table, the registry names modules, imported only when that backend is built, so `eleg --help`
loads no physics and the simulator loads no CAN stack.
"""

import importlib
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

    def observe(self) -> Measurements:
        """The sensors' readings for this tick."""

    def fault(self) -> tuple[int, int]:
        """(code, index) of a fault the backend itself detected, (OK, −1) if none."""

    def actuate(self, out: ControlOutput) -> Applied:
        """Send the commands; return the currents and voltages the drives delivered."""

    def record_truth(self, row: np.ndarray) -> None:
        """Fill the truth columns (a backend without truth fills nothing)."""

    def advance(self) -> None:
        """Move to the next tick."""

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
