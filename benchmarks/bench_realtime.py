"""Real time on this machine: how late one tick's commands leave, for the transport alone and for
eleg, side by side in one run, and eleg's ratio to that floor.

For a CAN config (default eleg-udp), three loops on its buses, nodes, rate, spin and CPUs, each
a host that sends SYNC on every bus, waits for every TPDO (up to the feedback timeout) and sends
every RPDO, against a device in another process that answers each bus's SYNC at once:

* raw sockets: UDP multicast with no CAN encoding, the floor of this kernel and machine;
* python-can: `udp_multicast` buses with pre-built frames and no eleg code, the transport's
  floor;
* eleg: `eleg emulate` and `eleg run-hardware --yes`, as a user runs them (the run ends at its
  first trip; every tick it ran counts, the controlled stop's too);
* eleg --live: the same with `--live`, a viewer (a WebSocket client in this process)
  subscribed to every topic, to show what watching a run costs it.

For a serial config (eleg-serial), two: a bare exchange over a pty pair between two processes
with frames of the sizes eleg's CYCLE and STATE have on the wire (the host takes the STATE
that answers its last CYCLE, then writes the next, as eleg's tick does; each on the CPU its
eleg process takes), and eleg as above, with its consumed energy against `eleg simulate`.

Lateness is measured as run-hardware measures it (`tick_lateness_s`): commands sent minus the
tick's deadline, and a loop that falls behind starts afresh instead of catching up in a burst.
Each row also gives the share of the CPUs' time the hypervisor stole while it ran (/proc/stat):
on a VM that share, not the code, decides whether a 1 kHz loop holds. CAN needs root: it runs
inside a loopback-only network namespace that it makes itself.

usage: [sudo] .venv/bin/python benchmarks/bench_realtime.py [SECONDS] [HARDWARE]
"""

import argparse
import asyncio
import contextlib
import inspect
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from multiprocessing import Event, Process
from pathlib import Path
from typing import Any

import can
import numpy as np
import pandas as pd
from can.interfaces.udp_multicast import UdpMulticastBus

from eleg_cli.config.loader import load_hardware
from eleg_cli.errors import ElegError
from eleg_cli.hardware import protocol, serial_frames
from eleg_cli.hardware.pty_link import raw_pty

INSIDE = "ELEG_BENCH_NETNS"
REPO = Path(__file__).resolve().parent.parent
TPDOS = (protocol.TPDO1, protocol.TPDO2)
# the port python-can opens when a bus's options name none
DEFAULT_PORT = inspect.signature(UdpMulticastBus).parameters["port"].default


class RawLink:
    """A bus as a bare UDP multicast socket: the COB id (two bytes), then the data."""

    def __init__(self, group: str, port: int):
        self.address = (group, port)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.bind(("", port))
        membership = struct.pack("4sl", socket.inet_aton(group), socket.INADDR_ANY)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        s.setblocking(False)
        self.sock = s

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, cob: int, data: bytes) -> None:
        self.sock.sendto(struct.pack("<H", cob) + data, self.address)

    def received(self) -> list[int]:
        cobs = []
        try:
            while True:
                cobs.append(struct.unpack_from("<H", self.sock.recv(64))[0])
        except BlockingIOError:
            return cobs


