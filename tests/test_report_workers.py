"""`eleg report` saves its figures on worker processes while it draws the next ones
(report/output.FigureSaver): the files are those one process writes, a worker's error is the
command's, and Ctrl-C or a kill of the command leaves no worker and no half-written report."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from conftest import children, wait_until, wait_until_gone

from eleg_cli.report import figures  # noqa: F401 - the report's style, as a worker has it
from eleg_cli.report.output import FigureSaver, save_figure

ELEG = str(Path(sys.executable).with_name("eleg"))


def a_figure():
    fig, ax = plt.subplots(figsize=(3.5, 2.0), layout="constrained")
    ax.plot([0, 1, 2], [0, 1, 4], label="knee τ_SEA")
    ax.set_title("$\\frac{a}$ is text")  # a user's label: never mathtext
    ax.legend()
    return fig


def test_a_figure_saved_by_a_worker_is_the_one_saved_here(tmp_path):
    here, there = tmp_path / "here", tmp_path / "workers"
    save_figure(a_figure(), here, "f")
    with FigureSaver(there, workers=2) as saver:
        assert saver.save(a_figure(), "f") == ["f.png", "f.svg", "f.pdf"]
        saver.wait()
    assert (there / "f.png").read_bytes() == (here / "f.png").read_bytes()
    svg = (there / "f.svg").read_text()
    assert "knee τ_SEA" in svg and "$\\frac{a}$ is text" in svg  # text kept as text
    assert (there / "f.pdf").read_bytes().startswith(b"%PDF")


def test_a_figure_that_cannot_be_pickled_is_saved_by_the_command_itself(tmp_path):
    fig = a_figure()
    fig.axes[0].unpicklable = lambda: None  # e.g. a callback a figure keeps
    with FigureSaver(tmp_path, workers=2) as saver:
        saver.save(fig, "f")
        saver.wait()
    assert (tmp_path / "f.png").read_bytes().startswith(b"\x89PNG")
    assert {p.name for p in tmp_path.iterdir()} == {"f.png", "f.svg", "f.pdf"}


def test_a_worker_that_cannot_write_raises_its_oserror_and_recreates_nothing(tmp_path):
    directory = tmp_path / "figures"
    with FigureSaver(directory, workers=2) as saver:
        directory.rmdir()  # as a report's staging directory removed under it
        saver.save(a_figure(), "f")
        with pytest.raises(FileNotFoundError):
            saver.wait()
    assert not directory.exists()


@pytest.fixture(scope="module")
def bi_run(tmp_path_factory) -> str:
    """A short bi run: its report has seven figures, seconds of work for the workers."""
    out = tmp_path_factory.mktemp("runs")
    done = subprocess.run(
        [ELEG, "simulate", "--config", "bi", "--duration", "2", "--out", out, "--json"],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(done.stdout)["run_dir"]


def default_sigint() -> None:
    """Ctrl-C as a terminal's foreground command has it: a test runner's worker may ignore
    SIGINT, and a child inherits that (then Python installs no KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def report_once_saving(run: str, out: Path) -> tuple[subprocess.Popen, set[int]]:
    """`eleg report` started in a session of its own, returned once a worker has written a
    figure (more are still to come), with its child processes then."""
    proc = subprocess.Popen(
        [ELEG, "report", run, "--out", out],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=default_sigint,
    )
    figure = f".{out.name}.*.partial/figures/*.png"
    wait_until(lambda: any(out.parent.glob(figure)), proc, "a figure was written")
    return proc, children(proc.pid)


def test_ctrl_c_ends_the_report_and_its_workers_and_leaves_nothing(bi_run, tmp_path):
    out = tmp_path / "report"
    proc, workers = report_once_saving(bi_run, out)
    assert len(workers) >= 2, workers  # the pool's workers (and its resource tracker)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and err.strip() == "Aborted!", err  # click's convention
    assert wait_until_gone(workers) == set()
    assert list(tmp_path.iterdir()) == []  # neither the report nor its staging directory


def test_a_killed_report_takes_its_workers_with_it(bi_run, tmp_path):
    proc, workers = report_once_saving(bi_run, tmp_path / "report")
    proc.kill()
    proc.wait(timeout=60)
    assert wait_until_gone(workers) == set()
    assert not (tmp_path / "report").exists()  # what was written stays hidden (.partial)
