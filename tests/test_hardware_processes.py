"""run-hardware and emulate as two real processes. Over udp_multicast in a loopback-only network
namespace (root only; skipped with the reason otherwise): a real SIGINT to run-hardware gives
the controlled stop, status aborted, exit 130, every sample kept. Over emulated SLCAN adapters
on pseudo-terminals, and over the emulated serial bridge on a pty (anyone): commissioning, a
short run, a SIGTERM. And `make bench-realtime` (root), shortened."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest
from conftest import ELEG, emulating, serial_bridge, wait_until

from eleg_cli import names


def netns_available() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip is not installed"
    probe = subprocess.run(
        ["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True, text=True
    )
    return None if probe.returncode == 0 else f"cannot create a network namespace: {probe.stderr}"


@pytest.mark.skipif(bool(netns_available()), reason=str(netns_available()))
def test_sigint_to_run_hardware_is_a_controlled_stop(tmp_path):
    out = tmp_path / "runs"
    script = textwrap.dedent(
        f"""
        ip link set lo up && ip route add 224.0.0.0/4 dev lo
        {ELEG} emulate --config mono --hardware eleg-udp --step-locked 2> {tmp_path}/emu.err &
        EMU=$!
        for i in $(seq 1 1200); do  # until it serves (a cold kernel cache compiles first)
            grep -q emulating {tmp_path}/emu.err 2> /dev/null && break
            sleep 0.1
        done
        {ELEG} run-hardware --config mono --hardware eleg-udp --yes --step-locked \\
            --duration 30 --out {out} --json > {tmp_path}/host.json 2> {tmp_path}/host.err &
        HOST=$!
        for i in $(seq 1 600); do
            ls {out}/*/samples.parquet/part-000000.parquet > /dev/null 2>&1 && break
            sleep 0.1
        done
        kill -INT $HOST
        wait $HOST
        echo $? > {tmp_path}/host.code
        kill -INT $EMU
        wait $EMU
        """
    )
    subprocess.run(["unshare", "-n", "bash", "-c", script], timeout=300, check=False)
    code = int((tmp_path / "host.code").read_text())
    err = (tmp_path / "host.err").read_text()
    assert code == 130, err + (tmp_path / "emu.err").read_text()
    assert "Traceback" not in err
    summary = json.loads((tmp_path / "host.json").read_text())
    assert summary["status"] == "aborted"
    run = Path(summary["run_dir"])
    meta = json.loads((run / "metadata.json").read_text())
    assert meta["status"] == "aborted" and "SIGINT" in meta["failure_reason"]
    df = pd.read_parquet(run / "samples.parquet")
    assert len(df) == meta["ticks"] == meta["profile_ticks"] + 500  # then the 0.5 s stop
    assert meta["profile_ticks"] >= 2000
    assert abs(df[names.current("pb", "knee")].iloc[-1]) < 0.2  # ramped down
    assert not list(run.rglob("*.partial"))
    # the headline numbers are the profile's, in summary.json as in analyze (issue 23, 6 + 10)
    analyzed = subprocess.run([ELEG, "analyze", str(run), "--json"], capture_output=True, text=True)
    (result,) = json.loads(analyzed.stdout)["runs"].values()
    kept = json.loads((run / "summary.json").read_text())
    assert kept["ticks"] == meta["profile_ticks"] and kept["controlled_stop_s"] == 0.5
    assert result["energy"]["energy_consumed_J"] == pytest.approx(kept["energy_consumed_J"], 1e-6)


@pytest.mark.slow
def test_run_hardware_over_emulated_slcan_adapters(tmp_path):
    """No root needed: `eleg emulate` opens three emulated SLCAN adapters on pseudo-terminals,
    `eleg run-hardware` reaches them through python-can's `slcan` interface, as it would a
    CANable. A dry run commissions every drive; a short step-locked run completes with every
    tick recorded; stopping the emulator removes the adapters' links."""
    shipped = Path(__file__).resolve().parents[1] / "configs" / "hardware"
    text = (shipped / "eleg-slcan.toml").read_text()
    text = text.replace("/tmp/eleg-slcan-", f"{tmp_path}/slcan-")
    hw = tmp_path / "eleg-slcan.toml"
    hw.write_text(text)
    shutil.copy(shipped / "eleg-drive.eds", tmp_path)
    with emulating(hw, tmp_path):
        assert sorted(p.name for p in tmp_path.glob("slcan-*")) == ["slcan-a", "slcan-b", "slcan-c"]
        host = [ELEG, "run-hardware", "--config", "mono", "--hardware", str(hw)]
        dry = subprocess.run([*host, "--dry-run"], capture_output=True, text=True, timeout=120)
        assert dry.returncode == 0 and "every drive found, checked and configured" in dry.stdout
        out = tmp_path / "runs"
        run = subprocess.run(
            [*host, "--yes", "--step-locked", "--duration", "0.3", "--out", str(out), "--json"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr
        summary = json.loads(run.stdout)
        assert summary["status"] == "completed" and summary["energy_consumed_J"] > 0
        meta = json.loads((Path(summary["run_dir"]) / "metadata.json").read_text())
        df = pd.read_parquet(Path(summary["run_dir"]) / "samples.parquet")
        assert len(df) == meta["ticks"] >= 300 and df[names.q("knee")].notna().all()
    assert not list(tmp_path.glob("slcan-*"))  # the links went with the adapters


def test_run_hardware_over_the_emulated_serial_bridge(tmp_path):
    """No root needed: `eleg emulate` serves the serial bridge on a pseudo-terminal,
    `eleg run-hardware` opens its link with pyserial as it would /dev/ttyACM0. A dry run
    commissions the bridge; a SIGTERM in the middle of a step-locked run is a controlled stop
    (exit 143, status aborted, every tick recorded); stopping the emulator removes its link."""
    with serial_bridge(tmp_path) as (link, hw):
        assert link.is_symlink() and Path(os.readlink(link)).exists()
        host = [ELEG, "run-hardware", "--config", "mono", "--hardware", str(hw)]
        dry = subprocess.run([*host, "--dry-run"], capture_output=True, text=True, timeout=120)
        assert dry.returncode == 0, dry.stderr
        assert "bus serial: 5 drives, load 43.5 %" in dry.stdout
        out = tmp_path / "runs"
        run = subprocess.Popen(
            [*host, "--yes", "--step-locked", "--duration", "60", "--out", str(out), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        second_part = lambda: bool(list(out.glob("*/samples.parquet/part-000001.parquet")))  # noqa: E731
        wait_until(second_part, run, "2 s on disk")
        run.send_signal(signal.SIGTERM)
        stdout, stderr = run.communicate(timeout=120)
        assert run.returncode == 143, stderr
        summary = json.loads(stdout)
        assert summary["status"] == "aborted" and "Traceback" not in stderr
        meta = json.loads((Path(summary["run_dir"]) / "metadata.json").read_text())
        assert "SIGTERM" in meta["failure_reason"]
        df = pd.read_parquet(Path(summary["run_dir"]) / "samples.parquet")
        assert len(df) == meta["ticks"] == meta["profile_ticks"] + 500 >= 2500
        assert abs(df[names.current("pb", "knee")].iloc[-1]) < 0.2  # ramped down
    assert not os.path.lexists(link)