class CanLink:
    """A bus as python-can opens it from the hardware config."""

    def __init__(self, group: str, port: int):
        self.bus = can.Bus(interface="udp_multicast", channel=group, port=port)

    def fileno(self) -> int:
        return self.bus.fileno()

    def send(self, cob: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def received(self) -> list[int]:
        cobs = []
        while (msg := self.bus.recv(timeout=0)) is not None:
            cobs.append(msg.arbitration_id)
        return cobs


def open_links(kind, hw) -> list:
    return [kind(b.channel, b.options.get("port", DEFAULT_PORT)) for b in hw.buses]


def wait_until(deadline: float, spin_s: float) -> None:
    """CyclicBackend's wait: sleep, then spin the last `spin_s`."""
    now = time.perf_counter()
    if deadline - now > spin_s:
        time.sleep(deadline - now - spin_s)
    while time.perf_counter() < deadline:
        continue


def beside(peer, peer_args: tuple, host: Callable[[], Any]):
    """`host()` run here while `peer(*peer_args, ready, stop)` serves in another process."""
    ready, stop = Event(), Event()
    process = Process(target=peer, args=(*peer_args, ready, stop))
    process.start()
    ready.wait()
    cpus = os.sched_getaffinity(0)
    try:
        return host()
    finally:
        os.sched_setaffinity(0, cpus)  # the hosts (and eleg's processes) pin themselves
        stop.set()
        process.join()


def device(kind, hw, ready, stop) -> None:
    """Answer each bus's SYNC with two 8-byte TPDOs per node of that bus."""
    if hw.timing.emulator_cpu is not None:
        os.sched_setaffinity(0, {hw.timing.emulator_cpu})
    links = open_links(kind, hw)
    names = [b.name for b in hw.buses]
    ids = [[n.node_id for n in hw.nodes if n.bus == name] for name in names]
    by_fd = {link.fileno(): k for k, link in enumerate(links)}
    ready.set()
    while not stop.is_set():
        ready_fds, _, _ = select.select(list(by_fd), [], [], 0.05)
        for fd in ready_fds:
            k = by_fd[fd]
            for cob in links[k].received():
                if cob == protocol.SYNC:
                    for node_id in ids[k]:
                        links[k].send(protocol.TPDO1 + node_id, bytes(8))
                        links[k].send(protocol.TPDO2 + node_id, bytes(8))


def host(kind, hw, seconds: float) -> np.ndarray:
    """The host's loop, scheduled as CyclicBackend schedules it; the lateness of every tick."""
    t = hw.timing
    if t.loop_cpu is not None:
        os.sched_setaffinity(0, {t.loop_cpu})
    links = open_links(kind, hw)
    node_link = {n.node_id: links[[b.name for b in hw.buses].index(n.bus)] for n in hw.nodes}
    expected = 2 * len(hw.nodes)
    by_fd = {link.fileno(): link for link in links}
    period = 1.0 / t.rate_Hz
    lateness = np.empty(int(seconds * t.rate_Hz))
    deadline = time.perf_counter() + 0.1
    for k in range(lateness.size):
        wait_until(deadline, t.spin_s)
        for link in links:
            link.send(protocol.SYNC, b"\x01")
        got, give_up = 0, deadline + t.feedback_timeout_s
        while got < expected and (left := give_up - time.perf_counter()) > 0:
            ready_fds, _, _ = select.select(list(by_fd), [], [], left)
            for fd in ready_fds:
                got += sum(c & 0x780 in TPDOS for c in by_fd[fd].received())
        for node_id, link in node_link.items():
            link.send(protocol.RPDO1 + node_id, bytes(protocol.RPDO1_LAYOUT.size))
        sent = time.perf_counter()
        lateness[k] = max(0.0, sent - deadline)
        deadline = max(deadline + period, time.perf_counter())
    return lateness


def cpu_jiffies() -> tuple[int, int]:
    """(stolen, all) jiffies of this VM's CPUs so far (/proc/stat: user … steal; guest time is
    counted in user). Stolen: time the hypervisor gave to someone else while a CPU had work."""
    with open("/proc/stat") as f:
        ticks = [int(x) for x in f.readline().split()[1:9]]
    return ticks[7], sum(ticks)


def with_steal(call: Callable[[], Any]) -> tuple[Any, float]:
    """call()'s result, and the share of the CPUs' time the hypervisor stole meanwhile [%]:
    a floor that trips where this is high is tripped by the machine."""
    stolen, total = cpu_jiffies()
    result = call()
    stolen_after, total_after = cpu_jiffies()
    return result, 100 * (stolen_after - stolen) / max(total_after - total, 1)


def floor(kind, hw, seconds: float) -> np.ndarray:
    return beside(device, (kind, hw), lambda: host(kind, hw, seconds))


def viewer(port: int, received: list[int]) -> threading.Thread:
    """A Foxglove WebSocket client subscribed to every topic of ws://127.0.0.1:port until the
    server closes; `received[0]` counts its messages. It runs at idle priority, as a viewer
    on the leg's own computer should: what it costs to decode is the viewer's, not eleg's."""
    import websockets

    async def watch() -> None:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))  # this thread only
        for _ in range(1200):  # the server starts after commissioning
            try:
                ws = await websockets.connect(
                    f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None
                )
                break
            except OSError:
                await asyncio.sleep(0.05)
        else:
            return
        async with ws:
            with contextlib.suppress(websockets.ConnectionClosed):
                async for raw in ws:
                    if isinstance(raw, bytes):
                        received[0] += 1
                        continue
                    msg = json.loads(raw)
                    if msg["op"] == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    thread = threading.Thread(target=asyncio.run, args=(watch(),), daemon=True)
    thread.start()
    return thread


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def eleg_run(hw_name: str, seconds: float, live: bool = False) -> tuple[pd.DataFrame, str, dict]:
    """`eleg emulate` and `eleg run-hardware` as two processes; the run's timing columns, its
    outcome and its summary. `live`: with --live and a viewer attached (the outcome says how
    many messages it got)."""
    eleg = str(Path(sys.executable).with_name("eleg"))
    with tempfile.TemporaryDirectory() as tmp:
        err = Path(tmp) / "emulate.err"
        with err.open("w") as f:
            emulator = subprocess.Popen(
                [eleg, "emulate", "--config", "mono", "--hardware", hw_name], stderr=f
            )
        try:
            while "emulating" not in err.read_text():
                if emulator.poll() is not None:
                    raise SystemExit(f"eleg emulate failed: {err.read_text()}")
                time.sleep(0.1)
            cmd = [eleg, "run-hardware", "--config", "mono", "--hardware", hw_name, "--yes"]
            cmd += ["--duration", str(seconds), "--out", tmp, "--json"]
            received, watching = [0], None
            if live:
                port = free_port()
                cmd += ["--live", str(port)]
                watching = viewer(port, received)
            done = subprocess.run(cmd, capture_output=True, text=True)
            if watching is not None:
                watching.join(timeout=10)
        finally:
            emulator.send_signal(signal.SIGINT)
            emulator.wait()
        try:
            summary = json.loads(done.stdout)
            run_dir = Path(summary["run_dir"])
        except (ValueError, KeyError):
            raise SystemExit(f"eleg run-hardware wrote no run: {done.stderr.strip()}") from None
        samples = pd.read_parquet(run_dir / "samples.parquet")
        outcome = summary["status"]
        if summary.get("failure_reason"):
            outcome += f": {summary['failure_reason']}"
        if live:
            outcome += f"; the viewer got {received[0]} messages"
        return samples[["tick_lateness_s", "host_work_s"]], outcome, summary


