"""Speed of `eleg identify`: two parameters over a 30 s run (the issue's acceptance, ≤ 60 s on
2 cores). The run: `eleg emulate` of a mono leg with a 22.5 kg trunk and a 7800 N/m knee
tendon, step-locked over the serial bridge, and `eleg run-hardware --duration 30` of the
shipped mono. Printed beside it, in the same run: one `eleg simulate --duration 30` (a single
replay as a user runs it, its start-up included), and the command's time as a multiple of it.
"""

import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FIT = ["--fit", "leg.trunk.mass_kg", "--fit", "esb.knee.stiffness_N_per_m"]


def timed(cmd: list[str]) -> tuple[float, dict]:
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0, json.loads(done.stdout)


def measured_run(eleg: str, tmp: Path) -> Path:
    hw = tmp / "eleg-serial.toml"
    shipped = (REPO / "configs" / "hardware" / "eleg-serial.toml").read_text()
    hw.write_text(shipped.replace("/tmp/eleg-serial", str(tmp / "bridge")))
    err = tmp / "emulate.err"
    sets = ["--set", "leg.trunk.mass_kg=22.5", "--set", "esb.knee.stiffness_N_per_m=7800"]
    with err.open("w") as f:
        emulator = subprocess.Popen(
            [eleg, "emulate", "--config", "mono", *sets, "--hardware", str(hw), "--step-locked"],
            stderr=f,
        )
    try:
        while "emulating" not in err.read_text():
            if emulator.poll() is not None:
                raise SystemExit(f"eleg emulate failed: {err.read_text()}")
            time.sleep(0.1)
        _, summary = timed(
            [
                eleg,
                "run-hardware",
                "--config",
                "mono",
                "--hardware",
                str(hw),
                "--yes",
                "--step-locked",
                "--duration",
                "30",
                "--out",
                str(tmp),
                "--json",
            ]
        )
    finally:
        emulator.send_signal(signal.SIGINT)
        emulator.wait()
    return Path(summary["run_dir"])


def main() -> None:
    eleg = str(Path(sys.executable).with_name("eleg"))
    with tempfile.TemporaryDirectory() as tmp:
        run = measured_run(eleg, Path(tmp))
        one, _ = timed(
            [eleg, "simulate", "--config", "mono", "--duration", "30", "--out", tmp, "--json"]
        )
        wall, s = timed([eleg, "identify", str(run), *FIT, "--out", tmp, "--json"])
    solver = s["solver"]
    fitted = {k: round(v["fitted"], 4) for k, v in s["parameters"].items()}
    print(f"eleg identify, 2 parameters over 30 s: {wall:.1f} s (target ≤ 60 s)")
    print(
        f"  the fit: {solver['wall_s']:.1f} s, {solver['evaluations']} replays in "
        f"{solver['passes']} passes; the rest: start-up, cluster, files, the replay run"
    )
    print(f"  one eleg simulate --duration 30: {one:.2f} s; identify / simulate = {wall / one:.1f}")
    print(f"  fitted {fitted} (the emulated leg: 22.5 kg, 7800 N/m)")


if __name__ == "__main__":
    main()
