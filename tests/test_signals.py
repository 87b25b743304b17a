"""Real signals to a real `eleg simulate` process: Ctrl-C and SIGTERM end a run `aborted` with
every sample before the signal kept and nothing `.partial` left; SIGKILL loses at most the
chunks not yet written, and what was written is read by pyarrow and the mcap reader."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import config_and_profile, wait_until
from mcap.reader import make_reader

from eleg_cli import kernel_cache, names
from eleg_cli.store.mcap_log import read_messages

ELEG = str(Path(sys.executable).with_name("eleg"))
TICKS_140_S = 140_000


def start_args(out: Path, *args: str) -> list[str]:
    return [ELEG, "simulate", "--config", "mono", "--out", str(out), "--json", *args]


def start(out: Path, *args: str, env=None) -> subprocess.Popen:
    return subprocess.Popen(
        start_args(out, *args),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def wait_for_parts(out: Path, n: int, proc: subprocess.Popen, timeout_s: float = 120) -> Path:
    """The run directory, once its samples hold at least n parts (n × 2 s)."""
    runs: list[Path] = []

    def reached() -> bool:
        runs[:] = [
            r for r in out.glob("*_sim") if len(list((r / "samples.parquet").glob("part-*"))) >= n
        ]
        return bool(runs)

    wait_until(reached, proc, f"{n} parts", timeout_s)
    return runs[0]


def assert_contiguous_from_zero(t: np.ndarray) -> None:
    assert t[0] == 0.0
    np.testing.assert_allclose(np.diff(t), 1e-3, rtol=1e-6)


def check_interrupted_run(run: Path, proc: subprocess.Popen, signum: int) -> dict:
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, stderr
    assert "Traceback" not in stderr
    assert not list(run.rglob("*.partial")), list(run.rglob("*.partial"))
    meta = json.loads((run / "metadata.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    assert json.loads(stdout)["status"] == summary["status"] == meta["status"]
    df = pd.read_parquet(run / "samples.parquet")
    assert len(df) == meta["ticks"] == summary["ticks"]
    assert_contiguous_from_zero(df[names.TIME].to_numpy())
    with (run / "log.mcap").open("rb") as f:
        stats = make_reader(f).get_summary().statistics  # a finished log: summary section
    assert stats.message_count >= 3 * (meta["ticks"] // 10)  # three groups at the log's 100 Hz
    if meta["status"] == "aborted":
        assert signal.Signals(signum).name in meta["failure_reason"]
        assert meta["ticks"] < TICKS_140_S
    else:  # the signal came after the last tick: the data is whole, the exit code says why
        assert meta["status"] == "completed" and meta["ticks"] == TICKS_140_S
    return meta


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_run_aborts_it_with_every_sample_before_it_kept(tmp_path, signum):
    proc = start(tmp_path)
    run = wait_for_parts(tmp_path, 5, proc)
    proc.send_signal(signum)
    meta = check_interrupted_run(run, proc, signum)
    assert meta["status"] == "aborted" and meta["ticks"] >= 10_000


def test_a_signal_at_the_end_of_the_run_still_leaves_a_whole_run(tmp_path):
    proc = start(tmp_path)
    run = wait_for_parts(tmp_path, 62, proc)
    proc.send_signal(signal.SIGINT)
    check_interrupted_run(run, proc, signal.SIGINT)


def test_a_signal_while_compiling_exits_at_once_and_writes_nothing(tmp_path):
    """SIGINT as soon as the first kernel of a cold cache is written: the command ends there,
    with kernels still to compile (no wait for the rest: a full compile writes more)."""
    cold = tmp_path / "cold-cache"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cold)}
    out = tmp_path / "runs"
    proc = start(out, env=env)
    deadline = time.monotonic() + 300
    while not any(cold.rglob("*.nbi")):  # compiling has begun
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130
    # every kernel a run needs, in the usual cache (compiled now if it has not been yet)
    subprocess.run(
        [*start_args(tmp_path / "warm", "--duration", "0.01")], check=True, capture_output=True
    )
    warm = Path(os.environ.get("NUMBA_CACHE_DIR") or kernel_cache.cache_dir())
    complete = len(list(warm.rglob("*.nbi")))
    assert complete and len(list(cold.rglob("*.nbi"))) < complete
    assert "before the run started" in stderr and "Traceback" not in stderr
    assert json.loads(stdout)["status"] == "aborted"
    assert not out.exists() or not any(out.iterdir())


def test_sigkill_loses_at_most_the_chunks_not_yet_written(tmp_path):
    proc = start(tmp_path)
    run = wait_for_parts(tmp_path, 35, proc)  # 70 s of the 140 s on disk
    proc.kill()
    proc.wait()
    assert json.loads((run / "metadata.json").read_text())["status"] == "running"
    table = pq.read_table(run / "samples.parquet")  # the dataset, hidden .partial files skipped
    t = table.column(names.TIME).to_numpy()
    assert_contiguous_from_zero(t)
    assert t[-1] >= 66.0
    logged = [
        m.log_time for _, c, m in read_messages(run / "log.mcap") if c.topic == "/eleg/joints"
    ]
    assert len(logged) >= 6_600  # the log's 100 Hz: every 10th tick
    assert (logged[-1] - logged[0]) / 1e9 >= 66.0 - 1e-3


def peak_rss_mib(args: list[str]) -> float:
    """Peak RSS of one child process (MiB), as getrusage reports it after it exits."""
    code = (
        "import resource, subprocess, sys; subprocess.run(sys.argv[1:], check=True, "
        "capture_output=True); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)"
    )
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return int(out.stdout) / 1024


@pytest.mark.slow
def test_memory_is_flat_in_the_length_of_the_run(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from profiles import repeated_profile

    profile = Path(__file__).resolve().parents[1] / "configs" / "profiles" / "eleg140.toml"
    long = repeated_profile(profile, 10, tmp_path / "eleg1400.toml")
    base = [ELEG, "simulate", "--config", "mono", "--out", str(tmp_path), "--json"]
    short_rss = peak_rss_mib(base)
    long_rss = peak_rss_mib([*base, "--profile", str(long)])
    assert long_rss <= 1.5 * short_rss, (short_rss, long_rss)


def catches(pid: int, signum: int) -> bool:
    """Whether process `pid` has a handler for `signum` (its SigCgt mask in /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def signal_state(pid: int) -> tuple[str, int] | None:
    """Process `pid`'s state letter and SigCgt mask, None once it is gone."""
    try:
        fields = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").open())
    except (FileNotFoundError, ProcessLookupError):
        return None
    return fields["State"].split()[0], int(fields["SigCgt"], 16)


def test_from_its_first_handler_to_its_exit_eleg_never_leaves_sigterm_to_the_default(tmp_path):
    """Watched through /proc tens of thousands of times over a whole `simulate`: once eleg
    handles SIGTERM it never stops handling it, so no signal can kill it by default. There
    were two gaps: click parsing the command line between the start-up handlers and the
    command's (1.5 ms), and the interpreter's teardown after the command (about 200 ms)."""
    proc = subprocess.Popen(
        [ELEG, "simulate", "--config", "mono", "--duration", "0.5", "--out", str(tmp_path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    handled, polls = [], 0
    while (state := signal_state(proc.pid)) is not None and state[0] != "Z":
        polls += 1
        now = bool(state[1] >> (signal.SIGTERM - 1) & 1)
        if not handled or handled[-1] != now:
            handled.append(now)
    assert proc.wait(timeout=60) == 0
    assert handled in ([False, True], [True]), (handled, polls)


def test_the_exit_without_teardown_waits_for_threads_and_ends_idle_thread_pools():
    """As the interpreter's own exit: a thread still running is waited for, and a pool's idle
    worker (Dask's and asyncio's executors) is told to end instead of holding the exit."""
    probe = (
        "import threading, time\n"
        "from concurrent.futures import ThreadPoolExecutor\n"
        "from eleg_cli.cli.entry import exit_without_teardown\n"
        "ThreadPoolExecutor(1).submit(lambda: 1).result()\n"
        "threading.Thread(target=lambda: (time.sleep(0.3), print('joined', flush=True))).start()\n"
        "exit_without_teardown(3)\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert (done.returncode, done.stdout, done.stderr) == (3, "joined\n", "")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_during_start_up_is_one_line_and_128_plus_its_number(tmp_path, signum):
    """At every moment of start-up (imports, config, compile, the run): never a traceback,
    never a death by the signal; exit 130 (SIGINT) or 143 (SIGTERM). Timed from eleg's first
    act, which is to handle them: before it, the interpreter is still starting (and importing
    the package, a few ms), which a fixed delay after the process starts cannot tell apart on
    a loaded machine (a CI run sent one at 0.1 s, into the interpreter's imports)."""
    for delay_s in (0.0, 0.1, 0.25):  # then the imports of NumPy, SciPy, numba, click, ...
        out = tmp_path / f"runs-{delay_s}"
        proc = subprocess.Popen(
            [ELEG, "simulate", "--config", "mono", "--duration", "1", "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # eleg handles both at once; Python catches SIGINT itself from its first instant
        handled = lambda pid=proc.pid: catches(pid, signal.SIGTERM)  # noqa: E731
        wait_until(handled, proc, "signal handlers", timeout_s=30)
        time.sleep(delay_s)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode in (128 + signum, 0), (delay_s, proc.returncode, err)
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, (delay_s, err)


def test_every_command_that_handles_the_signals_itself_has_them_handed_over_at_start_up():
    """The executable keeps its start-up handlers for exactly the commands that install their
    own (`signal_stop`); the others clean up after Python's KeyboardInterrupt."""
    import inspect

    from eleg_cli.cli import entry
    from eleg_cli.cli.main import cli

    for name, command in cli.commands.items():
        handles = "signal_stop(" in inspect.getsource(inspect.unwrap(command.callback))
        assert handles == (name in entry.TAKE_SIGNALS), name


def test_a_signal_while_a_run_directory_is_set_up_removes_it_and_says_nothing_was_written(
    tmp_path,
):
    """Between the directory's creation and the run's start (configs, URDF, recorder), a
    signal ends the command at once: the directory, which holds no sample, goes too."""
    from eleg_cli.pipelines.recording import RunSettings
    from eleg_cli.pipelines.simulate import run_simulation
    from eleg_cli.stop import StopRequest

    class Watching(StopRequest):
        def __init__(self):
            super().__init__()
            self.calls = []

        def setting_up(self, run_dir):
            self.calls.append(run_dir)

    stop = Watching()
    config, profile = config_and_profile("mono")
    at_start = []
    settings = RunSettings(
        tmp_path, ["test"], 0.01, stop=stop, on_start=lambda run, n: at_start.append(stop.calls[:])
    )
    outcome = run_simulation(config, profile, settings)
    assert at_start == [[outcome.run.path, None]]  # set up under watch, cleared before it starts

    doomed = tmp_path / "being-set-up"
    probe = (
        "import os, pathlib, signal\n"
        "from eleg_cli.cli.signals import signal_stop\n"
        "with signal_stop() as stop:\n"
        f"    stop.setting_up(pathlib.Path({str(doomed)!r}))\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    signal.pause()\n"
    )
    doomed.mkdir()
    (doomed / "metadata.json").write_text("{}")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert done.returncode == 128 + signal.SIGTERM, done.stderr
    assert "nothing was written" in done.stderr and not doomed.exists()
