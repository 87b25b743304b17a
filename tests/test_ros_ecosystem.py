"""A run's log and URDF read by tools nobody here wrote: rosbags and mcap_ros2 decode every
message of every channel; /joint_states and /tf agree with the samples and the model's
kinematics; Pinocchio, loading the URDF, gives the model's gravity torques and joint-space
mass matrix."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from eleg_cli import names
from eleg_cli.cli.main import cli
from eleg_cli.config.loader import load_config
from eleg_cli.model.leg import gravity_force, mass_matrix
from eleg_cli.model.params import leg_params
from eleg_cli.model.urdf import leg_urdf
from eleg_cli.store.mcap_log import ros2_field_names, ros2_schema

DURATION_S = 2.0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs")
    result = CliRunner().invoke(
        cli,
        # every tick in the log too (--log-rate tick): the largest log third-party readers meet
        ["simulate", "--config", "bi", "--duration", str(DURATION_S), "--log-rate", "tick"]
        + ["--out", str(out)],
    )
    assert result.exit_code == 0, result.output
    (path,) = out.iterdir()
    return path


def test_rosbags_reads_every_message_of_every_channel(run_dir):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    counts: dict[str, int] = {}
    decoded: dict[str, list] = {}
    with AnyReader(
        [run_dir / "log.mcap"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)
    ) as r:
        for conn, _, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            decoded.setdefault(conn.topic, []).append(msg)
    with (run_dir / "log.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    stats = {
        summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()
    }
    assert counts == stats  # every message of every channel, none unreadable
    ticks = round(DURATION_S * 1000)
    assert counts["/eleg/joints"] == counts["/eleg/actuators"] == counts["/eleg/base"] == ticks
    assert counts["/eleg/energy"] == round(DURATION_S * 2)  # 2 Hz
    assert counts["/joint_states"] == counts["/tf"] == round(DURATION_S * 100)
    assert counts["/robot_description"] == 1
    assert decoded["/robot_description"][0].data == (run_dir / "robot.urdf").read_text()
    levels = {(m.name, m.level) for m in decoded["/rosout"]}
    assert ("eleg.status", 20) in levels and ("eleg.segment", 20) in levels  # INFO
    assert decoded["/rosout"][-1].msg == "completed"


def test_mcap_ros2_decodes_every_message_of_every_channel(run_dir):
    counts: dict[str, int] = {}
    with (run_dir / "log.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            assert decoded is not None
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        summary = reader.get_summary()
    stats = {
        summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()
    }
    assert counts == stats


def test_foxglove_needs_a_summary_with_indexes_and_an_attached_urdf(run_dir):
    with (run_dir / "log.mcap").open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        attachments = {a.name: a for a in reader.iter_attachments()}
    assert summary.chunk_indexes and all(c.message_index_offsets for c in summary.chunk_indexes)
    assert summary.statistics.message_count > 0
    assert attachments["robot.urdf"].media_type == "application/xml"
    assert attachments["robot.urdf"].data.decode() == (run_dir / "robot.urdf").read_text()
    schemas = {s.name: s for s in summary.schemas.values()}
    for name in ("sensor_msgs/msg/JointState", "tf2_msgs/msg/TFMessage", "rcl_interfaces/msg/Log"):
        assert schemas[name].encoding == "ros2msg"


def _samples(run_dir: Path) -> pd.DataFrame:
    return pd.read_parquet(run_dir / "samples.parquet")


def test_joint_states_and_tf_agree_with_the_samples_and_the_kinematics(run_dir):
    df = _samples(run_dir)
    df.index = np.round(df[names.TIME] * 1000).astype(int)  # by tick
    lp = leg_params(load_config("bi")[0])
    start_ns = None
    checked = 0
    with (run_dir / "log.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, msg in reader.iter_decoded_messages(
            topics=["/joint_states", "/tf", "/eleg/joints"]
        ):
            if channel.topic == "/eleg/joints":
                start_ns = start_ns or message.log_time - round(msg.t_s * 1e9)
                continue
            row = df.loc[round((message.log_time - start_ns) / 1e6)]
            if channel.topic == "/joint_states":
                assert msg.name == list(names.JOINTS)
                # float64 in the message, float32 in the Parquet
                for j, joint in enumerate(names.JOINTS):
                    assert msg.position[j] == pytest.approx(row[names.q(joint)], rel=1e-6)
                    assert msg.velocity[j] == pytest.approx(row[names.qd(joint)], abs=1e-6)
                    assert msg.effort[j] == pytest.approx(row[names.tau_net(joint)], rel=1e-6)
                continue
            # compose world → foot → shank → thigh → trunk: the trunk frame sits at the hip
            frames = [tr.child_frame_id for tr in msg.transforms]
            assert frames == ["foot", "shank", "thigh", "trunk"]
            position, angle = np.zeros(2), 0.0
            for tr in msg.transforms:
                v, rot = tr.transform.translation, tr.transform.rotation
                offset = np.array([v.x, v.z])
                c, s = np.cos(angle), np.sin(angle)
                position = position + np.array([[c, -s], [s, c]]) @ offset
                assert rot.x == rot.z == 0.0
                angle += -2 * np.arctan2(rot.y, rot.w)  # about −y: the model's angle
            phi2 = row["base_pitch_rad"] + row[names.q("ankle")]
            phi3 = phi2 + row[names.q("knee")]
            ankle = np.array(
                [
                    row["base_x_m"] - lp.r1 * np.cos(row["base_pitch_rad"]),
                    row["base_y_m"] - lp.r1 * np.sin(row["base_pitch_rad"]),
                ]
            )
            up = lambda phi: np.array([-np.sin(phi), np.cos(phi)])  # noqa: E731
            hip = ankle + lp.l2 * up(phi2) + lp.l3 * up(phi3)
            assert position == pytest.approx(hip, abs=2e-6)  # float32 samples
            assert angle == pytest.approx(phi3 + row[names.q("hip")], abs=1e-6)
            checked += 1
    assert checked == round(DURATION_S * 100)


@pytest.mark.parametrize("config_name", ["sea", "mono", "bi"])
def test_pinocchio_loads_the_urdf_and_agrees_with_the_model(config_name, rng):
    pin = pytest.importorskip("pinocchio", reason="pinocchio (pip install pin) is not installed")
    config = load_config(config_name)[0]
    lp = leg_params(config)
    model = pin.buildModelFromXML(leg_urdf(config), pin.JointModelFreeFlyer())
    model.gravity.linear = np.array([0.0, 0.0, -lp.g])
    data = model.createData()
    assert [model.names[i] for i in range(2, model.njoints)] == list(names.JOINTS)
    for _ in range(5):
        q6 = np.r_[
            rng.uniform(-0.1, 0.1, 2), rng.uniform(-0.3, 0.3), rng.uniform(lp.q_min, lp.q_max)
        ]
        half = q6[2] / 2  # the foot's pitch about −y
        q = np.r_[q6[0], 0.0, q6[1], 0.0, -np.sin(half), 0.0, np.cos(half), q6[3:]]
        gravity = pin.computeGeneralizedGravity(model, data, q)
        # Pinocchio's g holds the leg against gravity: minus the model's generalized force
        assert gravity[6:] == pytest.approx(-gravity_force(q6, lp)[3:], rel=1e-9, abs=1e-9)
        M = pin.crba(model, data, q)
        assert M[6:, 6:] == pytest.approx(mass_matrix(q6, lp)[3:, 3:], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("config_name", ["sea", "mono", "bi"])
def test_eleg_msgs_field_names_keep_their_units(config_name):
    from eleg_cli.model.params import esb_slots

    columns = names.columns(esb_slots(load_config(config_name)[0]))
    fields = ros2_field_names(columns)
    assert len(set(fields)) == len(fields)
    assert all(f == f.lower() and "__" not in f and f[0].isalpha() for f in fields)
    by_column = dict(zip(columns, fields, strict=True))
    assert by_column["tau_net_knee_Nm"] == "tau_net_knee_newton_metre"  # never nanometres
    assert by_column["qd_knee_radps"] == "qd_knee_rad_per_s"
    assert by_column["power_net_W"] == "power_net_watt"
    schema = ros2_schema(columns).decode().splitlines()
    assert schema[0] == "float64 t_s  # s"
    assert "float32 tau_net_knee_newton_metre  # N m" in schema


def test_the_log_leaves_out_what_is_zero_for_the_whole_run(run_dir):
    """In bi, the tendons' torques on joints they do not span would be four (here three)
    always-zero fields in every plot picker: the log leaves them out, the Parquet keeps its
    columns (the same for every config)."""
    with (run_dir / "log.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    fields = {
        line.split()[1]
        for s in summary.schemas.values()
        if s.name.startswith("eleg_msgs/")
        for line in s.data.decode().splitlines()
    }
    assert "tau_ankle_esb_on_knee_newton_metre" in fields  # the biarticular tendon spans it
    for never in ("tau_ankle_esb_on_hip", "tau_knee_esb_on_ankle", "tau_knee_esb_on_hip"):
        assert f"{never}_newton_metre" not in fields
        assert (_samples(run_dir)[f"{never}_Nm"] == 0).all()


def test_the_logged_energy_is_what_the_samples_consumed_up_to_each_row(run_dir):
    """/eleg/energy, at 2 Hz: each motor's positive power summed over the ticks up to that
    row, times the period, in total and per branch; summed to the end, the summary's."""
    import json

    df = pd.read_parquet(run_dir / "samples.parquet")
    period = 1e-3
    power = {b: df[[c for c in df.columns if c.startswith(f"power_{b}_")]].astype(float)
             for b in ("pb", "esb")}  # fmt: skip
    cumulative = {b: np.cumsum(p.clip(lower=0).sum(axis=1).to_numpy()) * period
                for b, p in power.items()}  # fmt: skip
    with (run_dir / "log.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        logged = [m for *_, m in reader.iter_decoded_messages(topics=["/eleg/energy"])]
    t = np.array([m.t_s for m in logged])
    np.testing.assert_allclose(t, np.arange(len(logged)) * 0.5, atol=1e-12)  # at 2 Hz
    rows = np.searchsorted(df[names.TIME].to_numpy(), t - 1e-9)
    expected = {b: e[rows] for b, e in cumulative.items()}
    for field, want in [
        ("energy_consumed_pb_joule", expected["pb"]),
        ("energy_consumed_esb_joule", expected["esb"]),
        ("energy_consumed_joule", expected["pb"] + expected["esb"]),
    ]:
        np.testing.assert_allclose([getattr(m, field) for m in logged], want, rtol=2e-6, atol=1e-9)
    summary = json.loads((run_dir / "summary.json").read_text())  # its last row: the summary's
    assert cumulative["pb"][-1] + cumulative["esb"][-1] == pytest.approx(
        summary["energy_consumed_J"], rel=1e-6
    )
