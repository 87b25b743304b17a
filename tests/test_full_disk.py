"""A run that fills its disk (a real 3 MiB tmpfs when a mount namespace can be made, and a
file-size limit, which needs nothing): status `failed` with the cause named, a summary of what
was written, nothing that looks complete, nothing `.partial` or reserved left behind."""

import json
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ELEG = str(Path(sys.executable).with_name("eleg"))
GAIN = "control.pretension.gain"


def mount_namespace_available() -> str | None:
    if shutil.which("unshare") is None:
        return "unshare is not installed"
    probe = subprocess.run(
        ["unshare", "-m", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt"],
        capture_output=True,
        text=True,
    )
    return None if probe.returncode == 0 else f"cannot mount a tmpfs: {probe.stderr.strip()}"


def check_failed_run(run: Path, words: str) -> None:
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["status"] == "failed" and words in meta["failure_reason"], meta
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "failed" and words in summary["failure_reason"]
    assert not [p.name for p in run.rglob(".*")]  # no .partial, no .reserve
    df = pd.read_parquet(run / "samples.parquet")
    assert len(df) == meta["ticks"] > 0  # every part that was written is whole


@pytest.mark.skipif(bool(mount_namespace_available()), reason=str(mount_namespace_available()))
def test_a_full_disk_fails_the_run_and_says_so(tmp_path):
    kept = tmp_path / "kept"
    script = (
        "mount -t tmpfs -o size=3m tmpfs /mnt && "
        f"{ELEG} simulate --config mono --duration 30 --out /mnt/runs --json > {tmp_path}/out.json"
        f" 2> {tmp_path}/err; echo $? > {tmp_path}/code; cp -a /mnt/runs {kept}"
    )
    subprocess.run(["unshare", "-m", "sh", "-c", script], timeout=300, check=True)
    assert (tmp_path / "code").read_text().strip() == "1"
    err = (tmp_path / "err").read_text()
    assert "disk full" in err and "Traceback" not in err
    out = json.loads((tmp_path / "out.json").read_text())
    assert out["status"] == "failed" and "disk full" in out["failure_reason"]
    (run,) = kept.iterdir()
    check_failed_run(run, "disk full")


def test_a_file_size_limit_fails_the_run_and_says_so(tmp_path):
    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, 1_000_000))

    done = subprocess.run(
        [ELEG, "simulate", "--config", "mono", "--duration", "30", "--out", tmp_path, "--json"],
        preexec_fn=limit,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 1 and "Traceback" not in done.stderr, done.stderr
    assert "file too large" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1  # one line, not one per unwritten message
    (run,) = tmp_path.iterdir()
    check_failed_run(run, "file too large")


@pytest.mark.skipif(bool(mount_namespace_available()), reason=str(mount_namespace_available()))
def test_analysing_a_read_only_run_is_one_line(tmp_path):
    runs = tmp_path / "runs"
    res = subprocess.run(
        [ELEG, "simulate", "--config", "mono", "--duration", "1", "--out", runs, "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    run = json.loads(res.stdout)["run_dir"]
    script = f"mount --bind -o ro {run} {run} && {ELEG} analyze {run}"
    done = subprocess.run(["unshare", "-m", "sh", "-c", script], capture_output=True, text=True)
    assert done.returncode == 2 and "Traceback" not in done.stderr, done.stderr
    assert "cannot write the analysis tables (Read-only file system)" in done.stderr


@pytest.mark.slow
@pytest.mark.skipif(bool(mount_namespace_available()), reason=str(mount_namespace_available()))
def test_a_full_disk_fails_optimize_sweep_and_report_in_one_line(tmp_path, report_source):
    """300 KiB: room for the run directories' start, not for their tables and figures."""
    commands = {
        "optimize": "optimize --config mono --out /mnt/o",
        "sweep": f"sweep --grid {GAIN}=[1e-7,2e-7,3e-7] --duration 2 --keep-runs --out /mnt/s",
        "report": f"report {report_source} --out /mnt/report",
    }
    script = (
        "mount -t tmpfs -o size=300k tmpfs /mnt && "
        + " ; ".join(
            f"{ELEG} {c} 2> {tmp_path}/{k}.err; echo $? > {tmp_path}/{k}.code"
            for k, c in commands.items()
        )
        + f"; cp -a /mnt {tmp_path}/kept"
    )
    subprocess.run(["unshare", "-m", "sh", "-c", script], timeout=300, check=True)
    for kind in commands:
        err = (tmp_path / f"{kind}.err").read_text()
        assert "disk full" in err and "Traceback" not in err and err.count("\n") == 1, err
        assert (tmp_path / f"{kind}.code").read_text().strip() == ("2" if kind == "report" else "1")
    (optimize,) = (tmp_path / "kept" / "o").iterdir()
    summary = json.loads((optimize / "summary.json").read_text())
    assert summary["status"] == "failed" and "disk full" in summary["failure_reason"]
    (sweep,) = (tmp_path / "kept" / "s").iterdir()
    assert json.loads((sweep / "metadata.json").read_text())["status"] == "failed"
    assert not (tmp_path / "kept" / "report").exists()  # a report is whole or absent
    assert not [p for p in (tmp_path / "kept").rglob(".*")]  # nothing .partial or reserved


@pytest.fixture(scope="module")
def report_source(tmp_path_factory):
    out = tmp_path_factory.mktemp("src")
    res = subprocess.run([ELEG, "simulate", "--config", "mono", "--duration", "0.5", "--out",
                          str(out), "--json"], capture_output=True, text=True)  # fmt: skip
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)["run_dir"]


@pytest.mark.parametrize(
    "where, command",
    [
        *[(w, c) for w in ("proc", "loop", "too long") for c in ("simulate", "report")],
        ("too long", "optimize"),
        ("loop", "sweep"),
    ],
)
def test_an_out_that_cannot_be_is_one_line_for_every_command(
    tmp_path, report_source, where, command
):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    out = {
        "proc": "/proc/self/eleg-runs",
        "loop": str(tmp_path / "a"),
        "too long": str(tmp_path / "/".join(["d" * 200] * 30)),
    }[where]
    args = {
        "simulate": ["simulate", "--config", "mono", "--duration", "0.1"],
        "optimize": ["optimize", "--config", "mono"],
        "sweep": ["sweep", "--grid", f"{GAIN}=[1e-7]", "--duration", "0.1"],
        "report": ["report", report_source],
    }[command]
    res = subprocess.run([ELEG, *args, "--out", out], capture_output=True, text=True)
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith(f"Error: --out {out}") and res.stderr.count("\n") == 1, res.stderr
