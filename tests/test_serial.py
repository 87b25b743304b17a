"""The serial bridge: its frames (COBS, CRC-16, layout version 1), and run-hardware against the
emulated bridge on a real pseudo-terminal, step-locked, in-process: commissioning refusals, a
run that follows `simulate`, corrupted and truncated frames, and the trips of HARDWARE.md."""

import binascii
import os
import re
import select
import signal
import subprocess
import threading
import time
import uuid
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from cobs import cobs
from conftest import (
    ELEG,
    assert_logged_pitch_is_the_simulated_foot,
    config_and_profile,
    real_time_emulator_on_a_fake_clock,
)
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from eleg_cli import names
from eleg_cli.cli.main import cli
from eleg_cli.config.hardware import Hardware
from eleg_cli.config.loader import dump_toml, load_hardware
from eleg_cli.errors import StoppedBeforeStart
from eleg_cli.hardware import cia402, serial_emulator, serial_frames
from eleg_cli.hardware.budget import BusBudgetError, check_budget
from eleg_cli.hardware.cia402 import State
from eleg_cli.hardware.cyclic import CommissioningError
from eleg_cli.hardware.emulated_drive import EMCY_SYNC_LOST, Faults
from eleg_cli.hardware.pty_link import AdapterError
from eleg_cli.hardware.serial_backend import EMCY_CODE, STATUS
from eleg_cli.hardware.serial_frames import CYCLE, STATE, FrameError, FrameReader, decode, encode
from eleg_cli.loop import StopRequest
from eleg_cli.pipelines.emulate import build_emulator
from eleg_cli.pipelines.run_hardware import (
    EXIT_COMMUNICATION,
    EXIT_DRIVE,
    EXIT_SAFETY,
    HardwareOptions,
    RunSettings,
    run_hardware,
)
from eleg_cli.store.mcap_log import read_events

STATE_FIELDS = serial_frames.BODIES[STATE]


def a_state(seq=7) -> tuple:
    """A STATE frame's fields with every kind of value in range."""
    values = []
    for k in range(3):
        values += [-(2**31) + k, 2**31 - 1 - k, -32768, 32767, 1234 * (k + 1)]
    for k in range(2):
        values += [10_000_000 * (k + 1), -250_000, -5, 4000]
    return (seq, 0b11111, *[int(State.OPERATION_ENABLED)] * 5, 0x1000, 3, *values, -1234)


# --- the frames -------------------------------------------------------------------------------
def test_a_frame_is_one_delimited_cobs_packet_with_version_type_and_crc():
    wire = encode(CYCLE, 65535, cia402.ENABLE_OPERATION, 0, -1000, 1000, -32768, 32767)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert decode(wire[:-1]) == serial_frames.Frame(
        CYCLE, (65535, 0x0F, 0, -1000, 1000, -32768, 32767)
    )
    assert len(encode(STATE, *a_state())) == serial_frames.wire_bytes(STATE) == 87
    assert decode(encode(STATE, *a_state())[:-1]).fields == a_state()


@given(
    seq=st.integers(0, 0xFFFF),
    controlword=st.integers(0, 0xFFFF),
    torques=st.lists(st.integers(-32768, 32767), min_size=5, max_size=5),
)
def test_any_cycle_frame_round_trips(seq, controlword, torques):
    wire = encode(CYCLE, seq, controlword, *torques)
    frames, errors = FrameReader().feed(wire)
    assert frames == [serial_frames.Frame(CYCLE, (seq, controlword, *torques))] and not errors


def test_every_changed_byte_of_a_frame_is_caught():
    """CRC-16/CCITT catches any single changed byte; COBS catches what would move a
    delimiter. Every position, three ways of changing it: never a frame, always an error."""
    wire = encode(STATE, *a_state())
    for i in range(len(wire) - 1):
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(wire)
            bad[i] ^= flip
            frames, errors = FrameReader().feed(bytes(bad))
            assert not frames and errors, (i, flip)


def test_every_truncated_frame_is_an_error_and_the_next_frame_still_reads():
    wire = encode(STATE, *a_state())
    for cut in range(1, len(wire) - 1):
        reader = FrameReader()
        frames, errors = reader.feed(wire[:cut] + b"\x00" + wire)
        assert [f.fields for f in frames] == [a_state()] and len(errors) == 1, cut


def test_a_frame_split_over_reads_waits_for_its_end():
    wire = encode(STATE, *a_state())
    reader = FrameReader()
    assert reader.feed(wire[:30]) == ([], [])
    frames, errors = reader.feed(wire[30:])
    assert [f.fields for f in frames] == [a_state()] and not errors


