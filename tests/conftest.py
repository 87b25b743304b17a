"""Shared fixtures: the shipped configs as parameter tuples, and short simulations."""

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from eleg_cli import kernel_cache, names
from eleg_cli.config.loader import load_config, load_profile, resolve_profile_path
from eleg_cli.control.params import control_params
from eleg_cli.model.params import actuator_params, leg_params
from eleg_cli.sim.simulator import Simulation

DATA = Path(__file__).parent / "data"
CONFIGS = ("sea", "mono", "bi")
ELEG = str(Path(sys.executable).with_name("eleg"))


def pytest_sessionstart(session):
    """On a cold kernel cache (a fresh clone), compile every kernel the tests use before the
    workers start, in two processes at once (both integrators; the serial and CAN emulators
    and run-hardware ticks): else each xdist worker, each subprocess and each Dask worker of a
    sweep test compiles the same kernels at the same time, on two cores."""
    if hasattr(session.config, "workerinput") or not kernel_cache.is_cold():
        return
    warm = Path(__file__).with_name("warm_kernels.py")
    warming = [
        subprocess.Popen([sys.executable, str(warm), *group], stdout=subprocess.DEVNULL)
        for group in (("semi-implicit-euler", "eleg-serial"), ("rk4", "eleg-virtual"))
    ]
    for process in warming:
        if process.wait() != 0:
            raise RuntimeError(f"compiling the kernels failed: {process.args}")


@pytest.fixture(autouse=True)
def figures_saved_in_process(monkeypatch):
    """A report made inside a test's own process saves its figures itself: the suite's
    workers already keep both cores busy, so a report's pool of savers would only add its
    start-up (27 CPU-s over test_cli_analyze_report.py). The pool is tested on its own
    (test_report_workers.py), and every `eleg report` a test starts as a process uses it."""
    from eleg_cli.report import output

    monkeypatch.setattr(output, "MAX_WORKERS", 1)


def config_and_profile(name, overrides=(), profile=None):
    config, path = load_config(name, overrides)
    prof = load_profile(Path(profile) if profile else resolve_profile_path(config, path, None))
    return config, prof


def real_time_emulator_on_a_fake_clock(monkeypatch, module, hw, path):
    """(emulator, clock): the mono leg's emulator of `hw` in real time, whose `module`
    (serial_emulator or emulator) reads the wall clock from clock[0] (s), as a test sets it."""
    from types import SimpleNamespace

    from eleg_cli.pipelines.emulate import build_emulator

    clock = [100.0]
    monkeypatch.setattr(module, "time", SimpleNamespace(monotonic=lambda: clock[0]))
    config, profile = config_and_profile("mono")
    return build_emulator(config, profile, hw, path, step_locked=False), clock


def simulate(name, duration_s=None, overrides=(), profile=None):
    """Run a shipped config in memory; returns (Simulation, SimResult, DataFrame)."""
    config, prof = config_and_profile(name, overrides, profile)
    sim = Simulation(config, prof, duration_s)
    result = sim.run()
    return sim, result, result.to_pandas()


def wait_until(
    ready: Callable[[], bool], proc: subprocess.Popen, what: str, timeout_s: float = 120
) -> None:
    """Poll `ready` until it holds; fail at once if `proc` ends first, or after `timeout_s`
    (generous: a cold kernel cache compiles first). The one waiting loop of the tests."""
    deadline = time.monotonic() + timeout_s
    while not ready():
        if proc.poll() is not None:
            _, err = proc.communicate()
            said = err.decode() if isinstance(err, bytes) else err or ""
            raise AssertionError(f"ended (exit {proc.returncode}) before {what}: {said[-2000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"not {what} after {timeout_s} s")
        time.sleep(0.02)


def children(pid: int) -> set[int]:
    """The processes whose parent is `pid` (from /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # it ended meanwhile
            continue
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_until_gone(pids: set[int]) -> set[int]:
    """The processes of `pids` still alive after they were given a minute to end."""
    deadline = time.monotonic() + 60
    while {p for p in pids if alive(p)} and time.monotonic() < deadline:
        time.sleep(0.05)
    return {p for p in pids if alive(p)}


def serving(err: Path) -> Callable[[], bool]:
    """Whether the `eleg emulate` whose stderr is `err` has started to serve."""
    return lambda: "emulating" in err.read_text()


@contextmanager
def emulating(hw: Path, tmp_path: Path, extra: tuple[str, ...] = ()):
    """`eleg emulate --step-locked` of the hardware config `hw` (stderr in tmp_path/emu.err;
    `extra`: more of its arguments), once it serves; stopped with SIGINT after."""
    err = (tmp_path / "emu.err").open("w")
    emu = subprocess.Popen(
        [ELEG, "emulate", "--config", "mono", "--hardware", str(hw), "--step-locked", *extra],
        stdout=subprocess.DEVNULL,
        stderr=err,
    )
    try:
        wait_until(serving(tmp_path / "emu.err"), emu, "serving")
        yield emu
    finally:
        emu.send_signal(signal.SIGINT)
        emu.wait(timeout=30)
        err.close()


@contextmanager
def serial_bridge(tmp_path: Path, extra: tuple[str, ...] = ()):
    """`eleg emulate` serving the serial bridge on a pseudo-terminal linked at tmp_path/bridge,
    step-locked (`extra`: more of its arguments, such as `--set`s of the emulated leg); yields
    (the link, the hardware config's path). Stopped with SIGINT after."""
    shipped = Path(__file__).resolve().parents[1] / "configs" / "hardware"
    link = tmp_path / "bridge"
    text = (shipped / "eleg-serial.toml").read_text().replace("/tmp/eleg-serial", str(link))
    hw = tmp_path / "eleg-serial.toml"
    hw.write_text(text)
    with emulating(hw, tmp_path, extra):
        yield link, hw


def assert_logged_pitch_is_the_simulated_foot(run_dir, duration_s):
    """A hardware run's foot pitch (from the IMU) is the simulated foot's over `duration_s`, to
    1e-4 rad: the IMU's resolution and the drift the protocol's other quantisations add."""
    pitch = pd.read_parquet(Path(run_dir) / "samples.parquet")[names.FOOT_PITCH].to_numpy()
    truth = simulate("mono", duration_s)[2]["base_pitch_rad"].to_numpy()
    assert np.abs(truth).max() > 2e-4  # the foot does tilt: a flat foot would log 0
    assert np.abs(pitch[: truth.size] - truth).max() < 1e-4


@pytest.fixture(scope="session", params=CONFIGS)
def params(request):
    """(config, LegParams, ActuatorParams, ControlParams) of each shipped configuration."""
    config, _ = load_config(request.param)
    ap = actuator_params(config)
    return config, leg_params(config), ap, control_params(config)


@pytest.fixture(scope="session")
def mono_params():
    config, _ = load_config("mono")
    ap = actuator_params(config)
    return config, leg_params(config), ap, control_params(config)


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def random_pose(rng, lp):
    """A random floating-base pose with joints inside their limits."""
    q = np.empty(6)
    q[:3] = rng.uniform([-0.1, -0.05, -0.3], [0.1, 0.1, 0.3])
    q[3:] = rng.uniform(lp.q_min, lp.q_max)
    return q
