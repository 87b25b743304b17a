"""Opening a hardware config's CAN buses with python-can, for the host and the emulator alike."""

from pathlib import Path

import can

from eleg_cli.config.hardware import Hardware
from eleg_cli.errors import ElegError

HOST_NODE_ID = 0x7F  # the host's heartbeat id, which the drives consume


class BusError(ElegError):
    """A bus of the hardware config cannot be opened."""

    exit_code = 2


def open_buses(
    hw: Hardware, hw_file: Path, ports: dict[str, str] | None = None
) -> dict[str, can.BusABC]:
    """Every bus of the config, opened with python-can; BusError naming the one that fails.
    `ports`: bus name → the channel to open instead (the emulator's side of an adapter)."""
    ports = ports or {}
    buses = {}
    for b in hw.buses:
        channel, options = b.channel, dict(b.options)
        if b.name in ports:  # the device side of an emulated adapter: opened at once
            channel, options = ports[b.name], options | {"sleep_after_open": 0.0}
        try:
            buses[b.name] = can.Bus(
                interface=b.interface, channel=channel, bitrate=b.bitrate_bps, **options
            )
        except (can.CanError, OSError, ValueError, ImportError) as e:
            for bus in buses.values():
                bus.shutdown()
            raise BusError(
                f"{hw_file}: bus {b.name} ({b.interface} {b.channel}) cannot be opened: {e}"
            ) from None
    return buses
