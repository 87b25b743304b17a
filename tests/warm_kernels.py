"""Compile (or load) the kernels of one integrator and one transport in this process: the
test session's start on a cold kernel cache runs two of these at once (conftest), so that no
test, xdist worker or subprocess waits for the compiler, or compiles what another compiles.

usage: python tests/warm_kernels.py INTEGRATOR HARDWARE
  INTEGRATOR  `simulate`'s fused loop with it (semi-implicit-euler, rk4)
  HARDWARE    a shipped hardware config: its emulator and run-hardware's tick
"""

import sys
import uuid

import numpy as np

from eleg_cli import names
from eleg_cli.config.loader import load_config, load_hardware, load_profile, resolve_profile_path
from eleg_cli.model.leg import gravity_force
from eleg_cli.model.plant import mechanical_energy
from eleg_cli.pipelines.emulate import build_emulator
from eleg_cli.pipelines.run_hardware import hardware_backend, new_controller
from eleg_cli.sim.backend import SimBackend
from eleg_cli.sim.simulator import Simulation


def on_links_of_its_own(hw):
    """The hardware config on a pty link or bus channels no one else uses."""
    tag = uuid.uuid4().hex[:8]
    if hw.serial is not None:
        port = f"{hw.serial.port}-warm-{tag}"
        return hw.model_copy(update={"serial": hw.serial.model_copy(update={"port": port})})
    buses = [b.model_copy(update={"channel": f"{b.channel}-warm-{tag}"}) for b in hw.buses]
    return hw.model_copy(update={"buses": buses})


def model_kernels(config) -> None:
    """What tests and `optimize` call from Python besides a run: the plant's energy and the
    leg's gravity force."""
    backend = SimBackend(config, np.zeros(3))
    mechanical_energy(backend.pos, backend.vel, backend.lp, backend.ap)
    gravity_force(backend.pos[:6], backend.lp)


def main(integrator: str, hardware: str) -> None:
    config, path = load_config("mono", [f"simulation.integrator={integrator!r}"])
    profile = load_profile(resolve_profile_path(config, path, None))
    Simulation(config, profile, 0.01).run()
    if integrator != "rk4":  # the shorter of the two groups
        model_kernels(config)
    config, path = load_config("mono", [])
    hw, hw_file = load_hardware(hardware)
    hw = on_links_of_its_own(hw)
    emulator = build_emulator(config, profile, hw, hw_file, step_locked=True)
    try:
        backend = hardware_backend(hw, hw_file, config, True, None)
        n_columns = len(names.columns(backend.esb_slots, with_truth=False))
        backend.prepare(new_controller(config, hw, np.zeros(len(backend.esb_slots))), n_columns)
    finally:
        emulator.close()


if __name__ == "__main__":
    main(*sys.argv[1:3])