def energy_against_simulate(summary: dict) -> str:
    """The run's consumed energy against `eleg simulate --config mono` over the same span (a
    run that tripped is not compared: its controlled stop is no part of the profile)."""
    if summary["status"] != "completed":
        return f"consumed energy: not compared, the run is {summary['status']}"
    eleg = str(Path(sys.executable).with_name("eleg"))
    seconds = summary["duration_s"]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [eleg, "simulate", "--config", "mono", "--duration", f"{seconds:.6f}"]
        done = subprocess.run([*cmd, "--out", tmp, "--json"], capture_output=True, text=True)
    if done.returncode != 0:
        return f"eleg simulate failed: {done.stderr.strip()}"
    ours, simulated = summary["energy_consumed_J"], json.loads(done.stdout)["energy_consumed_J"]
    return (
        f"consumed energy over {seconds:g} s: eleg {ours:.2f} J, eleg simulate {simulated:.2f} J "
        f"({100 * (ours / simulated - 1):+.2f} %)"
    )


def bridge(master: int, hw, ready, stop) -> None:
    """A bridge that answers every CYCLE-sized frame at once with a STATE-sized one, on the
    CPU `eleg emulate` takes."""
    if hw.timing.emulator_cpu is not None:
        os.sched_setaffinity(0, {hw.timing.emulator_cpu})
    state = bytes(serial_frames.wire_bytes(serial_frames.STATE) - 1) + serial_frames.DELIMITER
    ready.set()
    while not stop.is_set():
        if select.select([master], [], [], 0.05)[0]:
            for _ in range(os.read(master, 4096).count(serial_frames.DELIMITER)):
                os.write(master, state)