def test_another_layout_version_or_type_is_named():
    payload = bytes([2, STATE]) + STATE_FIELDS.pack(*a_state())
    crc = binascii.crc_hqx(payload, 0xFFFF).to_bytes(2, "little")
    with pytest.raises(FrameError, match="version 2; this eleg speaks version 1"):
        decode(cobs.encode(payload + crc))
    payload = bytes([1, 0x7E])
    crc = binascii.crc_hqx(payload, 0xFFFF).to_bytes(2, "little")
    with pytest.raises(FrameError, match="unknown frame type 0x7E"):
        decode(cobs.encode(payload + crc))


# --- the config -------------------------------------------------------------------------------
def test_a_config_is_can_or_serial_never_both_and_never_neither():
    hw, _ = load_hardware("eleg-serial")
    can, _ = load_hardware("eleg-virtual")
    data = hw.model_dump()
    with pytest.raises(ValidationError, match="exclude each other"):
        Hardware.model_validate(data | {"buses": [b.model_dump() for b in can.buses]})
    with pytest.raises(ValidationError, match=r"\[serial\] port, baudrate"):
        Hardware.model_validate(data | {"serial": None})


def test_the_link_budget_refuses_a_slow_line_and_says_what_to_change():
    hw, path = load_hardware("eleg-serial")
    assert check_budget(hw, str(path))[0].load == pytest.approx(87 * 10 * 1000 / 2e6)
    slow = hw.model_copy(update={"serial": hw.serial.model_copy(update={"baudrate": 115200})})
    with pytest.raises(BusBudgetError, match=r"loaded 755% .* at least 1087500"):
        check_budget(slow, str(path))


# --- the emulated bridge ----------------------------------------------------------------------
def serial_hardware(foot="flat", **timing):
    """The shipped serial config on a link of its own (tests do not share a pty), unpinned:
    host and emulator share this process, whose threads a pinned loop would pin."""
    hw, path = load_hardware("eleg-serial")
    port = f"/tmp/eleg-serial-test-{uuid.uuid4().hex[:8]}"
    timing = {"loop_cpu": None, "emulator_cpu": None} | timing
    update = {
        "serial": hw.serial.model_copy(update={"port": port}),
        "timing": hw.timing.model_copy(update=timing),
        "foot_pitch": hw.foot_pitch.model_copy(update={"source": foot}),
    }
    return hw.model_copy(update=update), path


@contextmanager
def emulated_bridge(name="mono", faults=None, foot="flat", **timing):
    config, profile = config_and_profile(name)
    hw, path = serial_hardware(foot, **timing)
    emulator = build_emulator(config, profile, hw, path, step_locked=True, faults=faults)
    done = threading.Event()
    thread = threading.Thread(target=emulator.run, args=(done.is_set,), daemon=True)
    thread.start()
    try:
        yield config, profile, hw, path
    finally:
        done.set()
        thread.join(timeout=5)
    assert not os.path.lexists(hw.serial.port)  # the emulator removes its link


def run(leg, tmp_path, duration_s, stop=None, on_start=None, dry_run=False, buses=None):
    """run-hardware step-locked on an emulated leg."""
    config, profile, hw, path = leg
    settings = RunSettings(tmp_path, ["test"], duration_s, stop=stop or StopRequest())
    settings = replace(settings, on_start=on_start)
    options = HardwareOptions(dry_run=dry_run, step_locked=True, buses=buses)
    return run_hardware(config, profile, hw, path, settings, options)


@pytest.mark.parametrize(
    "faults, words",
    [
        (Faults(identity={"bridge": 0x999}), "is vendor 0x00E1E600 product 0x00000999"),
        (Faults(reject_mapping={"bridge"}), "refused SETUP (cycle period 1000 µs, watchdog"),
        (Faults(stuck_in_fault={"knee_esb"}), "knee_esb behind the serial bridge is in FAULT"),
        (Faults(refuse_enable={"hip_pb"}), None),  # refuses only Operation Enabled: runs, trips
    ],
)
def test_commissioning_refuses_before_anything_is_enabled(tmp_path, faults, words):
    with emulated_bridge(faults=faults) as leg:
        if words is None:
            outcome = run(leg, tmp_path, 0.5)
            assert outcome.exit_code == EXIT_DRIVE
            assert "hip_pb is SWITCHED_ON, not OPERATION_ENABLED" in outcome.failure
            return
        with pytest.raises(CommissioningError) as e:
            run(leg, tmp_path, 1.0)
    assert words in str(e.value)
    assert not any(tmp_path.iterdir())  # no run directory


def test_a_port_nobody_serves_is_a_clear_error(tmp_path):
    hw, _ = serial_hardware()
    hw_file = tmp_path / "bridge.toml"
    hw_file.write_text(dump_toml(hw))
    res = CliRunner().invoke(
        cli,
        ["run-hardware", "--config", "mono", "--hardware", str(hw_file), "--dry-run"]
        + ["--out", str(tmp_path / "runs")],
    )
    assert res.exit_code == 2, res.output
    assert f"serial.port {hw.serial.port} cannot be opened" in res.output
    assert not (tmp_path / "runs").exists()


