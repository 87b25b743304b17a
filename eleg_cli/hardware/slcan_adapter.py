"""An emulated serial-line CAN adapter (SLCAN, as a CANable speaks it) on pseudo-terminals: a bus
that any process reaches through python-can's own `slcan` interface, with no root and no kernel
module (udp_multicast across processes needs a network namespace, vcan a kernel module).

Two pty pairs joined by a relay thread, as `socat pty,link=… pty` would: the host opens the bus
config's `channel` (a symlink `eleg emulate` creates to one slave), the emulator opens the other
slave with python-can's `slcan` too. Both ends therefore speak SLCAN through python-can, and
ignore each other's adapter commands (`S8`, `O`, `C`): frames sent by one arrive at the other.
"""

import contextlib
import os
import select
import threading
from pathlib import Path

from eleg_cli.hardware.pty_link import AdapterError, claim_link, raw_pty, release_link

__all__ = ["AdapterError", "SlcanAdapter"]


class SlcanAdapter:
    """Open at `link` (a path the host's hardware config names as the bus channel); `port` is
    what the emulator opens; `close()` removes the link."""

    def __init__(self, link: Path):
        self.link = Path(link)
        self._host_master, self._host_slave = raw_pty()
        self._emu_master, self._emu_slave = raw_pty()
        self.port = os.ttyname(self._emu_slave)
        try:
            claim_link(self.link, self._host_slave)
        except AdapterError:
            self._close_fds()
            raise
        self._stop_r, self._stop_w = os.pipe()
        self._relay = threading.Thread(target=self._run, name=f"slcan {self.link}", daemon=True)
        self._relay.start()

    def _run(self) -> None:
        """Copy bytes between the two masters until `close()`."""
        other = {self._host_master: self._emu_master, self._emu_master: self._host_master}
        while True:
            ready, _, _ = select.select([*other, self._stop_r], [], [])
            if self._stop_r in ready:
                return
            for fd in ready:
                with contextlib.suppress(OSError):  # the far end not open yet, or gone
                    data = os.read(fd, 4096)
                    os.write(other[fd], data)

    def close(self) -> None:
        os.write(self._stop_w, b"x")
        self._relay.join(timeout=1.0)
        release_link(self.link)
        for fd in (self._stop_r, self._stop_w):
            os.close(fd)
        self._close_fds()

    def _close_fds(self) -> None:
        for fd in (self._host_master, self._host_slave, self._emu_master, self._emu_slave):
            with contextlib.suppress(OSError):
                os.close(fd)
