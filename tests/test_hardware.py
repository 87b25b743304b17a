"""run-hardware against the emulated leg on python-can's virtual bus (in-process, step-locked):
bus budget, commissioning refusals, a run that matches `simulate`, safety trips with their
controlled stop and exit codes. The same suite runs on a real interface when
ELEG_TEST_HARDWARE names a hardware config (python-can's back-to-back pattern)."""

import json
import os
import re
import shutil
import threading
import uuid
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pandas as pd
import pytest
from can.interfaces.virtual import VirtualBus
from click.testing import CliRunner
from conftest import (
    assert_logged_pitch_is_the_simulated_foot,
    config_and_profile,
    real_time_emulator_on_a_fake_clock,
)
from pydantic import ValidationError

from eleg_cli import names
from eleg_cli.cli.main import cli
from eleg_cli.config.hardware import Hardware
from eleg_cli.config.loader import dump_toml, load_hardware
from eleg_cli.errors import ConfigError
from eleg_cli.hardware.budget import BusBudgetError, bits_per_tick, check_budget
from eleg_cli.hardware.cyclic import CommissioningError
from eleg_cli.hardware.emulated_drive import Faults
from eleg_cli.hardware.host_tick import ENABLE_TICKS_MAX
from eleg_cli.loop import StopRequest
from eleg_cli.pipelines.analyze import profile_samples
from eleg_cli.pipelines.emulate import build_emulator
from eleg_cli.pipelines.run_hardware import (
    EXIT_COMMUNICATION,
    EXIT_DRIVE,
    EXIT_SAFETY,
    HardwareOptions,
    RunSettings,
    run_hardware,
)
from eleg_cli.store.mcap_log import read_events, read_messages
from eleg_cli.store.runs import open_run

REAL = os.environ.get("ELEG_TEST_HARDWARE")  # e.g. configs/hardware/eleg-can.toml


def virtual_hardware():
    """The shipped virtual-bus config on channels of its own (tests do not hear each other)."""
    hw, path = load_hardware("eleg-virtual")
    tag = uuid.uuid4().hex[:8]
    buses = [b.model_copy(update={"channel": f"{b.channel}-{tag}"}) for b in hw.buses]
    return hw.model_copy(update={"buses": buses}), path


@contextmanager
def emulated_leg(name="mono", faults=None, hw=None, start_offset_rad=(0.0, 0.0, 0.0), overrides=()):
    """(config, profile, hardware, file) with an emulator serving in a thread, or the real
    interface that ELEG_TEST_HARDWARE names (then no emulator runs)."""
    config, profile = config_and_profile(name, overrides)
    if REAL:
        yield (config, profile, *load_hardware(REAL))
        return
    hw, path = (hw, load_hardware("eleg-virtual")[1]) if hw else virtual_hardware()
    emulator = build_emulator(
        config,
        profile,
        hw,
        path,
        step_locked=True,
        faults=faults,
        start_offset_rad=start_offset_rad,
    )
    done = threading.Event()
    thread = threading.Thread(target=emulator.run, args=(done.is_set,), daemon=True)
    thread.start()
    try:
        yield config, profile, hw, path
    finally:
        done.set()
        thread.join(timeout=5)


def run(leg, tmp_path, duration_s, stop=None, on_start=None, dry_run=False, buses=None):
    """run-hardware step-locked on an emulated leg."""
    config, profile, hw, path = leg
    settings = RunSettings(tmp_path, ["test"], duration_s, stop=stop or StopRequest())
    settings = replace(settings, on_start=on_start)
    options = HardwareOptions(dry_run=dry_run, step_locked=True, buses=buses)
    return run_hardware(config, profile, hw, path, settings, options)


def test_the_shipped_configs_fit_their_buses_and_six_drives_on_one_bus_do_not():
    for name in ("eleg-can", "eleg-udp", "eleg-slcan", "eleg-virtual"):
        hw, path = load_hardware(name)
        assert max(b.load for b in check_budget(hw, str(path))) <= 0.8
    hw, path = load_hardware("eleg-can")
    one_bus = hw.model_copy(update={"nodes": [n.model_copy(update={"bus": "a"}) for n in hw.nodes]})
    with pytest.raises(BusBudgetError, match=r"bus load above 80% at 1000 Hz: a 189% .*split"):
        check_budget(one_bus, str(path))
    slower = one_bus.model_copy(
        update={"timing": one_bus.timing.model_copy(update={"rate_Hz": 400.0})}
    )
    assert check_budget(slower, str(path))[0].load < 0.8


