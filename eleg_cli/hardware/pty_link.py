"""Pseudo-terminals an emulated device serves on, reached at a path the hardware config names
(a symlink to the pty, as `socat pty,link=…` makes one): no root, no kernel module."""

import os
import pty
import tty
from pathlib import Path

from eleg_cli.errors import ElegError


class AdapterError(ElegError):
    """The link path of an emulated device cannot be created."""

    exit_code = 2


def raw_pty() -> tuple[int, int]:
    """(master, slave) of a new pty whose slave passes bytes as they are (no echo, no line
    editing)."""
    master, slave = pty.openpty()
    tty.setraw(slave)
    return master, slave


def claim_link(link: Path, slave: int) -> None:
    """Point `link` at the pty of `slave`, replacing a stale link of an emulator that was
    killed (its pty is gone with it); AdapterError if `link` is something else, the live link
    of another emulator, or cannot be made."""
    if link.is_symlink() and link.exists():
        raise AdapterError(
            f"{link} is the link of an emulator still serving ({os.readlink(link)}): stop it, "
            "or choose another path (if none runs, its pty number was reused: remove the link)"
        )
    if link.exists() and not link.is_symlink():
        raise AdapterError(f"{link} exists and is not an adapter link: choose another")
    try:
        link.unlink(missing_ok=True)
        link.symlink_to(os.ttyname(slave))
    except OSError as e:
        raise AdapterError(f"cannot create the adapter link {link}: {e.strerror}") from e


def release_link(link: Path) -> None:
    if link.is_symlink():
        link.unlink()
