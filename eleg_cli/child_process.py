"""What a helper process that eleg starts does first, so that it never outlives its command."""

import ctypes
import os
import signal
import sys


def die_with_parent(parent_pid: int) -> None:
    """Ctrl-C is for the command, which ends its helpers itself; and on Linux the helper dies
    with the command, even one killed by SIGKILL. Call it first thing in the helper (a pool's
    initializer, the first line of a child's program)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() != parent_pid:  # the command ended before the line above
            os._exit(1)