@pytest.mark.skipif(bool(REAL), reason="the emulator's faults need the emulator")
@pytest.mark.parametrize(
    "faults, words",
    [
        (Faults(identity={"knee_pb": 0x999}), "knee_pb (node 2 on bus b) is vendor"),
        (Faults(reject_mapping={"hip_pb"}), "hip_pb (node 3 on bus c) refused 0x1600:1"),
        (Faults(stuck_in_fault={"ankle_esb"}), "ankle_esb (node 4 on bus a) is in FAULT"),
    ],
)
def test_commissioning_refuses_before_anything_is_enabled(tmp_path, faults, words):
    with emulated_leg(faults=faults) as leg:
        with pytest.raises(CommissioningError, match=re.escape(words)):
            run(leg, tmp_path, 1.0)
    assert not any(tmp_path.iterdir())  # no run directory


@pytest.mark.skipif(bool(REAL), reason="needs the emulator")
def test_a_missing_node_is_named(tmp_path):
    hw, path = virtual_hardware()
    moved = [n.model_copy(update={"node_id": 9}) if n.role == "knee_esb" else n for n in hw.nodes]
    with emulated_leg(hw=hw) as (config, profile, _, _):
        host = hw.model_copy(update={"nodes": moved})
        with pytest.raises(
            CommissioningError, match=r"knee_esb \(node 9 on bus b\) does not answer"
        ):
            run((config, profile, host, path), tmp_path, 1.0)


@pytest.fixture(scope="module")
def emulated_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("hw")
    with emulated_leg("mono") as leg:
        outcome = run(leg, out, 8.0)
    return leg, outcome


@pytest.mark.skipif(bool(REAL), reason="compares the emulated plant with the simulation")
def test_an_emulated_run_follows_the_simulation(emulated_run):
    """Step-locked, the emulated leg is the simulation's plant behind the CAN protocol. What
    differs is only what the protocol adds: encoder, velocity and current quantisation, the
    flat-foot assumption (the plant's foot tilts by ~1 mrad), and the measured current of the
    previous period in the power columns. Over 8 s (stand, then into a half squat): joint
    angles within 3 mrad, consumed energy within 3 %."""
    (config, profile, _, _), outcome = emulated_run
    assert outcome.status == "completed", outcome.failure
    hw_df = pd.read_parquet(outcome.run.path / "samples.parquet")
    n = 8000
    assert len(hw_df) == n + 500  # the profile, then the 0.5 s controlled stop
    from conftest import simulate

    sim_df = simulate("mono", 8.0)[2]  # once: its energy is its summary's (the same rows)
    for j in names.JOINTS:
        err = np.abs(hw_df[names.q(j)].to_numpy()[:n] - sim_df[names.q(j)].to_numpy())
        assert err.max() < 3e-3, (j, err.max())
    from eleg_cli.analysis.energy import energy_row

    hw_energy = energy_row(hw_df.iloc[:n], (80.0, 120.0))["energy_consumed_J"]
    sim_energy = energy_row(sim_df, (80.0, 120.0))["energy_consumed_J"]
    assert hw_energy == pytest.approx(sim_energy, rel=0.03)
    assert set(names.TIMING) <= set(hw_df.columns) and names.BASE[0] not in hw_df.columns


