"""What a real-time loop asks of its own process: the other threads off its CPU, at idle
priority, for the loop's duration."""

import os
import threading

import pytest

from eleg_cli.hardware.realtime import helpers_kept_off

CPUS = sorted(os.sched_getaffinity(0))


def scheduling(tid: int) -> tuple[set[int], int]:
    return os.sched_getaffinity(tid), os.sched_getscheduler(tid)


@pytest.fixture
def helper():
    """A thread started before the loop, as pyarrow's jemalloc purger is; its native id."""
    started, done = threading.Event(), threading.Event()
    thread = threading.Thread(target=lambda: (started.set(), done.wait()), daemon=True)
    thread.start()
    started.wait()
    yield thread.native_id
    done.set()
    thread.join()


@pytest.mark.skipif(len(CPUS) < 2, reason="needs two CPUs: one for the loop, one for the rest")
def test_the_loops_cpu_is_its_own_while_it_runs_and_the_helpers_get_theirs_back(helper):
    """The helper leaves the loop's CPU and yields to every other task while the loop runs;
    the caller (the loop's thread) is left alone."""
    loop_cpu, me = CPUS[-1], threading.get_native_id()
    before, mine = scheduling(helper), scheduling(me)
    with helpers_kept_off(loop_cpu):
        cpus, policy = scheduling(helper)
        assert loop_cpu not in cpus and cpus and policy == os.SCHED_IDLE
        assert scheduling(me) == mine
    if os.geteuid() == 0:  # leaving SCHED_IDLE needs root (or RLIMIT_NICE)
        assert scheduling(helper) == before
    else:
        assert scheduling(helper)[0] == before[0]


def test_without_a_loop_cpu_the_helpers_only_yield(helper):
    cpus = os.sched_getaffinity(helper)
    with helpers_kept_off(None):
        assert scheduling(helper) == (cpus, os.SCHED_IDLE)


@pytest.mark.skipif(os.geteuid() != 0, reason="a real-time policy needs root")
def test_a_helper_that_ran_in_real_time_gets_its_priority_back(helper):
    os.sched_setscheduler(helper, os.SCHED_FIFO, os.sched_param(5))
    with helpers_kept_off(None):
        assert os.sched_getscheduler(helper) == os.SCHED_IDLE
    assert os.sched_getscheduler(helper) == os.SCHED_FIFO
    assert os.sched_getparam(helper).sched_priority == 5
