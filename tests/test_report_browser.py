"""The HTML report in a real browser: headless Chromium (the distribution's, driven by
Playwright) loads it, every figure renders, every SVG link resolves, the console stays clean.
Skips, saying why, where Playwright or Chromium is not installed."""

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from eleg_cli.cli.main import cli

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# the machine has no network: keep Chromium from trying (and failing loudly) to reach any
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("browser")
    runs = []
    for name in ("sea", "bi"):
        result = CliRunner().invoke(
            cli,
            ["simulate", "--config", name, "--duration", "1", "--json", "--out", str(tmp / "runs")],
        )
        assert result.exit_code == 0, result.output
        runs.append(json.loads(result.output)["run_dir"])
    result = CliRunner().invoke(cli, ["report", *runs, "--out", str(tmp / "report")])
    assert result.exit_code == 0, result.output
    return tmp / "report" / "report.html"


def test_every_figure_renders_in_chromium_and_the_console_is_clean(report, tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    if CHROMIUM is None:
        pytest.skip("no Chromium on this machine (Debian: apt-get install chromium)")
    problems: list[str] = []
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.goto(report.as_uri(), wait_until="load")
        images = page.eval_on_selector_all(
            "figure img", "els => els.map(e => [e.complete, e.naturalWidth, e.naturalHeight])"
        )
        links = page.eval_on_selector_all("figure a", "els => els.map(e => e.href)")
        headings = page.eval_on_selector_all("h2", "els => els.map(e => e.textContent)")
        page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        browser.close()
    assert problems == []
    assert len(images) >= 6
    assert all(done and w > 300 and h > 100 for done, w, h in images), images
    assert len(links) == len(images)
    for href in links:  # the SVGs beside the page
        assert Path(href.removeprefix("file://")).is_file(), href
    assert {"Energy summary", "Provenance"} <= set(headings)
    assert (tmp_path / "report.png").stat().st_size > 50_000
