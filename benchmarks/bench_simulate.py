"""Speed of `eleg simulate`, everything measured side by side in one run (issue 10).

Per shipped config over the 140 s profile: the compiled loop (warm, rows handed to a recorder
that drops them) and its cost per tick; the same leg in MuJoCo with eleg's controller, driven
from Python per tick and in one compiled loop (benchmarks/mujoco_leg.py), with both consumed
energies (they must agree to 1 % for the comparison to be fair); the fine-step RK4 reference;
the whole command in a fresh process (load, simulate, write Parquet + MCAP + summary while
running) with its peak RSS and the size of the run directory it writes. Then `--help`,
`--version`, the writing cost per MCAP message and per Parquet row, `make demo`, and a first
run on an empty kernel cache. Last, the ratios issue 27 sets targets for, each against its peer
in this same run (the machine's speed drifts 2–3× over hours).

Medians with min–max over REPEATS runs. Targets (issue 10): loop ≤ 0.2 s and ≥ 8× MuJoCo,
command ≤ 2 s, --help ≤ 0.3 s, peak RSS ≤ 300 MiB, run directory ≤ 25 MB, demo ≤ 30 s.
"""

import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from eleg_cli.config.loader import load_config, load_profile, resolve_profile_path
from eleg_cli.sim.simulator import Simulation

REPEATS = 5
ROOT = Path(__file__).resolve().parents[1]
ELEG = Path(sys.executable).with_name("eleg")
TICKS = 140_000


def spread(values: list[float], fmt: str = ".2f") -> str:
    """median (min–max)"""
    return f"{statistics.median(values):{fmt}} ({min(values):{fmt}}–{max(values):{fmt}})"


def config_and_profile(name: str, overrides=()):
    config, path = load_config(name, list(overrides))
    return config, load_profile(resolve_profile_path(config, path, None))


def loop_times(name: str, overrides=(), repeats: int = REPEATS) -> tuple[list[float], float]:
    """Wall times of the loop over the profile (compilation excluded) and its consumed energy."""
    config, profile = config_and_profile(name, overrides)
    Simulation(config, profile, 0.01).run()  # load the compiled functions
    times = []
    for _ in range(repeats):
        sim = Simulation(config, profile)
        t0 = time.perf_counter()
        sim.run(record=lambda rows: None)
        times.append(time.perf_counter() - t0)
    result = Simulation(config, profile).run()
    energy = float(result.data[:, result.columns.index("power_positive_W")].sum())
    return times, energy * config.simulation.control_period_s


def mujoco_times(name: str, compiled: bool, repeats: int) -> tuple[list[float], float] | None:
    try:
        from mujoco_leg import run_mujoco
    except ImportError:
        return None
    config, profile = config_and_profile(name)
    runs = [run_mujoco(config, profile, compiled=compiled) for _ in range(repeats)]
    return [r[0] for r in runs], runs[-1][1]


def command(name: str) -> tuple[float, float, float]:
    """Wall time (s) and peak RSS (MiB) of `eleg simulate` in a fresh process, and the size of
    the run directory it wrote (MB)."""
    with tempfile.TemporaryDirectory() as out:
        return _command(name, Path(out))


def _command(name: str, out: Path) -> tuple[float, float, float]:
    probe = (
        "import resource, subprocess, sys, time; t0 = time.perf_counter(); "
        "subprocess.run(sys.argv[1:], check=True, capture_output=True); "
        "print(time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    cmd = [str(ELEG), "simulate", "--config", name, "--out", str(out)]
    res = subprocess.run([sys.executable, "-c", probe, *cmd], check=True, capture_output=True)
    seconds, rss_kib = res.stdout.split()
    (run,) = [p for p in out.iterdir() if p.is_dir()]
    size = sum(f.stat().st_size for f in run.rglob("*") if f.is_file())
    return float(seconds), int(rss_kib) / 1024, size / 1e6


def wall(cmd: list[str], **kwargs) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, **kwargs)
    return time.perf_counter() - t0


def writing_costs() -> tuple[float, float]:
    """µs per MCAP message and per Parquet row, writing a 140 s mono run's rows alone."""
    from eleg_cli.store.mcap_log import McapLog
    from eleg_cli.store.tables import samples_schema, write_part

    config, profile = config_and_profile("mono")
    sim = Simulation(config, profile)
    rows = sim.run().data
    chunks = [rows[k : k + 2000] for k in range(0, len(rows), 2000)]
    with tempfile.TemporaryDirectory() as tmp:
        log = McapLog(  # every tick, to cost one message of each group per row
            Path(tmp) / "log.mcap",
            datetime.now(UTC),
            sim.columns,
            sim.groups,
            {},
            {},
            signals_rate_hz=math.inf,
        )
        t0 = time.perf_counter()
        for c in chunks:
            log.write_chunk(c)
        log.close()
        mcap = time.perf_counter() - t0
        schema = samples_schema(sim.columns, {})
        t0 = time.perf_counter()
        for i, c in enumerate(chunks):
            write_part(Path(tmp), i, c, schema, 0)
        parquet = time.perf_counter() - t0
    messages = len(rows) * len(sim.groups)
    return mcap / messages * 1e6, parquet / len(rows) * 1e6