def test_dry_run_reports_the_link_and_enables_nothing(tmp_path):
    with emulated_bridge() as leg:
        outcome = run(leg, tmp_path, 1.0, dry_run=True)
    assert outcome.status == "commissioned" and outcome.run is None
    assert outcome.report["buses"] == [{"bus": "serial", "drives": 5, "load": 0.435}]
    assert not any(tmp_path.iterdir())


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    with emulated_bridge("mono") as leg:
        outcome = run(leg, out, 4.0)
    return leg, outcome


def test_a_run_over_the_serial_bridge_follows_the_simulation(serial_run):
    """The same plant behind the same counts as the CAN emulator, so the same tolerance and
    for the same reasons (test_hardware.py): quantisation, the flat-foot assumption, the
    measured current of the previous period; the commissioning's four CYCLE frames are four
    periods in which the unpowered leg sags. Joint angles within 3 mrad; energy within 6 %
    (measured +5.0 % over these 4 s, 0.824 J against 0.785 J: the sag weighs more in a short
    run; CAN's 8 s run is within 3 %)."""
    (config, profile, _, _), outcome = serial_run
    assert outcome.status == "completed", outcome.failure
    assert outcome.run.path.name.endswith("_mono_emulated")
    hw_df = pd.read_parquet(outcome.run.path / "samples.parquet")
    n = 4000
    assert len(hw_df) == n + 500  # the profile, then the 0.5 s controlled stop
    from conftest import simulate

    sim_df = simulate("mono", 4.0)[2]
    for j in names.JOINTS:
        err = np.abs(hw_df[names.q(j)].to_numpy()[:n] - sim_df[names.q(j)].to_numpy())
        assert err.max() < 3e-3, (j, err.max())
    from eleg_cli.analysis.energy import energy_row

    hw_energy = energy_row(hw_df.iloc[:n], (80.0, 120.0))["energy_consumed_J"]
    sim_energy = energy_row(sim_df, (80.0, 120.0))["energy_consumed_J"]
    assert hw_energy == pytest.approx(sim_energy, rel=0.06)
    assert outcome.summary["bus_errors"] == {}
    assert "hardware.toml" in os.listdir(outcome.run.path)


def test_the_serial_run_directory_reads_like_a_simulated_one(serial_run, tmp_path):
    _, outcome = serial_run
    res = CliRunner().invoke(cli, ["analyze", str(outcome.run.path), "--json"])
    assert res.exit_code == 0, res.output
    assert '"energy_consumed_J"' in res.output


@pytest.mark.parametrize(
    "faults", [Faults(corrupt_every=50), Faults(truncate_every=50), Faults(drop_every=50)]
)
def test_lost_frames_are_counted_and_the_run_goes_on(tmp_path, faults):
    """A frame that fails its CRC (or its framing, or never comes) costs one tick of stale
    feedback, which the drives' values bridge; only `stale_ticks_max` in a row trip."""
    with emulated_bridge(faults=faults, commissioning_timeout_s=0.1) as leg:
        outcome = run(leg, tmp_path, 1.0)
    assert outcome.status == "completed", outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    assert np.allclose(np.diff(df[names.TIME].to_numpy()), 1e-3)  # no tick lost
    lost = outcome.summary["bus_errors"].get("serial", 0)
    if faults.drop_every:
        assert lost == 0  # a frame that never came is no error of the line
    else:
        # every 50th STATE of ~1500 exchanges (commissioning, the run, the stop)
        assert 25 <= lost <= 35, outcome.summary["bus_errors"]


@pytest.mark.parametrize(
    "faults, code, words",
    [
        (Faults(bus_silent={"serial": 300}), EXIT_COMMUNICATION, "no fresh feedback from"),
        (Faults(silent={"knee_pb": 300}), EXIT_COMMUNICATION, "no fresh feedback from knee_pb"),
        (Faults(drive_fault={"hip_pb": 300}), EXIT_DRIVE, "EMCY 0x1000 from hip_pb"),
        (Faults(emcy={"knee_esb": 300}), EXIT_DRIVE, "EMCY 0x1000 from knee_esb"),
        (Faults(spike={"knee_pb": (300, 0.3)}), EXIT_SAFETY, "knee SEA deflection 0.3"),
    ],
)
def test_every_trip_is_a_controlled_stop_with_its_exit_code(tmp_path, faults, code, words):
    with emulated_bridge(faults=faults, commissioning_timeout_s=0.2) as leg:
        outcome = run(leg, tmp_path, 1.0)
    assert outcome.status == "failed" and outcome.exit_code == code, outcome.failure
    assert words in outcome.failure, outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    assert np.allclose(np.diff(df[names.TIME].to_numpy()), 1e-3)  # no sample lost
    trip_tick = len(df) - 500
    assert 290 <= trip_tick <= 305, trip_tick  # the emulator counts commissioning CYCLEs too
    events = read_events(outcome.run.path / "log.mcap")
    assert any(words in e["message"] for e in events)
    assert abs(df.iloc[-1][names.current("pb", "knee")]) < 0.2  # the stop ramped to zero


