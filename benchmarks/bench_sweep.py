"""Speed of `eleg sweep`: the paper's gain sweep (mono and bi, 32 gains from 1e-8 to 1e-4, the
full 140 s profile: 64 points) on a local cluster of one worker per core, kernels cached.

Prints the whole command's wall time and how it splits: simulation per worker (the sum of its
points' wall times), and the rest (Python start, cluster start, scheduling, gathering, writing);
then, measured in the same run, the peer: MuJoCo's same-leg loop with eleg's controller driven
from Python, one 140 s run per config, as if run once per point of the grid on each core
(points × its time per point / cores), and how many times faster the sweep is.
Targets: ≤ 10 s on 2 cores (issue 12); ≥ 6× the MuJoCo peer (issue 27).
"""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
from bench_simulate import mujoco_times

GRID = "control.pretension.gain=logspace(-8,-4,32)"


def main() -> None:
    eleg = str(Path(sys.executable).with_name("eleg"))
    with tempfile.TemporaryDirectory() as tmp:
        warm = [eleg, "sweep", "--grid", "control.pretension.gain=1e-7", "--duration", "0.1"]
        subprocess.run([*warm, "--out", tmp], check=True, capture_output=True)  # kernels
        out = Path(tmp) / "bench"
        t0 = time.perf_counter()
        cmd = [eleg, "sweep", "--config", "mono", "--config", "bi", "--grid", GRID]
        subprocess.run([*cmd, "--out", str(out), "--json"], check=True, capture_output=True)
        wall = time.perf_counter() - t0
        (run,) = out.iterdir()
        df = pd.read_parquet(run / "sweep.parquet")
        meta = json.loads((run / "metadata.json").read_text())
    per_worker = df.groupby("worker")["wall_s"].sum()
    simulation = per_worker.max()
    print("| points | workers | command [s] | simulation per worker [s] | rest [s] | point [s] |")
    print("|---|---|---|---|---|---|")
    print(
        f"| {len(df)} | {len(per_worker)} | {wall:.1f} | {simulation:.1f} | "
        f"{wall - simulation:.1f} | {df['wall_s'].median():.3f} |"
    )
    print(f"(sweep's own wall time {meta['wall_s']:.1f} s; best: {meta['best']})")
    peer = {name: mujoco_times(name, compiled=False, repeats=1) for name in ("mono", "bi")}
    if None in peer.values():
        print("MuJoCo is not installed (`make bench` installs it): no peer measured")
        return
    per_point = {name: times[0] for name, (times, _) in peer.items()}
    counts = df.groupby("config").size()
    mujoco_sweep = sum(counts[name] * per_point[name] for name in per_point) / len(per_worker)
    shown = ", ".join(f"{name} {t:.2f} s" for name, t in per_point.items())
    print(
        f"MuJoCo's loop, one point: {shown}; the same {len(df)} points on {len(per_worker)} "
        f"cores: {mujoco_sweep:.1f} s; eleg's sweep is {mujoco_sweep / wall:.1f}× faster"
    )


if __name__ == "__main__":
    main()
