"""`--live`: a run served as it goes over the Foxglove WebSocket protocol, watched by real
clients (the `websockets` package speaking the protocol as Foxglove does), their messages
decoded by rosbags and compared with the run's own samples; what viewers cost the run; and
every bad --live, --live-rate and --pace refused before a run directory exists."""

import asyncio
import json
import re
import socket
import struct
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import websockets
from click.testing import CliRunner
from conftest import ELEG, serial_bridge
from mcap.reader import make_reader

from eleg_cli import names
from eleg_cli.cli.main import cli

# what Foxglove offers; foxglove-sdk's server speaks the first, the same protocol renamed
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
DURATION_S = 6.0
JOINT_STATE = "sensor_msgs/msg/JointState"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Viewer:
    """What one client saw: the server's info, the advertised topics, and every message
    (arrival on the monotonic clock, topic, CDR payload)."""

    leave_after_s: float | None = None  # disconnect this long after the first message
    info: dict = field(default_factory=dict)
    topics: dict[int, str] = field(default_factory=dict)
    channels: list[dict] = field(default_factory=list)  # as advertised
    messages: list[tuple[float, str, bytes]] = field(default_factory=list)
    refusals: list[dict] = field(default_factory=list)  # the server's status messages

    def of(self, topic: str) -> list[tuple[float, bytes]]:
        return [(t, m) for t, top, m in self.messages if top == topic]


async def _watch(url: str, viewer: Viewer, deadline: float) -> None:
    while True:  # until the run's server listens
        try:
            ws = await websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)
    async with ws:
        viewer.info = {"subprotocol": ws.subprotocol, **json.loads(await ws.recv())}
        subscriptions: dict[int, str] = {}
        # a viewer may only watch: publishing into the run is refused
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 1, "topic": "/cmd", "encoding": "json", "schemaName": "x"}]}))  # fmt: skip
        first = None
        try:
            async for raw in ws:
                now = time.monotonic()
                if isinstance(raw, str):
                    msg = json.loads(raw)
                    if msg["op"] == "advertise":
                        new = [c for c in msg["channels"] if c["id"] not in viewer.topics]
                        viewer.topics |= {c["id"]: c["topic"] for c in msg["channels"]}
                        viewer.channels += new
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in new]
                        subscriptions |= {c["id"]: c["topic"] for c in new}
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    elif msg["op"] == "status":
                        viewer.refusals.append(msg)
                    continue
                if raw[0] == 1:  # message data: opcode, subscription id, log time, payload
                    (sub,) = struct.unpack_from("<I", raw, 1)
                    viewer.messages.append((now, subscriptions[sub], raw[13:]))
                    first = first or now
                if (
                    viewer.leave_after_s is not None
                    and first
                    and now - first > viewer.leave_after_s
                ):
                    return
        except websockets.ConnectionClosed:
            pass  # the run ended


def watch(port: int, viewers: list[Viewer], timeout_s: float = 180) -> threading.Thread:
    """A thread running every viewer against ws://127.0.0.1:port until the server closes."""
    deadline = time.monotonic() + timeout_s

    async def all_of_them():
        await asyncio.gather(*(_watch(f"ws://127.0.0.1:{port}", v, deadline) for v in viewers))

    thread = threading.Thread(target=asyncio.run, args=(all_of_them(),), daemon=True)
    thread.start()
    return thread


def decode_joint_states(payloads: list[bytes]):
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    return [store.deserialize_cdr(p, JOINT_STATE) for p in payloads]


def positions_equal_the_samples(viewer: Viewer, run_dir: Path) -> int:
    """Every /joint_states a viewer got equals samples.parquet at its stamp; returns how many."""
    meta = json.loads((run_dir / "metadata.json").read_text())
    started_ns = int(pd.Timestamp(meta["started_utc"]).value)
    df = pd.read_parquet(run_dir / "samples.parquet")
    t_ms = np.round(df[names.TIME].to_numpy() * 1e3).astype(np.int64)
    q = df[[names.q(j) for j in names.JOINTS]].to_numpy()
    states = decode_joint_states([m for _, m in viewer.of("/joint_states")])
    for s in states:
        stamp_ns = s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec
        (k,) = np.flatnonzero(t_ms == round((stamp_ns - started_ns) / 1e6))
        assert list(s.name) == list(names.JOINTS)
        np.testing.assert_allclose(s.position, q[k], rtol=0, atol=1e-6)
    return len(states)