def test_the_bridge_ignores_garbage_and_faults_its_drives_when_cycles_stop(tmp_path):
    """A hostile host writes bytes that are no frame: the bridge counts them and answers the
    next good frame. In real time, CYCLE frames that stop for the watchdog put every enabled
    drive in FAULT, and the next STATE says why (EMCY 0x8240)."""
    config, profile = config_and_profile("mono")
    hw, path = serial_hardware()
    emulator = build_emulator(config, profile, hw, path, step_locked=False)
    host = os.open(hw.serial.port, os.O_RDWR | os.O_NOCTTY)
    reader = FrameReader()

    def exchange(kind, *fields):
        emulator.feed(encode(kind, *fields))
        frames, _ = reader.feed(os.read(host, 4096))
        return frames[-1].fields

    try:
        emulator.feed(b"\x07garbage\x00\x01\x02\x03\x00")
        assert emulator.frame_errors == 2
        assert exchange(serial_frames.HELLO)[:2] == (hw.serial.vendor_id, hw.serial.product_code)
        assert exchange(serial_frames.SETUP, 1000, 10_000) == (0,)
        for seq, word in enumerate([*cia402.path_to(State.OPERATION_ENABLED)], start=1):
            state = exchange(CYCLE, seq, word, 0, 0, 0, 0, 0)
        assert set(state[STATUS : STATUS + 5]) == {int(State.OPERATION_ENABLED)}
        time.sleep(0.02)  # twice the watchdog without a CYCLE
        emulator._watchdog()
        state = exchange(CYCLE, 9, cia402.ENABLE_OPERATION, 0, 0, 0, 0, 0)
        assert set(state[STATUS : STATUS + 5]) == {int(State.FAULT)}
        assert state[EMCY_CODE] == EMCY_SYNC_LOST
    finally:
        os.close(host)
        emulator.close()
    assert not os.path.lexists(hw.serial.port)


@pytest.mark.parametrize("when", ["set-up", "confirmation"])
def test_a_stop_before_the_first_tick_never_enables_the_drives(tmp_path, when):
    """A stop asked for while the run directory is being set up, or at the confirmation (asked
    before the directory is made), ends the run before its first tick: no drive ever reaches
    Operation Enabled (the first command would enable operation, only for the controlled stop
    to ramp it down again), no run directory is left, and the error says so with an
    interrupt's exit code."""
    config, profile = config_and_profile("mono")
    hw, path = serial_hardware()
    emulator = build_emulator(config, profile, hw, path, step_locked=True)
    states = []
    take = emulator._take

    def take_and_note(*cycle):
        take(*cycle)
        states.extend(State(s) for s in emulator.drives.state)

    emulator._take = take_and_note
    done = threading.Event()
    thread = threading.Thread(target=emulator.run, args=(done.is_set,), daemon=True)
    thread.start()
    stop = StopRequest()

    def asks_then_is_stopped() -> bool:
        stop.set("a test")
        return True

    settings = RunSettings(tmp_path, ["test"], 1.0, stop=stop)
    if when == "set-up":
        settings = replace(settings, on_start=lambda run, n: stop.set("a test"))
    confirm = asks_then_is_stopped if when == "confirmation" else (lambda: True)
    try:
        with pytest.raises(StoppedBeforeStart, match="a test before the drives were enabled"):
            run_hardware(
                config,
                profile,
                hw,
                path,
                settings,
                HardwareOptions(confirm=confirm, step_locked=True),
            )
    finally:
        done.set()
        thread.join(timeout=5)
    assert State.SWITCHED_ON in states and State.OPERATION_ENABLED not in states
    assert not any(tmp_path.iterdir())
    assert stop.exit_code == 130


def read_some(master: int) -> bytes:
    """What the command wrote to its terminal within 0.2 s (nothing once it has ended)."""
    try:
        return os.read(master, 4096) if select.select([master], [], [], 0.2)[0] else b""
    except OSError:  # the terminal's other end closed: the command has ended
        return b""


def at_the_question(hw, tmp_path: Path):
    """`eleg run-hardware` of `hw` (made to ask before enabling) with a pty as its terminal,
    once it asks: (the process, the pty's master, what it wrote so far)."""
    asks = tmp_path / "asks.toml"
    asks.write_text(dump_toml(hw.model_copy(update={"confirm_before_enable": True})))
    master, terminal = os.openpty()
    host = subprocess.Popen(
        [ELEG, "run-hardware", "--config", "mono", "--hardware", str(asks), "--step-locked"]
        + ["--duration", "1", "--out", str(tmp_path / "runs")],
        stdin=terminal,
        stdout=terminal,
        stderr=terminal,
    )
    os.close(terminal)
    said, deadline = b"", time.monotonic() + 120  # a cold kernel cache compiles first
    while b"Enable the drives" not in said and host.poll() is None:
        assert time.monotonic() < deadline, said
        said += read_some(master)
    return host, master, said


