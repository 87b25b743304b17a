"""Speed of `eleg simulate`, measured side by side in one run.

For each shipped config over the 140 s profile: the compiled loop (warm), the fine-step RK4
reference the integrator is checked against, and the whole command (load, simulate, write
Parquet + MCAP + summary while running) in a fresh process with its peak RSS. Targets (issue 2):
loop ≤ 1 s, command ≤ 10 s.
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from eleg_cli.config.loader import load_config, load_profile, resolve_profile_path
from eleg_cli.sim.simulator import Simulation

REPEATS = 3


def loop_seconds(name: str, overrides=()) -> float:
    """Best of REPEATS wall times of the loop over the 140 s profile, rows handed to a recorder
    that drops them (the command records on another thread); compilation excluded."""
    config, path = load_config(name, overrides)
    profile = load_profile(resolve_profile_path(config, path, None))
    Simulation(config, profile, 0.01).run()  # load the compiled functions
    best = float("inf")
    for _ in range(REPEATS):
        sim = Simulation(config, profile)
        t0 = time.perf_counter()
        sim.run(record=lambda rows: None)
        best = min(best, time.perf_counter() - t0)
    return best


def command_seconds_and_rss(name: str) -> tuple[float, float]:
    """Wall time (s) and peak RSS (MiB) of `eleg simulate` in a child that runs it once."""
    eleg = Path(sys.executable).with_name("eleg")
    probe = (
        "import resource, subprocess, sys, time; t0 = time.perf_counter(); "
        "subprocess.run(sys.argv[1:], check=True, capture_output=True); "
        "print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    with tempfile.TemporaryDirectory() as out:
        cmd = [str(eleg), "simulate", "--config", name, "--out", out, "--json"]
        res = subprocess.run([sys.executable, "-c", probe, *cmd], check=True, capture_output=True)
    seconds, rss_kib = res.stdout.split()
    return float(seconds), int(rss_kib) / 1024


def main() -> None:
    print(
        f"{'config':<6} {'loop [s]':>9} {'x real time':>12} {'RK4 0.1 ms [s]':>15} "
        f"{'RK4/loop':>9} {'command [s]':>12} {'peak RSS [MiB]':>15}"
    )
    for name in ("sea", "mono", "bi"):
        fast = loop_seconds(name)
        ref = loop_seconds(name, ["simulation.integrator=rk4", "simulation.substeps=10"])
        cmd, rss = command_seconds_and_rss(name)
        print(
            f"{name:<6} {fast:9.3f} {140 / fast:12.0f} {ref:15.2f} {ref / fast:9.1f} "
            f"{cmd:12.2f} {rss:15.0f}"
        )


if __name__ == "__main__":
    main()
