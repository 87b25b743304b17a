"""The emulated SLCAN adapter: python-can's `slcan` interface at both ends of a pty relay carries
frames both ways; a link path that is a user's file is refused, never replaced."""

import can
import pytest

from eleg_cli.hardware.slcan_adapter import AdapterError, SlcanAdapter


def test_frames_cross_the_adapter_both_ways(tmp_path):
    adapter = SlcanAdapter(tmp_path / "slcan0")
    host = can.Bus(interface="slcan", channel=str(tmp_path / "slcan0"), bitrate=1_000_000,
                   sleep_after_open=0)  # fmt: skip
    device = can.Bus(interface="slcan", channel=adapter.port, bitrate=1_000_000, sleep_after_open=0)
    try:
        host.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))  # a SYNC
        got = device.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x80 and got.dlc == 0
        reply = can.Message(arbitration_id=0x181, data=bytes(range(8)), is_extended_id=False)
        device.send(reply)
        got = host.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x181 and bytes(got.data) == reply.data
    finally:
        host.shutdown()
        device.shutdown()
        adapter.close()
    assert not (tmp_path / "slcan0").exists()


def test_a_users_file_at_the_link_path_is_refused_not_replaced(tmp_path):
    mine = tmp_path / "slcan0"
    mine.write_text("a user's file\n")
    with pytest.raises(AdapterError, match="exists and is not an adapter link"):
        SlcanAdapter(mine)
    assert mine.read_text() == "a user's file\n"


def test_eleg_emulate_names_the_bus_whose_link_is_taken(tmp_path):
    from pathlib import Path

    from click.testing import CliRunner

    from eleg_cli.cli.main import cli

    shipped = Path(__file__).resolve().parents[1] / "configs" / "hardware"
    hw = tmp_path / "hw.toml"
    hw.write_text((shipped / "eleg-slcan.toml").read_text().replace("/tmp/eleg-", f"{tmp_path}/"))
    (tmp_path / "eleg-drive.eds").write_bytes((shipped / "eleg-drive.eds").read_bytes())
    (tmp_path / "slcan-b").write_text("a user's file\n")
    res = CliRunner().invoke(cli, ["emulate", "--config", "mono", "--hardware", str(hw)])
    assert res.exit_code == 2, res.output
    assert res.output.strip() == (
        f"Error: {hw}: bus b: channel: {tmp_path / 'slcan-b'} exists and is not an adapter "
        "link: choose another"
    )
    assert not (tmp_path / "slcan-a").exists()  # the adapter opened before it is closed again