def test_ctrl_c_at_the_question_before_enabling_ends_the_command_and_leaves_nothing(tmp_path):
    """A real SIGINT to `eleg run-hardware` while it asks, on its terminal, whether to enable
    the drives: the question comes before the run directory is made, and is read in short
    waits (another thread may take the signal), so the command ends at once (exit 130, one
    line), with nothing enabled and no directory."""
    with emulated_bridge() as (config, profile, hw, path):
        host, master, said = at_the_question(hw, tmp_path)
        host.send_signal(signal.SIGINT)
        code = host.wait(timeout=30)
        said += read_some(master)
        os.close(master)
    assert code == 130, said
    assert b"interrupted by SIGINT before the run started: nothing was written" in said
    assert b"Traceback" not in said
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_the_question_before_enabling_asks_again_until_answered_and_no_enables_nothing(tmp_path):
    with emulated_bridge() as (config, profile, hw, path):
        host, master, said = at_the_question(hw, tmp_path)
        os.write(master, b"maybe\n")
        while said.count(b"Enable the drives") < 2 and host.poll() is None:
            said += read_some(master)
        os.write(master, b"n\n")
        code = host.wait(timeout=30)
        said += read_some(master)
        os.close(master)
    assert code == 2, said
    assert b"answer y or n" in said and b"not confirmed: the drives were not enabled" in said
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_cycles_read_together_get_one_answer_and_the_leg_moves_in_wall_time(monkeypatch):
    """In real time, CYCLE frames that one read delivers together (the bridge's process was
    held up, as this machine stalls one CPU for 3 to 5 ms now and then) are all taken by the
    drives, and only the last is answered: the host waits only for the STATE that echoes its
    last CYCLE, and answering the older ones first would delay that one. The plant moves by the
    periods the wall clock has advanced, not by one per frame."""
    hw, path = serial_hardware()
    emulator, clock = real_time_emulator_on_a_fake_clock(monkeypatch, serial_emulator, hw, path)
    moves = [0]
    period = emulator.plant.period

    def counted_period(due, out, sensed):
        moves[0] += due
        period(due, out, sensed)

    emulator.plant.period = counted_period
    host = os.open(hw.serial.port, os.O_RDWR | os.O_NOCTTY)
    reader = FrameReader()

    def answers(*frames) -> list:
        emulator.feed(b"".join(encode(*f) for f in frames))
        got, _ = reader.feed(os.read(host, 4096))
        return [f.fields for f in got]

    try:
        answers((serial_frames.SETUP, 1000, 10_000))
        for seq, word in enumerate(cia402.path_to(State.OPERATION_ENABLED), start=1):
            clock[0] += 1e-3
            answers((CYCLE, seq, word, 0, 0, 0, 0, 0))
        moves[0], ticks = 0, emulator.ticks
        clock[0] += 4.7e-3  # four CYCLEs came in while the bridge was held up
        word = cia402.ENABLE_OPERATION
        states = answers(*[(CYCLE, seq + i, word, 10 * i, 0, 0, 0, 0) for i in range(1, 5)])
        assert [s[0] for s in states] == [seq + 4]  # one STATE, the last CYCLE's
        assert moves[0] == 5 and emulator.ticks == ticks + 4
        assert emulator.drives.torque_permille[0] == 40
        clock[0] += 1.2e-3
        assert [s[0] for s in answers((CYCLE, seq + 5, word, 0, 0, 0, 0, 0))] == [seq + 5]
        assert moves[0] == 6  # the next CYCLE, on time again: one period
    finally:
        os.close(host)
        emulator.close()


@pytest.mark.parametrize(
    "spec, words",
    [
        ("bus-off:serial@5", "bus-off is a CAN fault"),
        ("bus-silent:a@5", "'a' is not a bus of"),
        ("identity:nosuch=0x5", "'nosuch' is not a node"),
        ("drive-fault:imu@5", "drive-fault: 'imu' is not a drive of"),  # it would do nothing
        ("stuck-fault:imu", "stuck-fault: 'imu' is not a drive of"),
        ("refuse-enable:imu", "refuse-enable: 'imu' is not a drive of"),
        ("identity:ankle_pb=0x5", "identity: 'ankle_pb' is not a target"),
        ("reject-mapping:knee_pb", "reject-mapping: 'knee_pb' is not a target"),
    ],
)
def test_a_fault_the_bridge_cannot_have_is_refused(tmp_path, spec, words):
    hw, _ = serial_hardware()
    hw_file = tmp_path / "bridge.toml"
    hw_file.write_text(dump_toml(hw))
    res = CliRunner().invoke(
        cli, ["emulate", "--config", "mono", "--hardware", str(hw_file), "--fault", spec]
    )
    assert res.exit_code == 2 and words in res.output, res.output
    assert not os.path.lexists(hw.serial.port)


