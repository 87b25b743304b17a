"""Writing figures (PNG + SVG + PDF) and the self-contained HTML report."""

import base64
import html
import io
import multiprocessing
import os
import pickle
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from eleg_cli.child_process import die_with_parent  # noqa: E402
from eleg_cli.store.layout import write_atomic  # noqa: E402

PNG_DPI = 300  # print resolution at the size the figure is drawn (3.5 or 7.2 in wide)
FORMATS = ("png", "svg", "pdf")
MAX_WORKERS = 4  # processes saving figures: one per core, at most this many


def save_figure(fig, directory: Path, stem: str) -> list[str]:
    """Write PNG (300 dpi), SVG (text as text) and PDF; returns the file names."""
    directory.mkdir(parents=True, exist_ok=True)
    return _write_formats(fig, directory, stem)


def _write_formats(fig, directory: Path, stem: str) -> list[str]:
    """`save_figure` into a directory that exists (it is never created here: a worker of
    `FigureSaver` must not bring back a report directory that was removed)."""
    for ext in FORMATS:
        image = io.BytesIO()  # drawn whole first: a file that exists is complete
        fig.savefig(image, format=ext, dpi=PNG_DPI)
        write_atomic(directory / f"{stem}.{ext}", image.getvalue())
        fig.set_layout_engine("none")  # laid out once: the same layout in every format
    plt.close(fig)
    return [f"{stem}.{ext}" for ext in FORMATS]


class FigureSaver:
    """`save_figure` on worker processes, one per core, while the caller draws the next
    figure: rendering three formats at 300 dpi is most of a report's time, and one figure's
    rendering does not depend on another's. A figure travels pickled (matplotlib's own
    format for that; the PNG is the same to the byte). `wait` raises the first error of a
    worker (a full disk: the OSError itself); leaving the block waits for the workers, so that
    nothing is written into the directory after it."""

    def __init__(self, directory: Path, workers: int | None = None):
        self.directory = directory
        directory.mkdir(parents=True, exist_ok=True)
        workers = workers or min(usable_cores(), MAX_WORKERS)
        self._pool = None
        if workers > 1:
            spawn = multiprocessing.get_context("spawn")  # no fork of a threaded process
            self._pool = ProcessPoolExecutor(
                workers, spawn, initializer=_start_worker, initargs=(os.getpid(),)
            )
            for _ in range(workers):  # started now: their imports overlap the caller's work
                self._pool.submit(int)
        self._pending: list[Future] = []

    def save(self, fig, stem: str) -> list[str]:
        """Queue `fig` for writing as `stem`.png|svg|pdf; returns the file names."""
        try:
            blob = pickle.dumps(fig) if self._pool is not None else None
        except Exception:  # noqa: BLE001 - an artist that cannot travel: saved here instead
            blob = None
        if blob is None:
            return _write_formats(fig, self.directory, stem)
        plt.close(fig)
        self._pending.append(self._pool.submit(_save_pickled, blob, self.directory, stem))
        return [f"{stem}.{ext}" for ext in FORMATS]

    def wait(self) -> None:
        """Every figure queued is written; the first error of a worker is raised."""
        for future in self._pending:
            future.result()

    def __enter__(self) -> "FigureSaver":
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


def usable_cores() -> int:
    """The cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _start_worker(command_pid: int) -> None:
    """A worker of `FigureSaver`: it dies with the command (a pool's worker would otherwise
    wait for work forever) and draws in the report's style."""
    die_with_parent(command_pid)
    from eleg_cli.report import figures  # noqa: F401 - its rcParams: fonts, sizes, SVG text


def _save_pickled(blob: bytes, directory: Path, stem: str) -> list[str]:
    return _write_formats(pickle.loads(blob), directory, stem)


@dataclass
class Figure:
    stem: str  # file name without extension, in figures/
    caption: str


@dataclass
class Section:
    heading: str
    text: str = ""
    figures: tuple[Figure, ...] = ()
    table: pd.DataFrame | None = None
    extra_table: pd.DataFrame | None = None


def _cell(value):
    """A table cell as the report shows it: floats to two decimals (three significant digits
    when that would hide them: a gain of 3e-7), n/a for a missing one."""
    if value is None or (isinstance(value, float) and value != value):
        return "n/a"
    if isinstance(value, float):
        return f"{value:.2f}" if value == 0 or 0.01 <= abs(value) < 1e6 else f"{value:.3g}"
    return value


def render_html(title: str, sections: list[Section], figure_dir: Path) -> str:
    """One HTML page with every PNG embedded (and links to the SVGs beside it)."""
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1400px;margin:2em auto;padding:0 1em}"
        "img{max-width:100%}table{border-collapse:collapse;font-size:0.9em}"
        "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}"
        "figure{margin:1.5em 0}figcaption{color:#444}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for s in sections:
        parts.append(f"<h2>{html.escape(s.heading)}</h2>")
        if s.text:
            parts.append(f"<p>{html.escape(s.text)}</p>")
        for table in (s.table, s.extra_table):
            if table is not None:  # to_html escapes every cell and label
                parts.append(table.map(_cell).to_html())
        for f in s.figures:
            png = base64.b64encode((figure_dir / f"{f.stem}.png").read_bytes()).decode()
            stem = html.escape(f.stem)  # stems carry run names: never raw into an attribute
            href = html.escape(quote(f"figures/{f.stem}.svg"))
            parts.append(
                f"<figure id='{stem}'><img alt='{html.escape(f.caption)}' "
                f"src='data:image/png;base64,{png}'><figcaption>{html.escape(f.caption)} "
                f"(<a href='{href}'>SVG</a>)</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts)
