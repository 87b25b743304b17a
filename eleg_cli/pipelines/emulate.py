"""`eleg emulate`: the emulated eLeg, with the simulation backend as its plant, at rest at the
profile's first pose, serving the buses (or the serial bridge) of a hardware config until it is
stopped."""

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from eleg_cli.config.hardware import Hardware
from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.profile import references_for
from eleg_cli.errors import ConfigError, ModelError
from eleg_cli.hardware.emulated_drive import Faults
from eleg_cli.hardware.emulator import Emulator
from eleg_cli.hardware.serial_emulator import SerialEmulator
from eleg_cli.model.params import esb_slots
from eleg_cli.sim.backend import SimBackend


def build_emulator(
    config: Config,
    profile: Profile,
    hw: Hardware,
    hw_file: Path,
    step_locked: bool = True,
    faults: Faults | None = None,
    buses: dict | None = None,
    start_offset_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Emulator | SerialEmulator:
    """The emulator of the config's transport with its plant injected (the hardware package
    imports no physics), at rest at the profile's first pose plus `start_offset_rad`."""
    first = references_for(config, profile, None).chunk(0, 1)
    try:
        plant = SimBackend(config, first.q_ref_rad[0] + np.asarray(start_offset_rad))
    except ModelError:
        if not any(start_offset_rad):
            raise
        shown = " ".join(f"{math.degrees(x):g}" for x in start_offset_rad)
        raise ConfigError(
            f"--start-offset-deg {shown}",
            "the leg cannot stand there: its weight falls outside the foot (no static "
            "equilibrium), so no leg would rest at that pose; the shipped legs stand up to "
            "about +9°/−12° at the ankle, +14°/−14° at the knee and ±33° at the hip, one "
            "joint at a time",
        ) from None
    if hw.serial is not None:
        plant.warm_up(SerialEmulator.whole_cycles)
        return SerialEmulator(hw, hw_file, plant, esb_slots(config), step_locked, faults)
    plant.warm_up(Emulator.whole_cycles)
    return Emulator(hw, hw_file, plant, esb_slots(config), step_locked, faults, buses=buses)


def emulate(
    config: Config,
    profile: Profile,
    hw: Hardware,
    hw_file: Path,
    step_locked: bool,
    faults: Faults | None,
    stop: Callable[[], bool],
) -> int:
    """Serve until `stop()`; returns the ticks the emulated leg ran."""
    emulator = build_emulator(config, profile, hw, hw_file, step_locked, faults)
    emulator.run(stop)
    return emulator.ticks