def pty_host(fd: int, hw, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The serial host's loop, scheduled as CyclicBackend schedules it: take the STATE that
    answers the last CYCLE (up to the feedback timeout, then one last look, as eleg's host
    does), write the next; every tick's lateness, whether its answer was missing, and the time
    from feedback in hand to the CYCLE written (what eleg records as `host_work_s`)."""
    t = hw.timing
    if t.loop_cpu is not None:
        os.sched_setaffinity(0, {t.loop_cpu})
    cycle = serial_frames.encode(serial_frames.CYCLE, 1, 0x0F, 0, 0, 0, 0, 0)
    period = 1.0 / t.rate_Hz
    lateness = np.empty(int(seconds * t.rate_Hz))
    missing = np.zeros(lateness.size, bool)
    work = np.empty(lateness.size)
    deadline = time.perf_counter() + 0.1
    pending = b""
    for k in range(lateness.size):
        wait_until(deadline, t.spin_s)
        give_up = deadline + t.feedback_timeout_s
        while k and serial_frames.DELIMITER not in pending:
            left = give_up - time.perf_counter()
            if not select.select([fd], [], [], max(left, 0.0))[0]:
                break
            pending += os.read(fd, 4096)
        missing[k] = k > 0 and serial_frames.DELIMITER not in pending
        pending = pending.rpartition(serial_frames.DELIMITER)[2]
        in_hand = time.perf_counter()
        os.write(fd, cycle)
        sent = time.perf_counter()
        work[k] = sent - in_hand
        lateness[k] = max(0.0, sent - deadline)
        deadline = max(deadline + period, time.perf_counter())
    return lateness, missing, work


def first_run(events: np.ndarray, ticks_max: int, period: float, what: str, trip: str) -> str:
    """How many ticks had `what`, the longest run of them, and when `ticks_max` in a row
    (run-hardware's `trip`) first happened: where a floor itself would have stopped the leg."""
    run, longest, first = 0, 0, None
    for k, happened in enumerate(events):
        run = run + 1 if happened else 0
        longest = max(longest, run)
        if run == ticks_max and first is None:
            first = k * period
    where = "never" if first is None else f"first at t = {first:.3f} s"
    return (
        f"{what} {int(events.sum())}, longest run {longest}; {ticks_max} in a row ({trip}): {where}"
    )


def pty_floor(hw, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    master, slave = raw_pty()
    try:
        return beside(bridge, (master, hw), lambda: pty_host(slave, hw, seconds))
    finally:
        os.close(master)
        os.close(slave)


def row(
    name: str, lateness: np.ndarray, period: float, raw_p50: float, steal: float, note: str = ""
) -> str:
    us = lateness * 1e6
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    late = 100 * np.mean(lateness > 0.5 * period)
    return (
        f"| {name} | {us.size} | {p50:.0f} | {p90:.0f} | {p99:.0f} | {late:.1f} | "
        f"{p50 / raw_p50:.1f} | {steal:.1f} | {note} |"
    )


def ratios(ours: np.ndarray, floor_: np.ndarray, period: float) -> str:
    """eleg against its floor: p50 and p99 lateness, and the share of ticks later than half a
    period (a floor share under 0.05 % counts as 0.05 %)."""
    p_ours, p_floor = np.percentile(ours, [50, 99]), np.percentile(floor_, [50, 99])
    late_ours = np.mean(ours > 0.5 * period)
    late_floor = max(np.mean(floor_ > 0.5 * period), 0.0005)
    p50, p99 = p_ours / p_floor
    return (
        f"eleg / floor: lateness p50 {p50:.2f}, p99 {p99:.2f}, "
        f"late ticks {late_ours / late_floor:.2f} (eleg {100 * late_ours:.3f} %, "
        f"floor {100 * np.mean(floor_ > 0.5 * period):.3f} %)"
    )


def watched_row(hw_name: str, seconds: float, period: float, floor_p50: float) -> np.ndarray:
    """eleg --live with a viewer attached, printed as a row; its lateness."""
    (watched, outcome, _), steal = with_steal(lambda: eleg_run(hw_name, seconds, live=True))
    lateness = watched["tick_lateness_s"].to_numpy()
    print(row("eleg --live, a viewer attached", lateness, period, floor_p50, steal, outcome))
    return lateness


def live_cost(watched: np.ndarray, alone: np.ndarray) -> str:
    """What a viewer costs: eleg --live against eleg, p50 and p99 lateness."""
    p50, p99 = np.percentile(watched, [50, 99]) / np.percentile(alone, [50, 99])
    return f"eleg --live / eleg: lateness p50 {p50:.2f}, p99 {p99:.2f}"


TABLE_HEAD = (
    "| loop | ticks | lateness p50 [µs] | p90 [µs] | p99 [µs] | later than half a period [%] "
    "| p50 / floor | stolen by the hypervisor [%] | |\n|---|---|---|---|---|---|---|---|---|"
)


def serial_main(hw, hw_name: str, seconds: float) -> None:
    period = 1.0 / hw.timing.rate_Hz
    (bare, missing, bare_work), floor_steal = with_steal(lambda: pty_floor(hw, seconds))
    (timing, outcome, summary), steal = with_steal(lambda: eleg_run(hw_name, seconds))
    ours, work = timing["tick_lateness_s"].to_numpy(), timing["host_work_s"].to_numpy()
    sizes = [serial_frames.wire_bytes(k) for k in (serial_frames.CYCLE, serial_frames.STATE)]
    print(
        f"{hw_name}: one {sizes[0]} B CYCLE and one {sizes[1]} B STATE a tick at "
        f"{hw.timing.rate_Hz:.0f} Hz, up to {seconds:g} s each"
    )
    print(TABLE_HEAD)
    floor_p50 = np.percentile(bare, 50) * 1e6
    stale = hw.timing.stale_ticks_max
    note = first_run(missing, stale, period, "answers missing", "the stale-feedback trip")
    print(row("pty, bare exchange", bare, period, floor_p50, floor_steal, note))
    print(row("eleg", ours, period, floor_p50, steal, outcome))
    watched_lateness = watched_row(hw_name, seconds, period, floor_p50)
    print(ratios(ours, bare, period))
    print(energy_against_simulate(summary))
    print(live_cost(watched_lateness, ours))
    us = [np.percentile(x, [50, 99]) * 1e6 for x in (bare_work, work)]
    print(
        f"host work (feedback in hand → commands written) p50 / p99: floor {us[0][0]:.0f} / "
        f"{us[0][1]:.0f} µs, eleg {us[1][0]:.0f} / {us[1][1]:.0f} µs"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("seconds", nargs="?", type=float, default=10.0, help="each loop's length")
    parser.add_argument("hardware", nargs="?", default="eleg-udp", help="a udp_multicast config")
    args = parser.parse_args()
    seconds, hw_name = args.seconds, args.hardware
    if not seconds > 0:
        parser.error(f"seconds: {seconds:g} is not a positive number")
    try:
        hw, _ = load_hardware(hw_name, [REPO / "configs"])
    except ElegError as e:
        raise SystemExit(str(e)) from None
    if hw.serial is not None:
        return serial_main(hw, hw_name, seconds)
    if os.environ.get(INSIDE) != "1":
        if os.geteuid() != 0:
            raise SystemExit("run as root: the benchmark makes a loopback-only network namespace")
        script = 'ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec "$@"'
        argv = ["unshare", "-n", "sh", "-c", script, "sh", sys.executable, *sys.argv]
        os.execvpe("unshare", argv, os.environ | {INSIDE: "1"})
    if not hw.buses or any(b.interface != "udp_multicast" for b in hw.buses):
        raise SystemExit(f"{hw_name}: needs [[buses]], every one of them udp_multicast")
    period = 1.0 / hw.timing.rate_Hz
    raw, raw_steal = with_steal(lambda: floor(RawLink, hw, seconds))
    pycan, pycan_steal = with_steal(lambda: floor(CanLink, hw, seconds))
    (timing, outcome, summary), steal = with_steal(lambda: eleg_run(hw_name, seconds))
    ours = timing["tick_lateness_s"].to_numpy()
    raw_p50 = np.percentile(raw, 50) * 1e6
    frames = f"{len(hw.buses)} SYNC, {2 * len(hw.nodes)} TPDO, {len(hw.nodes)} RPDO a tick"
    print(f"{hw_name}: {frames} at {hw.timing.rate_Hz:.0f} Hz, up to {seconds:g} s each")
    print(TABLE_HEAD.replace("p50 / floor", "p50 / raw sockets"))
    late = hw.timing.missed_deadlines_max
    for name, floor_, floor_steal in (
        ("raw sockets", raw, raw_steal),
        ("python-can", pycan, pycan_steal),
    ):
        note = first_run(floor_ > 0.5 * period, late, period, "late", "the missed-deadlines trip")
        print(row(name, floor_, period, raw_p50, floor_steal, note))
    print(row("eleg", ours, period, raw_p50, steal, outcome))
    watched_lateness = watched_row(hw_name, seconds, period, raw_p50)
    print(ratios(ours, pycan, period).replace("floor", "python-can"))
    print(energy_against_simulate(summary))
    print(live_cost(watched_lateness, ours))


if __name__ == "__main__":
    main()
