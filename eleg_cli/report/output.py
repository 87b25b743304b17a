"""Writing figures (PNG + SVG) and the self-contained HTML report."""

import base64
import html
import io
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from eleg_cli.store.layout import write_atomic  # noqa: E402

PNG_DPI = 300  # print resolution at the size the figure is drawn (3.5 or 7.2 in wide)


def save_figure(fig, directory: Path, stem: str) -> list[str]:
    """Write PNG (300 dpi), SVG (text as text) and PDF; returns the file names."""
    directory.mkdir(parents=True, exist_ok=True)
    names = []
    for ext in ("png", "svg", "pdf"):
        image = io.BytesIO()  # drawn whole first: a file that exists is complete
        fig.savefig(image, format=ext, dpi=PNG_DPI)
        write_atomic(directory / f"{stem}.{ext}", image.getvalue())
        names.append(f"{stem}.{ext}")
        fig.set_layout_engine("none")  # laid out once: the same layout in every format
    plt.close(fig)
    return names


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