@pytest.mark.skipif(bool(REAL), reason="runs an unstable current loop")
@pytest.mark.parametrize(("damping_s", "stable"), [(0.01, True), (0.02, False)])
def test_the_sea_loop_is_stable_with_the_drives_period_of_delay_at_the_shipped_damping_only(
    tmp_path, damping_s, stable
):
    """The emulated drives take each command at the SYNC after it, as CiA 402 drives do: it
    acts one period after the measurements it answers. MODEL.md's SEA damping d_m = 0.02 s
    gives a rate gain of 20 000 × 0.02 / 0.33 kg m² × 1 ms = 1.21 per tick, and a loop with a
    tick of delay needs < 1: the PB currents swing by ~20 A from tick to tick (the leg still
    tracks). The shipped 0.01 s (0.61) keeps them within 0.1 A (and follows the simulation,
    the test above)."""
    with emulated_leg("mono", overrides=[f"control.sea.damping_s={damping_s}"]) as leg:
        outcome = run(leg, tmp_path, 1.0)
    assert outcome.status == "completed", outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet").iloc[:1000]
    swing = max(np.std(np.diff(df[names.current("pb", j)].to_numpy())) for j in names.JOINTS)
    assert (swing < 0.1) if stable else (swing > 5.0), swing


def test_an_emulated_run_directory_reads_like_a_simulated_one(emulated_run, tmp_path):
    _, outcome = emulated_run
    run_dir = outcome.run.path
    assert run_dir.name.endswith("_mono_emulated")
    assert (run_dir / "hardware.toml").is_file()
    assert outcome.summary["timing"]["ticks"] == 8500
    topics = {c.topic for _, c, _ in read_messages(run_dir / "log.mcap")}
    assert {"/eleg/joints", "/eleg/actuators", "/eleg/timing", "/rosout", "/tf"} <= topics
    sim = CliRunner().invoke(
        cli, ["simulate", "--config", "mono", "--duration", "8", "--out", str(tmp_path), "--json"]
    )
    sim_dir = json.loads(sim.output)["run_dir"]
    res = CliRunner().invoke(cli, ["analyze", sim_dir, str(run_dir), "--json"])
    assert res.exit_code == 0, res.output
    energies = [r["energy"]["energy_consumed_J"] for r in json.loads(res.output)["runs"].values()]
    assert energies[1] == pytest.approx(energies[0], rel=0.03)  # the stop ramp is not counted
    # summary.json's headline is the profile's, as analyze's is; the stop has fields of its own
    summary = outcome.summary
    assert (summary["duration_s"], summary["ticks"], summary["controlled_stop_s"]) == (8, 8000, 0.5)
    assert energies[1] == pytest.approx(summary["energy_consumed_J"], rel=1e-6)
    assert 0 < summary["controlled_stop_energy_consumed_J"] and summary["start_ramp_s"] == 0
    out = tmp_path / "report"
    res = CliRunner().invoke(cli, ["report", sim_dir, str(run_dir), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert list((out / "figures").glob("difference_*.png"))
    fig17 = list((out / "figures").glob("sim_vs_experiment_*.png"))
    assert len(fig17) == 1 and fig17[0].stat().st_size > 50_000  # drawn, not an empty canvas
    html = (out / "report.html").read_text()
    assert "Simulation vs experiment: mono" in html and "(Fig. 17)" in html


@pytest.mark.skipif(bool(REAL), reason="faults are injected by the emulator")
@pytest.mark.parametrize(
    "faults, code, words",
    [
        (Faults(emcy={"knee_esb": 300}), EXIT_DRIVE, "EMCY 0x1000 from knee_esb"),
        (Faults(drive_fault={"hip_pb": 300}), EXIT_DRIVE, "EMCY 0x1000 from hip_pb"),
        (Faults(silent={"ankle_pb": 300}), EXIT_COMMUNICATION, "no fresh feedback from ankle_pb"),
        (Faults(no_heartbeat={"knee_pb": 300}), EXIT_COMMUNICATION, "heartbeat of knee_pb lost"),
        (Faults(bus_off={"b": 300}), EXIT_COMMUNICATION, "bus-off on bus b"),
        (Faults(spike={"knee_pb": (300, 0.3)}), EXIT_SAFETY, "knee SEA deflection 0.3"),
        (Faults(spike={"knee_esb": (300, 0.1)}), EXIT_SAFETY, "knee ESB pretension"),
    ],
)
def test_every_trip_is_a_controlled_stop_with_its_exit_code(tmp_path, faults, code, words):
    # a heartbeat is judged on the wall clock (CiA 301): the run must last 0.3 s of it after
    # tick 300, whatever the machine's speed (a run that trips ends there)
    with emulated_leg("mono", faults) as leg:
        outcome = run(leg, tmp_path, 60.0 if "heartbeat" in words else 2.0)
    assert outcome.status == "failed" and outcome.exit_code == code
    assert words in outcome.failure, outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    t = df[names.TIME].to_numpy()
    assert np.allclose(np.diff(t), 1e-3)  # no sample lost up to the trip and through the stop
    trip_tick = len(df) - 500
    # ticks counted by the emulator trip there; a heartbeat is watched on the wall clock
    assert 300 <= trip_tick <= (60_000 if "heartbeat" in words else 305)
    events = read_events(outcome.run.path / "log.mcap")
    assert any(words in e["message"] for e in events)
    assert any(e["kind"] == "fault" and e["level"] == 40 for e in events)  # ERROR
    # the stop ramps the commands to zero
    last = df.iloc[-1]
    assert abs(last[names.current("pb", "knee")]) < 0.2


@pytest.mark.skipif(bool(REAL), reason="needs the emulator")
def test_a_stop_request_is_a_controlled_stop_and_the_run_is_aborted(tmp_path):
    stop = StopRequest()

    def on_start(run, n):
        threading.Timer(0.5, stop.set, args=("SIGINT",)).start()

    with emulated_leg("mono") as leg:
        outcome = run(leg, tmp_path, 20.0, stop=stop, on_start=on_start)
    assert outcome.status == "aborted" and "SIGINT" in outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    # every tick checks the stop request: it comes within a tick, then the 0.5 s stop ramp
    assert 500 < len(df) < 20_000
    assert np.allclose(np.diff(df[names.TIME].to_numpy()), 1e-3)


@pytest.mark.skipif(bool(REAL), reason="needs the emulator")
def test_an_error_warning_is_counted_not_tripped(tmp_path):
    """HARDWARE.md trips on bus-off and error-passive; an error counter above the warning level
    is something the bus recovers from, so the run goes on."""
    with emulated_leg("mono", faults=Faults(error_warning={"a": 200})) as leg:
        outcome = run(leg, tmp_path, 0.5)
    assert outcome.status == "completed", outcome.failure
    meta = json.loads((outcome.run.path / "metadata.json").read_text())
    assert meta["bus_errors"] == {"a": 1}
    assert json.loads((outcome.run.path / "summary.json").read_text())["bus_errors"] == {"a": 1}


@pytest.mark.skipif(bool(REAL), reason="needs the emulator")
def test_dry_run_commissions_and_enables_nothing(tmp_path):
    with emulated_leg("mono") as leg:
        config, profile, hw, path = leg
        outcome = run(leg, tmp_path, 1.0, dry_run=True)
        assert outcome.status == "commissioned" and outcome.run is None
    assert [b["drives"] for b in outcome.report["buses"]] == [2, 2, 1]
    assert not any(tmp_path.iterdir())


def test_a_bus_that_cannot_be_opened_is_a_clear_error(tmp_path):
    res = CliRunner().invoke(
        cli,
        [
            "run-hardware",
            "--config",
            "mono",
            "--hardware",
            "eleg-can",
            "--dry-run",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 2
    assert "bus a (socketcan can0) cannot be opened" in res.output
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "command, key", [("run-hardware", "loop_cpu"), ("emulate", "emulator_cpu")]
)
def test_a_cpu_the_process_may_not_use_is_a_clear_error(tmp_path, command, key):
    text = Path("configs/hardware/eleg-udp.toml").read_text()
    text = re.sub(rf"^{key} = \d+", f"{key} = 4096", text, flags=re.M)
    hw_file = tmp_path / "hardware" / "pinned.toml"
    hw_file.parent.mkdir()
    hw_file.write_text(text)
    (hw_file.parent / "eleg-drive.eds").write_text(
        Path("configs/hardware/eleg-drive.eds").read_text()
    )
    args = [command, "--config", "mono", "--hardware", str(hw_file)]
    res = CliRunner().invoke(
        cli,
        args
        + (["--dry-run", "--out", str(tmp_path / "runs")] if command == "run-hardware" else []),
    )
    assert res.exit_code == 2, res.output
    assert f"timing.{key} = 4096" in res.output and "may run on CPUs" in res.output
    assert not (tmp_path / "runs").exists()


def test_a_real_interface_asks_before_enabling(tmp_path):
    res = CliRunner().invoke(
        cli,
        ["run-hardware", "--config", "mono", "--hardware", str(Path("configs/hardware/none.toml"))],
    )
    assert res.exit_code == 2 and "none.toml" in res.output


@pytest.mark.parametrize(
    "spec, words",
    [
        ("bogus:x", "expected one of silent"),
        ("emcy:nosuch@5", "'nosuch' is not a node"),
        ("silent:knee_pb@abc", "cannot read the number"),
        ("bus-off:z@5", "bus-off: 'z' is not a bus of"),
    ],
)
def test_a_bad_fault_spec_is_a_one_line_error(spec, words):
    res = CliRunner().invoke(
        cli, ["emulate", "--config", "mono", "--hardware", "eleg-virtual", "--fault", spec]
    )
    assert res.exit_code == 2 and words in res.output


@pytest.mark.skipif(bool(REAL), reason="the emulator starts the leg off its first pose")
def test_a_leg_off_its_first_pose_is_ramped_there_then_runs_the_profile(tmp_path):
    offset = np.radians([0.0, 10.0, -5.0])
    with emulated_leg("mono", start_offset_rad=tuple(offset)) as leg:
        outcome = run(leg, tmp_path, 2.0)
    assert outcome.status == "completed", outcome.failure
    meta = json.loads((outcome.run.path / "metadata.json").read_text())
    ramp = meta["start_ramp_ticks"]  # the knee's 10° at a peak of 0.2 rad/s sets its length
    assert ramp == int(np.ceil(1.875 * np.radians(10.0) / 0.2 / 1e-3))
    assert meta["profile_ticks"] == 2000 and meta["ticks"] == ramp + 2000 + 500
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    t = df[names.TIME]
    assert t.iloc[0] == pytest.approx(-ramp * 1e-3) and (t < 0).sum() == ramp
    start, at_zero = df.iloc[0], df[t >= 0].iloc[0]
    knee_error = start[names.q("knee")] - at_zero[names.q_ref("knee")]
    assert knee_error == pytest.approx(offset[1], abs=np.radians(0.5))  # it started where it was
    for j in names.JOINTS:  # and arrived: what the impedance leaves of 10° is below 1°
        assert abs(at_zero[names.q(j)] - at_zero[names.q_ref(j)]) < np.radians(1.0), j
    events = read_events(outcome.run.path / "log.mcap")
    assert any(e["message"] == "ramp from the measured pose" for e in events)
    assert len(profile_samples(open_run(outcome.run.path))) == 2000  # the ramp is not analysed


@pytest.mark.skipif(bool(REAL), reason="the emulator starts the leg off its first pose")
def test_a_leg_too_far_from_its_first_pose_is_refused_and_leaves_no_run(tmp_path):
    hw, _ = virtual_hardware()
    hw = hw.model_copy(update={"safety": hw.safety.model_copy(update={"start_ramp_max_deg": 5.0})})
    with emulated_leg("mono", hw=hw, start_offset_rad=(0.0, np.radians(10.0), 0.0)) as leg:
        with pytest.raises(CommissioningError, match="start_ramp_max_deg = 5"):
            run(leg, tmp_path, 1.0)
    assert not any(tmp_path.iterdir())  # nothing ran: no run directory that looks like one


@pytest.mark.skipif(bool(REAL), reason="needs the emulator")
def test_drives_that_ask_for_confirmation_without_a_terminal_are_refused_leaving_no_run(tmp_path):
    """The shipped virtual config asks before enabling; CliRunner's stdin is no terminal."""
    hw, _ = virtual_hardware()
    hw = hw.model_copy(update={"confirm_before_enable": True})
    with emulated_leg("mono", hw=hw) as (config, profile, hw, path):
        hw_file = tmp_path / "asks.toml"
        hw_file.write_text(dump_toml(hw))
        for eds in path.parent.glob("*.eds"):
            shutil.copy(eds, tmp_path)
        out = tmp_path / "runs"
        res = CliRunner().invoke(
            cli,
            ["run-hardware", "--config", "mono", "--hardware", str(hw_file), "--out", str(out)]
            + ["--duration", "0.5", "--step-locked"],
        )
    assert res.exit_code == 2, res.output
    assert "no terminal to ask on, pass --yes" in res.output
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.skipif(bool(REAL), reason="faults are injected by the emulator")
def test_a_drive_that_does_not_enable_trips_within_a_few_ticks(tmp_path):
    with emulated_leg("mono", faults=Faults(refuse_enable={"knee_pb"})) as leg:
        outcome = run(leg, tmp_path, 2.0)
    assert outcome.status == "failed" and outcome.exit_code == EXIT_DRIVE
    assert "knee_pb is SWITCHED_ON, not OPERATION_ENABLED" in outcome.failure
    df = pd.read_parquet(outcome.run.path / "samples.parquet")
    assert len(df) - 500 == ENABLE_TICKS_MAX + 1  # then the controlled stop


IMU_NODE = {
    "role": "imu",
    "bus": "c",
    "node_id": 6,
    "eds": "eleg-imu.eds",
    "vendor_id": 0x00E1E600,
    "product_code": 0x00000410,
}


def with_imu(hw, node=IMU_NODE, source="imu"):
    """The config with the foot's IMU on the hip's bus, validated as a file of it would be."""
    data = hw.model_dump() | {"foot_pitch": {"source": source}}
    data["nodes"] = [*data["nodes"], node] if node else data["nodes"]
    return Hardware.model_validate(data)


@pytest.mark.skipif(bool(REAL), reason="compares the emulated foot with the simulation")
def test_the_foot_imu_gives_the_controller_the_foot_pitch(tmp_path):
    """With foot_pitch.source = "imu" the controller takes the pitch the IMU reports (in µrad
    counts), not 0: the emulated plant's foot tilts by about a milliradian under the leg,
    and the logged pitch is the simulated foot's, to the IMU's resolution and the small drift
    the protocol's other quantisations add over 3 s."""
    hw = with_imu(virtual_hardware()[0])
    assert [b.drives for b in check_budget(hw, "t")] == [2, 2, 1]
    assert check_budget(hw, "t")[2].bits_per_tick == bits_per_tick(1, 1)
    with emulated_leg("mono", hw=hw) as leg:
        outcome = run(leg, tmp_path, 3.0)
    assert outcome.status == "completed", outcome.failure
    assert {"role": "imu", "bus": "c", "node_id": 6} in outcome.report["nodes"]
    assert_logged_pitch_is_the_simulated_foot(outcome.run.path, 3.0)


@pytest.mark.skipif(bool(REAL), reason="the emulator's faults need the emulator")
def test_a_silent_imu_trips_like_a_silent_drive(tmp_path):
    hw = with_imu(virtual_hardware()[0])
    with emulated_leg("mono", Faults(silent={"imu": 300}), hw=hw) as leg:
        outcome = run(leg, tmp_path, 1.0)
    assert outcome.status == "failed" and outcome.exit_code == EXIT_COMMUNICATION
    assert "no fresh feedback from imu" in outcome.failure


def test_the_imu_and_the_foot_pitch_source_must_agree():
    hw = virtual_hardware()[0]
    with pytest.raises(ValidationError, match=r"needs the IMU in \[\[nodes\]\] \(role = 'imu'"):
        with_imu(hw, node=None)
    with pytest.raises(ValidationError, match=r"role = 'imu' but foot_pitch.source = 'flat'"):
        with_imu(hw, source="flat")
    with pytest.raises(ConfigError, match=r"silent: 'imu' is not a node of"):
        build_emulator(
            *config_and_profile("mono"),
            hw,
            Path("eleg-virtual.toml"),
            faults=Faults(silent={"imu": 3}),
        )


class ReportingBus(VirtualBus):
    """python-can's virtual bus, with the controller state a test sets (as PCAN reports it)."""

    reported = can.BusState.ACTIVE

    @property
    def state(self):
        return self.reported


@pytest.mark.skipif(bool(REAL), reason="the bus state is set by the test")
@pytest.mark.parametrize(
    "state, words", [(can.BusState.PASSIVE, "error-passive"), (can.BusState.ERROR, "bus-off")]
)
def test_a_bus_state_without_error_frames_trips_too(tmp_path, state, words):
    """Interfaces such as PCAN report error-passive and bus-off as `bus.state`, not as error
    frames: the host polls it at the heartbeat period and trips as on the error frame."""
    with emulated_leg("mono") as leg:
        config, profile, hw, path = leg
        buses = {b.name: ReportingBus(channel=b.channel) for b in hw.buses}

        def on_start(run, n):
            threading.Timer(0.3, setattr, args=(buses["a"], "reported", state)).start()

        try:
            outcome = run(leg, tmp_path, 20.0, buses=buses, on_start=on_start)
        finally:
            for bus in buses.values():
                bus.shutdown()
    assert outcome.status == "failed" and outcome.exit_code == EXIT_COMMUNICATION
    assert f"{words} on bus a (its controller's state)" in outcome.failure


@pytest.mark.parametrize("key", ["stale_ticks_max", "missed_deadlines_max"])
@pytest.mark.parametrize("value", ["1001", "1" + "0" * 400])
def test_a_safety_count_that_would_switch_its_check_off_is_refused_in_one_line(
    tmp_path, key, value
):
    """More than 1000 ticks (1 s at 1 kHz) silent or late is no check at all; a number past
    any float once crashed the host's limits instead of being refused."""
    shipped = Path(__file__).resolve().parents[1] / "configs" / "hardware"
    text = (shipped / "eleg-virtual.toml").read_text()
    text = re.sub(rf"^{key} = \d+", f"{key} = {value}", text, flags=re.M)
    hw = tmp_path / "eleg-virtual.toml"
    hw.write_text(text)
    for eds in shipped.glob("*.eds"):
        shutil.copy(eds, tmp_path)
    res = CliRunner().invoke(
        cli, ["run-hardware", "--config", "mono", "--hardware", str(hw), "--dry-run"]
    )
    lines = [line for line in res.output.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert f"timing.{key}: Input should be less than or equal to 1000" in lines[0]


def test_syncs_read_together_move_the_emulated_leg_by_the_wall_clock(monkeypatch):
    """In real time, SYNCs and RPDOs that reach the CAN emulator together (its process was held
    up) move the plant by the periods the wall clock has advanced, plus the one period it steps
    ahead of the next SYNC, not by one period per SYNC on top of the catch-up."""
    from eleg_cli.hardware import emulator as can_emulator
    from eleg_cli.hardware import protocol

    emulator, clock = real_time_emulator_on_a_fake_clock(
        monkeypatch, can_emulator, *virtual_hardware()
    )
    moves = [0]
    advance = emulator.plant.advance

    def counted_advance():
        moves[0] += 1
        advance()

    emulator.plant.advance = counted_advance
    drives = list(emulator.drives.values())

    def tick(counter: int) -> None:
        for bus in emulator.buses:
            emulator._dispatch(bus, can.Message(arbitration_id=protocol.SYNC, data=[counter]))
        for d in drives:
            rpdo = protocol.RPDO1_LAYOUT.pack(0x0F, 0)
            emulator._dispatch(
                d.bus, can.Message(arbitration_id=protocol.RPDO1 + d.node_id, data=rpdo)
            )

    try:
        for k in range(5):  # on time: one period each, computed ahead at the RPDOs
            tick(k)
            clock[0] += 1e-3
        assert moves[0] == 5  # at each tick's RPDOs, ahead of the next SYNC
        moves[0] = 0
        clock[0] += 3.7e-3  # four SYNCs came in while the emulator was held up
        for k in range(5, 9):
            tick(k)
        assert moves[0] == 5  # to the wall clock (4), then one ahead of the next SYNC
        moves[0] = 0
        clock[0] += 1.3e-3  # the next SYNC, on time again
        tick(9)
        assert moves[0] == 1
    finally:
        emulator.close()