def test_a_sigkilled_run_hardware_leaves_its_writer_to_finish_quietly(tmp_path):
    """The writer process finds its parent gone, finishes the files and frees the ring: no
    ConnectionResetError traceback, no leaked shared memory, the samples readable."""
    with serial_bridge(tmp_path) as (_, hw):
        out = tmp_path / "killed"
        run = subprocess.Popen(
            [ELEG, "run-hardware", "--config", "mono", "--hardware", str(hw), "--yes",
             "--step-locked", "--duration", "60", "--out", str(out)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        parts = lambda: bool(list(out.glob("*/samples.parquet/part-000001.parquet")))  # noqa: E731
        wait_until(parts, run, "2 s on disk")
        run.kill()
        _, stderr = run.communicate(timeout=60)  # also the orphaned writer's words: its stderr
    assert "Traceback" not in stderr and "leaked" not in stderr, stderr
    (killed,) = out.iterdir()
    assert len(pd.read_parquet(killed / "samples.parquet")) >= 2000


@pytest.mark.slow
@pytest.mark.skipif(bool(netns_available()), reason=str(netns_available()))
def test_bench_realtime_measures_raw_sockets_python_can_and_eleg_side_by_side():
    """`make bench-realtime`, shortened: the two floors with every tick they ran, eleg, and
    eleg --live with a viewer that received messages."""
    repo = Path(__file__).resolve().parent.parent
    bench = [sys.executable, str(repo / "benchmarks" / "bench_realtime.py"), "0.3"]
    done = subprocess.run(bench, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = [line.split("|")[1:-1] for line in done.stdout.splitlines() if line.startswith("| ")]
    header, table = rows[0], rows[1:]
    assert "later than half a period [%]" in header[5]
    assert "stolen by the hypervisor [%]" in header[7]
    live = "eleg --live, a viewer attached"
    assert [r[0].strip() for r in table] == ["raw sockets", "python-can", "eleg", live]
    assert [int(r[1]) for r in table[:2]] == [300, 300] and int(table[2][1]) > 0
    assert all(0.0 <= float(r[5]) <= 100.0 for r in table)
    assert all(0.0 <= float(r[7]) <= 100.0 for r in table)  # stolen by the hypervisor
    assert_a_viewer_watched(table[3], done.stdout)


def assert_a_viewer_watched(row: list[str], stdout: str) -> None:
    """The --live row's viewer got messages, and the cost of watching is printed."""
    (got,) = re.findall(r"the viewer got (\d+) messages", row[-1])
    assert int(got) > 0 and int(row[1]) > 0
    assert re.search(r"eleg --live / eleg: lateness p50 [\d.]+, p99 [\d.]+", stdout)


@pytest.mark.slow
def test_bench_realtime_measures_the_bare_pty_exchange_and_eleg_side_by_side(tmp_path):
    """`make bench-realtime`'s serial half, shortened (no root: a pty): the bare exchange with
    every tick it ran, eleg's run (and with --live), and eleg's ratios to that floor."""
    repo = Path(__file__).resolve().parent.parent
    shipped = (repo / "configs" / "hardware" / "eleg-serial.toml").read_text()
    hw = tmp_path / "eleg-serial.toml"
    hw.write_text(shipped.replace("/tmp/eleg-serial", str(tmp_path / "link")))
    bench = [sys.executable, str(repo / "benchmarks" / "bench_realtime.py"), "0.3", str(hw)]
    done = subprocess.run(bench, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = [line.split("|")[1:-1] for line in done.stdout.splitlines() if line.startswith("| ")]
    table = rows[1:]
    live = "eleg --live, a viewer attached"
    assert [r[0].strip() for r in table] == ["pty, bare exchange", "eleg", live]
    assert int(table[0][1]) == 300 and int(table[1][1]) > 0
    assert_a_viewer_watched(table[2], done.stdout)
    assert all(0.0 <= float(r[5]) <= 100.0 for r in table)
    assert all(0.0 <= float(r[7]) <= 100.0 for r in table)  # stolen by the hypervisor
    assert re.search(
        r"eleg / floor: lateness p50 [\d.]+, p99 [\d.]+, late ticks [\d.]+", done.stdout
    )