def test_the_readme_documents_the_frame_layout_the_code_speaks():
    """The hardware page's table of layout version 1 is the contract with a bridge's firmware: each
    type's code and body there are the ones encoded here."""
    readme = (Path(__file__).resolve().parents[1] / "docs" / "hardware.md").read_text()
    assert f"The frame layout, version {serial_frames.VERSION}." in readme
    documented = {}
    for row in re.findall(r"^\| 0x([0-9A-F]{2}) (\w+) \|[^|]*\| ([^|]*) \|", readme, re.M):
        code, name, body = row
        parts = re.findall(r"(?:(\d+) × )?`([^`]+)`", body)
        fmt = "".join(int(n or 1) * f.lstrip("<") for n, f in parts)
        documented[int(code, 16)] = (name, fmt)
    assert set(documented) == set(serial_frames.BODIES)
    for kind, body in serial_frames.BODIES.items():
        name, fmt = documented[kind]
        assert getattr(serial_frames, name) == kind
        assert "<" + fmt == body.format, (name, fmt, body.format)


def test_a_second_emulator_on_a_live_link_is_refused_and_a_stale_one_replaced(tmp_path):
    config, profile = config_and_profile("mono")
    hw, path = serial_hardware()
    first = build_emulator(config, profile, hw, path)
    try:
        with pytest.raises(AdapterError, match="link of an emulator still serving"):
            build_emulator(config, profile, hw, path)
        assert os.path.exists(hw.serial.port)  # the first one's link is untouched
    finally:
        first.close()
    os.symlink(tmp_path / "gone", hw.serial.port)  # what a killed emulator leaves behind
    second = build_emulator(config, profile, hw, path)
    assert os.path.exists(hw.serial.port)
    second.close()


def test_a_step_locked_run_says_it_was_not_paced(tmp_path):
    """Step-locked, the loop waits for the emulator, not the clock: its 'missed deadlines'
    would mean nothing, so the summary line says what the run was."""
    with emulated_bridge() as (_, _, hw, _):
        hw_file = tmp_path / "bridge.toml"
        hw_file.write_text(dump_toml(hw))
        res = CliRunner().invoke(
            cli,
            ["run-hardware", "--config", "mono", "--hardware", str(hw_file), "--yes"]
            + ["--step-locked", "--duration", "0.2", "--out", str(tmp_path / "runs")],
        )
    assert res.exit_code == 0, res.output
    assert "timing    step-locked, not paced: 700 ticks" in res.output
    assert "missed deadlines" not in res.output


def test_the_bridges_imu_gives_the_controller_the_foot_pitch(tmp_path):
    """foot_pitch.source = "imu" over the bridge: channel 5 of every STATE, as the plant's foot
    has it (the CAN test's tolerance, test_hardware.py); a silent IMU trips (exit 4)."""
    with emulated_bridge(foot="imu") as leg:
        outcome = run(leg, tmp_path / "a", 3.0)
    assert outcome.status == "completed", outcome.failure
    assert {"role": "imu", "bus": "serial", "node_id": 6} in outcome.report["nodes"]
    assert_logged_pitch_is_the_simulated_foot(outcome.run.path, 3.0)
    faults = Faults(silent={"imu": 300})
    with emulated_bridge(faults=faults, foot="imu", commissioning_timeout_s=0.2) as leg:
        outcome = run(leg, tmp_path / "b", 1.0)
    assert outcome.exit_code == EXIT_COMMUNICATION and "no fresh feedback from imu" in (
        outcome.failure
    )