def main() -> None:
    sys.path.insert(0, str(Path(__file__).parent))
    print(
        "| config | tick [µs] | loop, 140 s [s] | × real time | MuJoCo, Python-driven [s] | "
        "MuJoCo, compiled [s] | eleg faster (Python / compiled) | energy eleg / MuJoCo [J] | "
        "RK4 0.1 ms [s] | command [s] | peak RSS [MiB] | run dir [MB] |"
    )
    print("|" + "---|" * 12)
    ratios = []  # (what, eleg ÷ its peer, the target) from this same run
    for name in ("sea", "mono", "bi"):
        loop, energy = loop_times(name)
        ref, _ = loop_times(name, ["simulation.integrator=rk4", "simulation.substeps=10"], 1)
        py = mujoco_times(name, compiled=False, repeats=1)
        cc = mujoco_times(name, compiled=True, repeats=3)
        runs = [command(name) for _ in range(REPEATS)]
        fast = statistics.median(loop)
        if py is None or cc is None:
            mj = "not installed (pip install -e '.[bench]') | | | "
        else:
            agree = abs(cc[1] - energy) / energy
            check = "" if agree <= 0.01 else f" **differ by {agree:.1%}**"
            mj = (
                f"{spread(py[0])} | {spread(cc[0])} | "
                f"{statistics.median(py[0]) / fast:.0f}× / {statistics.median(cc[0]) / fast:.1f}× "
                f"| {energy:.1f} / {cc[1]:.1f}{check} | "
            )
        if name == "mono" and py is not None:
            mj_loop = statistics.median(py[0])
            ratios.append(
                (
                    "command ÷ MuJoCo's Python-driven loop",
                    statistics.median(r[0] for r in runs) / mj_loop,
                    "≤ 0.6",
                )
            )
            ratios.append(("MuJoCo's Python-driven loop ÷ eleg's loop", mj_loop / fast, "≥ 15"))
        print(
            f"| {name} | {fast / TICKS * 1e6:.2f} | {spread(loop, '.3f')} | {140 / fast:.0f} | "
            f"{mj}{ref[0]:.1f} | {spread([r[0] for r in runs])} | "
            f"{max(r[1] for r in runs):.0f} | {statistics.median(r[2] for r in runs):.1f} |"
        )
    helps, versions, subhelps, clicks = [], [], [], []
    for _ in range(REPEATS):  # alternated, so that the machine's drift hits each alike
        helps.append(wall([str(ELEG), "--help"]))
        versions.append(wall([str(ELEG), "--version"]))
        subhelps.append(wall([str(ELEG), "simulate", "--help"]))
        clicks.append(wall([sys.executable, "-c", "import click"]))
    click_s = statistics.median(clicks)
    ratios.append(
        ("`eleg --help` ÷ `python -c 'import click'`", statistics.median(helps) / click_s, "≤ 2.5")
    )
    ratios.append(
        (
            "`eleg simulate --help` ÷ `python -c 'import click'`",
            statistics.median(subhelps) / click_s,
            "≤ 2.5",
        )
    )
    cold, warm = first_run_seconds()
    ratios.append(
        ("first `eleg simulate --config mono`, empty kernel cache ÷ warm", cold / warm, "≤ 4")
    )
    per_message, per_row = writing_costs()
    print()
    print("| `eleg --help` [s] | `eleg --version` [s] | MCAP [µs/message] | Parquet [µs/row] |")
    print("|---|---|---|---|")
    print(f"| {spread(helps)} | {spread(versions)} | {per_message:.2f} | {per_row:.2f} |")
    print(f"\n`make demo` (warm): {demo_seconds():.1f} s\n")
    print(f"first run: {cold:.1f} s on an empty kernel cache, {warm:.1f} s warm\n")
    print("| ratio, this run | eleg | target |\n|---|---|---|")
    for what, ratio, target in ratios:
        print(f"| {what} | {ratio:.2f} | {target} |")


def first_run_seconds(rounds: int = 3) -> tuple[float, float]:
    """Wall time (s) of `eleg simulate --config mono` on an empty kernel cache (what a new
    install meets: it compiles), and of the same command run again (it loads the cache):
    medians of `rounds`, each on a cache of its own (one round of each varied by 1.5×)."""
    cold, warm = [], []
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "XDG_CACHE_HOME": tmp}
            env.pop("NUMBA_CACHE_DIR", None)
            cmd = [str(ELEG), "simulate", "--config", "mono", "--out", str(Path(tmp) / "runs")]
            cold.append(wall(cmd, env=env))
            warm.append(wall(cmd, env=env))
    return statistics.median(cold), statistics.median(warm)


def demo_seconds() -> float:
    """Wall time of `make demo` once every kernel it loads is cached (its second run); the
    demo directories it writes under runs/ are removed."""
    runs = ROOT / "runs"
    before = set(runs.iterdir()) if runs.exists() else set()
    make = ["make", "-s", "-C", str(ROOT), "demo"]
    try:
        wall(make)
        return wall(make)
    finally:
        for path in set(runs.iterdir()) - before:
            shutil.rmtree(path) if path.is_dir() else path.unlink()


if __name__ == "__main__":
    main()
