"""Preloaded into the worker processes of eleg's local cluster: Ctrl-C in a terminal signals
the whole process group, and the sweep, not each worker, decides what an interrupt means (it
cancels the points left and keeps the finished ones). A worker that died of it would print a
traceback and lose its point. A worker that took it says nothing more: the cluster is closing,
and its scheduler may go first, which the worker would log as a failed heartbeat with a
traceback."""

import logging
import signal


def dask_loggers() -> list[logging.Logger]:
    """Dask's loggers in this process: `distributed` and each of its children."""
    names = ["distributed"] + [
        n for n in logging.root.manager.loggerDict if n.startswith("distributed.")
    ]
    return [logging.getLogger(n) for n in names]


def silence_dask(signum=None, frame=None) -> None:
    """Dask's loggers in this process say nothing more (a SIGINT handler's signature)."""
    for log in dask_loggers():
        log.setLevel(logging.CRITICAL + 1)


def dask_setup(worker) -> None:
    signal.signal(signal.SIGINT, silence_dask)
