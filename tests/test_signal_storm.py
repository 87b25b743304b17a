"""SIGINT, SIGTERM and SIGKILL to real `eleg simulate --config mono` processes (140 s profile)
at 20 random moments, from start-up to the last write (seeded, so a failure reproduces). Each
outcome is one of: nothing written (a signal before the run directory exists); `completed`
with every tick; `aborted` with every tick before the signal, a summary and nothing partial;
or, after SIGKILL, `running` — visibly incomplete — with every written sample readable from
t = 0 without a gap, and the log's whole chunks readable (no log and no sample when killed
while the run directory was being set up). Never anything else.

`pytest -m slow tests/test_signal_storm.py -s` prints the tally."""

import json
import random
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from eleg_cli import names
from eleg_cli.store.mcap_log import read_messages

ELEG = str(Path(sys.executable).with_name("eleg"))
TICKS = 140_000
SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)


def outcome_of(out: Path, proc: subprocess.Popen, signum: int) -> str:
    """Check one signalled run against the promises above; returns its kind of outcome."""
    stdout, stderr = proc.communicate(timeout=120)
    assert "Traceback" not in stderr, stderr
    runs = list(out.iterdir())
    if not runs:  # before the run directory: the process ends at once, nothing written
        assert proc.returncode in (128 + signum, -signum), (proc.returncode, stderr)
        return "nothing written"
    (run,) = runs
    meta = json.loads((run / "metadata.json").read_text())
    parts = list((run / "samples.parquet").glob("part-*.parquet"))
    df = pd.read_parquet(run / "samples.parquet") if parts else pd.DataFrame({names.TIME: []})
    t = df[names.TIME].to_numpy()  # (killed before its first chunk: no part, no row)
    if len(t):
        assert t[0] == 0.0 and np.allclose(np.diff(t), 1e-3, rtol=1e-6)  # no gap
    if meta["status"] == "completed":
        assert len(df) == meta["ticks"] == TICKS
        assert json.loads((run / "summary.json").read_text())["status"] == "completed"
        return "completed"
    if signum == signal.SIGKILL:
        assert meta["status"] == "running"  # visibly incomplete
        if not (run / "log.mcap").exists():  # killed while the directory was being set up
            assert not len(t)  # (found by CI: the faster start-up moved a moment into it)
            return "killed: incomplete"
        logged = sum(1 for _, c, _ in read_messages(run / "log.mcap") if c.topic == "/eleg/joints")
        assert logged <= TICKS
        return "killed: incomplete"
    assert proc.returncode == 128 + signum, stderr
    assert meta["status"] == "aborted" and len(df) == meta["ticks"] < TICKS
    assert json.loads((run / "summary.json").read_text())["status"] == "aborted"
    assert not list(run.rglob("*.partial")) and not list(run.rglob(".reserve"))
    return "aborted"


@pytest.mark.slow
def test_signals_at_20_random_moments_leave_complete_or_visibly_incomplete_runs(tmp_path):
    rng = random.Random(20261215)
    tally: Counter = Counter()
    # one undisturbed run sets the span the signals are spread over (start-up to exit)
    t0 = time.monotonic()
    subprocess.run(
        [ELEG, "simulate", "--config", "mono", "--out", tmp_path / "w"],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    span_s = time.monotonic() - t0
    for i in range(20):
        out = tmp_path / f"run{i}"
        out.mkdir()
        signum = rng.choice(SIGNALS)
        delay = rng.uniform(0.0, span_s * 1.05)
        proc = subprocess.Popen(
            [ELEG, "simulate", "--config", "mono", "--out", str(out), "--json"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        time.sleep(delay)
        if proc.poll() is None:
            proc.send_signal(signum)
        kind = outcome_of(out, proc, signum)
        tally[f"{signal.Signals(signum).name} → {kind}"] += 1
    print(f"\n20 signals over {span_s:.1f} s: " + ", ".join(f"{k}: {n}" for k, n in tally.items()))
    assert sum(tally.values()) == 20
