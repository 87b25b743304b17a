"""Preloaded into the worker processes of eleg's local cluster: Ctrl-C in a terminal signals
the whole process group, and the sweep, not each worker, decides what an interrupt means (it
cancels the points left and keeps the finished ones). A worker that died of it would print a
traceback and lose its point."""

import signal


def dask_setup(worker) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