@pytest.fixture(scope="module")
def watched(tmp_path_factory):
    """`eleg simulate --pace 1 --live`, watched by five viewers from start to end and one that
    leaves after 2 s; and the same run unwatched. Returns (viewers, run dir, its summary, the
    unwatched summary, wall time of the watched run)."""
    out = tmp_path_factory.mktemp("live")
    port = free_port()
    viewers = [Viewer() for _ in range(5)] + [Viewer(leave_after_s=2.0)]
    thread = watch(port, viewers)
    started = time.monotonic()
    run = subprocess.run(
        [ELEG, "simulate", "--config", "mono", "--duration", str(DURATION_S), "--pace", "1",
         "--live", f"127.0.0.1:{port}", "--out", str(out / "watched"), "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    wall = time.monotonic() - started
    assert run.returncode == 0, run.stderr
    thread.join(timeout=30)
    assert not thread.is_alive()
    alone = CliRunner().invoke(
        cli, ["simulate", "--config", "mono", "--duration", str(DURATION_S), "--json",
              "--out", str(out / "alone")],
    )  # fmt: skip
    assert alone.exit_code == 0, alone.output
    summary = json.loads(run.stdout)
    return viewers, Path(summary["run_dir"]), summary, json.loads(alone.output), wall


def test_the_server_advertises_the_logs_topics_and_offers_nothing_to_command(watched):
    viewers, run_dir, *_ = watched
    info = viewers[0].info
    assert info["op"] == "serverInfo" and info["subprotocol"] == "foxglove.sdk.v1"
    assert info["capabilities"] == []  # no clientPublish, parameters, services
    topics = set(viewers[0].topics.values())
    assert {"/joint_states", "/tf", "/robot_description", "/rosout"} <= topics
    with (run_dir / "log.mcap").open("rb") as f:  # the log's names, schemas and encodings
        summary = make_reader(f).get_summary()
    logged = {
        (c.topic, c.message_encoding, summary.schemas[c.schema_id].name,
         summary.schemas[c.schema_id].encoding, summary.schemas[c.schema_id].data.decode())
        for c in summary.channels.values()
    }  # fmt: skip
    served = {
        (c["topic"], c["encoding"], c["schemaName"], c["schemaEncoding"], c["schema"])
        for c in viewers[0].channels
    }
    assert served == logged
    for v in viewers:
        assert v.refusals, "advertising a channel to publish on should be refused"
    urdf = (run_dir / "robot.urdf").read_text()
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for v in viewers:  # each gets the leg's URDF when it subscribes, however late
        (_, payload), *_ = v.of("/robot_description")
        assert store.deserialize_cdr(payload, "std_msgs/msg/String").data == urdf


def test_joint_states_arrive_through_the_run_and_equal_the_samples(watched):
    viewers, run_dir, summary, _, wall = watched
    assert summary["status"] == "completed"
    assert wall >= DURATION_S  # paced at real time
    for v in viewers[:5]:
        arrivals = np.array([t for t, _ in v.of("/joint_states")])
        assert len(arrivals) >= 100
        # spread over the run, not in bursts: at 50 Hz, no silence of half a second
        assert arrivals[-1] - arrivals[0] >= DURATION_S - 1.0
        assert np.diff(arrivals).max() < 0.5
        assert positions_equal_the_samples(v, run_dir) == len(arrivals)
    left = viewers[5]
    assert 50 <= len(left.of("/joint_states")) < len(viewers[0].of("/joint_states"))


def test_viewers_cost_the_run_nothing(watched):
    """Five viewers and one leaving mid-run: the energy of the run unwatched, to 1e-9, and the
    same files (parts gathered to 2 s whatever the live chunks)."""
    _, run_dir, summary, alone, _ = watched
    assert summary["energy_consumed_J"] == pytest.approx(alone["energy_consumed_J"], rel=1e-9)
    for key in ("energy_consumed_pb_J", "energy_consumed_esb_J", "peak_electrical_power_W"):
        assert summary[key] == pytest.approx(alone[key], rel=1e-9)
    parts = sorted((run_dir / "samples.parquet").iterdir())
    assert [len(pd.read_parquet(p)) for p in parts] == [2000, 2000, 2000]
    watched_df = pd.read_parquet(run_dir / "samples.parquet")
    alone_df = pd.read_parquet(Path(alone["run_dir"]) / "samples.parquet")
    pd.testing.assert_frame_equal(  # every value but the wall clock's
        watched_df.drop(columns="time_utc"), alone_df.drop(columns="time_utc")
    )


def test_run_hardware_serves_live_from_its_writer_process(tmp_path):
    """run-hardware --live over the emulated serial bridge: a viewer gets the leg's joint
    states, equal to the samples, from a server in the writer process, not the loop's."""
    with serial_bridge(tmp_path) as (_, hw):
        port = free_port()
        viewer = Viewer()
        thread = watch(port, [viewer])
        run = subprocess.Popen(
            [ELEG, "run-hardware", "--config", "mono", "--hardware", str(hw), "--yes",
             "--step-locked", "--duration", "3", "--live", str(port), "--live-rate", "200",
             "--out", str(tmp_path / "runs"), "--json"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        owners = set()
        while run.poll() is None and not owners:
            owners = listening_pids(port)
            time.sleep(0.05)
        stdout, stderr = run.communicate(timeout=180)
        assert run.returncode == 0, stderr
        thread.join(timeout=30)
    assert owners and run.pid not in owners  # the writer process serves, never the loop's
    summary = json.loads(stdout)
    # step-locked runs faster than real time: a viewer that joins late misses the start
    assert positions_equal_the_samples(viewer, Path(summary["run_dir"])) >= 200


def listening_pids(port: int) -> set[int]:
    """The processes holding a socket that listens on `port` (from /proc)."""
    inodes = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[1].split(":")[1], 16) == port and fields[3] == "0A":  # LISTEN
            inodes.add(fields[9])
    pids = set()
    for fd in Path("/proc").glob("[0-9]*/fd/*"):
        try:
            target = fd.readlink().name
        except OSError:
            continue
        if target.startswith("socket:[") and target[8:-1] in inodes:
            pids.add(int(fd.parts[2]))
    return pids


BAD_LIVE = ["abc", "0", "70000", "host:", "127.0.0.1:", "::1:8765", "a b:8765", "1.2.3.4:-5"]


@pytest.mark.parametrize("value", BAD_LIVE)
def test_a_malformed_live_address_is_refused_before_anything_is_made(tmp_path, value):
    result = CliRunner().invoke(
        cli, ["simulate", "--duration", "0.1", "--live", value, "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2
    assert "--live" in result.output
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["--pace", "0"],
        ["--pace", "-1"],
        ["--pace", "nan"],
        ["--pace", "inf"],
        ["--live", "8765", "--live-rate", "0"],
        ["--live", "8765", "--live-rate", "nan"],
        ["--live", "8765", "--live-rate", "5000"],
        ["--live-rate", "10"],  # without --live: nothing to rate
    ],
)
def test_bad_pace_and_live_rate_are_refused(tmp_path, args):
    result = CliRunner().invoke(
        cli, ["simulate", "--duration", "0.1", *args, "--out", str(tmp_path / "r")]
    )
    assert result.exit_code == 2, result.output
    assert args[-2] in result.output
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", ["simulate", "run-hardware"])
def test_a_port_in_use_is_one_line_before_any_run_directory(tmp_path, command):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        args = [command, "--duration", "0.1", "--live", str(port), "--out", str(tmp_path / "r")]
        if command == "run-hardware":
            args += ["--hardware", "eleg-serial", "--yes"]
        result = subprocess.run([ELEG, *args], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2, result.stderr
    (error,) = [line for line in result.stderr.splitlines() if line.startswith("Error")]
    assert error == f"Error: --live 127.0.0.1:{port}: port in use"
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "r").exists()


def test_an_address_beyond_loopback_is_served_with_a_warning(tmp_path):
    port = free_port()
    result = subprocess.run(
        [ELEG, "simulate", "--duration", "0.05", "--live", f"0.0.0.0:{port}",
         "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "warning: --live 0.0.0.0 serves the run to every host" in result.stderr
    result = subprocess.run(
        [ELEG, "simulate", "--duration", "0.05", "--live", "192.0.2.1:8765", "--out",
         str(tmp_path / "r")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 2 and "192.0.2.1" in result.stderr  # not this machine's
    assert not (tmp_path / "r").exists()


def test_the_shipped_foxglove_layout_plots_only_fields_the_run_serves(watched):
    """configs/foxglove/eleg.json: every series of its plots is a field of a served topic's
    schema, its 3D panel draws the URDF of /robot_description over /tf, its Log panel reads
    /rosout."""
    viewers, *_ = watched
    layout = json.loads((Path(__file__).parents[1] / "configs/foxglove/eleg.json").read_text())
    fields = {
        c["topic"]: {line.split()[1] for line in c["schema"].splitlines() if line.strip()}
        for c in viewers[0].channels
        if c["schemaName"].startswith("eleg_msgs/")
    }
    panels = layout["configById"]
    plotted = [p["value"] for k, v in panels.items() if k.startswith("Plot!") for p in v["paths"]]
    assert len(plotted) >= 15
    for path in plotted:
        topic, field_name = path.split(".")
        assert field_name in fields[topic], path
    assert {"/eleg/energy", "/eleg/actuators", "/eleg/joints"} <= {p.split(".")[0] for p in plotted}
    (urdf,) = [v for k, v in panels.items() if k.startswith("3D!")]
    assert urdf["layers"]["urdf"]["topic"] == "/robot_description" and "/tf" in urdf["topics"]
    # what opening it in a viewer found: the frames' label settings where the 3D panel reads
    # them (the panel's own `transforms` holds per-frame settings), and a camera that looks
    # across the x–z plane the leg bends in, not along it
    assert urdf["scene"]["transforms"]["showLabel"] is False
    assert all(key.startswith("frame:") for key in urdf.get("transforms", {}))
    assert urdf["cameraState"]["thetaOffset"] % 180 == 0
    assert all(panel.get("foxglovePanelTitle") for panel in panels.values())
    (log,) = [v for k, v in panels.items() if k.startswith("RosOut!")]
    assert log["topicToRender"] == "/rosout"
    # every panel is placed in the layout tree
    placed = re.findall(r'"([A-Za-z0-9]+![a-z]+)"', json.dumps(layout["layout"]))
    assert sorted(placed) == sorted(panels)
