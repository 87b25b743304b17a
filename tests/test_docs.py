"""The project's own documentation: a short README whose links resolve, pages that never point
outside the repository, a config reference that covers every key, and a site that builds with
warnings as errors."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from eleg_cli.config.loader import shipped_config_dir
from eleg_cli.config.reference import config_keys, hardware_keys

REPO = Path(__file__).resolve().parents[1]
PAGES = sorted((REPO / "docs").glob("*.md"))


def test_the_readme_is_short_and_its_links_resolve():
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", readme):
        if not target.startswith("http"):
            assert (REPO / target).exists(), target
    assert "make demo" in readme and "make test" in readme


@pytest.mark.parametrize("page", [REPO / "README.md", *PAGES], ids=lambda p: p.name)
def test_no_page_points_outside_the_repository(page):
    text = page.read_text()
    assert "../shared" not in text and "MODEL.md" not in text and "ARCHITECTURE.md" not in text


@pytest.mark.parametrize("keys", [config_keys, hardware_keys])
def test_every_config_key_has_its_type_shipped_value_and_meaning(keys):
    found = keys(shipped_config_dir())
    assert len(found) > 40
    assert not [k.key for k in found if not k.meaning], "keys without a meaning"
    assert not [k.key for k in found if not k.type]
    by_key = {k.key: k for k in found}
    if keys is config_keys:
        gain = by_key["control.pretension.gain"]
        assert gain.shipped == "3e-07" and "≥ 0" in gain.allowed
        assert by_key["simulation.control_period_s"].unit == "s"
        assert "esb.<ankle|knee>.stiffness_N_per_m" in by_key
    else:
        assert by_key["safety.stop_ramp_s"].allowed == "> 0, ≤ 10"


@pytest.mark.skipif(
    importlib.util.find_spec("mkdocs") is None, reason="mkdocs is not installed (make docs)"
)
def test_the_site_builds_with_warnings_as_errors(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-d", str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, env={"NO_MKDOCS_2_WARNING": "1",
                                                       "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    reference = (tmp_path / "configs" / "index.html").read_text()
    assert "control.pretension.gain" in reference and "safety.stop_ramp_s" in reference
    commands = (tmp_path / "commands" / "index.html").read_text()
    assert "--log-rate" in commands and "run-hardware" in commands  # from click itself


def test_the_column_table_lists_every_column_a_run_records():
    from eleg_cli import names
    from eleg_cli.store.columns_reference import samples_columns_table

    table = samples_columns_table()
    for column in {*names.columns(("ankle", "knee")), *names.columns(("ankle", "knee"), False)}:
        assert f"| `{column}` |" in table, column