# --- the compiled tick's frames ---------------------------------------------------------------
@settings(deadline=None)  # the first example loads (or compiles) the kernels
@given(st.binary(max_size=600))
def test_the_compiled_cobs_and_crc_are_the_libraries(data):
    """The tick's framing without Python: the bytes of `cobs` and `binascii.crc_hqx`."""
    from eleg_cli.hardware.serial_frames import cobs_decode, cobs_encode, crc16

    src = np.frombuffer(data, np.uint8) if data else np.zeros(1, np.uint8)
    wire = np.zeros(len(data) + len(data) // 254 + 3, np.uint8)
    n = cobs_encode(src, len(data), wire)
    assert bytes(wire[:n]) == cobs.encode(data) + b"\x00"
    back = np.zeros(max(len(data), 1), np.uint8)
    assert bytes(back[: cobs_decode(wire, 0, n - 1, back)]) == data
    assert crc16(src, 0, len(data)) == binascii.crc_hqx(data, 0xFFFF)


@given(
    st.integers(0, 0xFFFF),
    st.integers(0, 0xFFFF),
    st.lists(st.integers(-32768, 32767), min_size=5, max_size=5),
)
def test_the_compiled_cycle_is_the_documented_frame(seq, controlword, torques):
    from eleg_cli.hardware.serial_frames import write_cycle

    raw, tx = np.zeros(64, np.uint8), np.zeros(64, np.uint8)
    n = write_cycle(seq, controlword, np.array(torques, np.int64), raw, tx)
    assert bytes(tx[:n]) == encode(CYCLE, seq, controlword, *torques)


@given(
    seq=st.integers(0, 0xFFFF),
    fresh=st.integers(0, 0b111111),
    status=st.lists(st.integers(0, 0xFF), min_size=5, max_size=5),
    emcy=st.tuples(st.integers(0, 0xFFFF), st.integers(0, 0xFF)),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_compiled_state_is_the_documented_frame(seq, fresh, status, emcy, seed):
    """The emulated bridge's STATE, encoded compiled, is `encode`'s, with zeros for every
    channel that is not fresh."""
    from eleg_cli.hardware.channels import N_CHANNELS, VALUES, WIDTHS
    from eleg_cli.hardware.serial_frames import write_state

    rng = np.random.default_rng(seed)
    counts = np.zeros((N_CHANNELS, VALUES), np.int64)
    for c, width in enumerate(WIDTHS):  # each field within its type (i: 32 bits, h: 16)
        bits = [
            32 if code == "i" else 16 for code in ("iihhh" if c < 3 else "iihh" if c < 5 else "i")
        ]
        counts[c, :width] = [rng.integers(-(2 ** (b - 1)), 2 ** (b - 1)) for b in bits]
    raw, tx = np.zeros(256, np.uint8), np.zeros(256, np.uint8)
    n = write_state(seq, fresh, np.array(status, np.int64), *emcy, counts, raw, tx)
    values = []
    for c, width in enumerate(WIDTHS):
        values += list(counts[c, :width]) if fresh >> c & 1 else [0] * width
    assert bytes(tx[:n]) == encode(STATE, seq, fresh, *status, *emcy, *map(int, values))


def test_the_compiled_state_reader_takes_only_the_answer_it_waits_for():
    """Garbage is counted, a STATE of another sequence number is dropped, an unfinished frame
    waits for its end, and the counts land in the host's rows as the Python decoder reads them."""
    from eleg_cli.hardware.host_tick import EMCY_CHANNEL, EMCY_CODE, new_host_state
    from eleg_cli.hardware.serial_frames import WIDTHS, take_state

    fields = a_state(7)
    frame = encode(STATE, *fields)
    data = b"\x07garbage\x00" + encode(STATE, *a_state(6)) + frame + frame[:10]
    rx, raw = np.zeros(4096, np.uint8), np.zeros(256, np.uint8)
    rx[: len(data)] = np.frombuffer(data, np.uint8)
    h = new_host_state([3, 4], True, (1.0,) * 8, (3.0,) * 8)
    kept, taken, errors = take_state(rx, len(data), raw, 7, h)
    assert (kept, taken, errors) == (10, 1, 1) and bytes(rx[:10]) == frame[:10]
    assert list(h.fresh) == [1, 1, 1, 1, 1, 0] and list(h.status[:5]) == list(fields[2:7])
    assert (h.flags[EMCY_CODE], h.flags[EMCY_CHANNEL]) == fields[7:9]
    rows = [v for c in range(6) for v in h.counts[c, : WIDTHS[c]]]
    assert rows == list(fields[9:])


def test_the_emulated_channels_report_the_documented_counts(rng):
    """The emulators' compiled counts against the scaling as the README and the EDS give it:
    SI × counts per unit, rounded half to even, saturated to the field (int32 or int16); a
    spike adds to the position of its channel only."""
    from eleg_cli.control.records import Applied, Measurements
    from eleg_cli.hardware import protocol
    from eleg_cli.hardware.emulated_drive import SensorCounts

    hw, _ = serial_hardware()
    s = hw.scaling
    counts = SensorCounts(s, ("ankle", "knee"))
    i32, i16 = protocol.int32, protocol.int16
    for _ in range(200):
        m = Measurements(*(rng.normal(0, 10, k) for k in (3, 3, 3, 3, 2, 2, 2)), rng.normal(0, 1))
        m = m._replace(slider_m=rng.normal(0, 0.05, 2), tendon_force_N=rng.normal(0, 5e3, 2))
        a = Applied(*(rng.normal(0, 40, k) for k in (3, 3, 2, 2)))
        rows = counts(m, a)
        for j in range(3):
            assert rows[j] == (
                i32(m.q_rad[j] * s.joint_counts_per_rad),
                i32(m.motor_rad[j] * s.motor_counts_per_rad),
                i16(m.qd_radps[j] * s.velocity_counts_per_radps),
                i16(m.motor_radps[j] * s.velocity_counts_per_radps),
                i16(a.i_pb_A[j] * s.current_counts_per_A),
            )
        for e in range(2):
            assert rows[3 + e] == (
                i32(m.slider_m[e] * s.slider_counts_per_m),
                i32(m.tendon_force_N[e] * s.force_counts_per_N),
                i16(m.slider_mps[e] * s.slider_velocity_counts_per_mps),
                i16(a.i_esb_A[e] * s.current_counts_per_A),
            )
        assert rows[5] == (i32(m.foot_pitch_rad * s.imu_counts_per_rad),)
        spiked = counts.spiked("knee_pb", 0.3)
        assert spiked == (i32((m.q_rad[1] + 0.3) * s.joint_counts_per_rad), *rows[1][1:])
    assert SensorCounts(s, ("knee",))(m, a._replace(i_esb_A=a.i_esb_A[:1]))[3] is None


def test_the_bridges_compiled_plant_cycle_is_the_can_emulators_steps(rng):
    """`Plant.period` (the serial bridge's one call) and the CAN emulator's steps one by one
    (advance × due, observe, the currents of the last period, actuate) give the same sensed
    values and the same plant, bit for bit, over cycles that skip periods and sample or not
    (with the default integrator: RK4's twin is the same function with RK4's step)."""
    from eleg_cli.control.records import ControlOutput, sensed_size, write_sensed
    from eleg_cli.pipelines.emulate import references_for
    from eleg_cli.sim.backend import SimBackend

    config, profile = config_and_profile("bi")
    q0 = references_for(config, profile, None).chunk(0, 1).q_ref_rad[0]
    bridge, steps = SimBackend(config, q0), SimBackend(config, q0)
    bridge.warm_up(whole_cycles=True)
    steps.warm_up()
    n = len(bridge.esb_slots)
    sensed, expected, none = np.zeros(sensed_size(n)), np.zeros(sensed_size(n)), np.zeros(0)
    for k in range(300):
        out = ControlOutput(rng.normal(0, 3, 3), rng.normal(0, 1, n), np.zeros(3), np.zeros(3))
        due, sample = (0 if k == 0 else int(rng.choice([0, 1, 1, 1, 3]))), k % 4 != 1
        bridge.period(due, out, sensed if sample else none)
        for _ in range(due):
            steps.advance()
        if sample:
            write_sensed(steps.observe(), steps._buffers.applied, expected)
            assert sensed.tolist() == expected.tolist()
        steps.actuate(out)
    assert bridge.pos.tolist() == steps.pos.tolist() and bridge.vel.tolist() == steps.vel.tolist()


def test_every_hardware_tick_records_the_hosts_own_work(serial_run):
    """`host_work_s`: from feedback in hand to commands written, per tick and in the summary."""
    _, outcome = serial_run
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    work = df["host_work_s"].to_numpy()
    assert np.all(work > 0) and np.all(work < df["tick_period_s"].to_numpy().max() + 1.0)
    timing = outcome.summary["timing"]["host_work_s"]
    assert 0 < timing["p50"] <= timing["p99"] <= timing["max"]


def test_a_bridge_that_closes_the_line_mid_run_is_a_controlled_stop(tmp_path):
    """A bridge unplugged (or its emulator killed) leaves the port readable with nothing to
    read: the host trips on it (exit 4) instead of waiting, stops under control through ticks
    that no longer wait for feedback, and keeps every sample."""
    config, profile = config_and_profile("mono")
    hw, path = serial_hardware(commissioning_timeout_s=0.2)
    emulator = build_emulator(config, profile, hw, path, step_locked=True)
    reply = emulator._reply

    def hang_up_at_300(sequence, k):
        if k == 300:
            os.close(emulator.master)  # the line is gone; nothing more is answered
            emulator.master, emulator.running = -1, False
            return None
        return reply(sequence, k) if emulator.master >= 0 else None

    emulator._reply = hang_up_at_300
    done = threading.Event()
    thread = threading.Thread(target=emulator.run, args=(done.is_set,), daemon=True)
    thread.start()
    try:
        outcome = run((config, profile, hw, path), tmp_path, 2.0)
    finally:
        done.set()
        thread.join(timeout=5)
    assert outcome.status == "failed" and outcome.exit_code == EXIT_COMMUNICATION
    assert "the serial bridge closed the line" in outcome.failure, outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    assert np.allclose(np.diff(df[names.TIME].to_numpy()), 1e-3)  # every tick kept
    assert 290 <= len(df) - 500 <= 305  # the trip, then the whole 0.5 s stop
