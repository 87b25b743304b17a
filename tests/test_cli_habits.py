"""Shell completion of names, and --label naming a run in analyze's tables and report's
figures (any characters: escaped in the HTML, never in a file name)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from eleg_cli.cli.main import cli

ELEG = str(Path(sys.executable).with_name("eleg"))


def complete(words: str) -> list[tuple[str, str]]:
    """What bash's completion gets from `eval "$(_ELEG_COMPLETE=bash_source eleg)"`."""
    env = {**os.environ, "COMP_WORDS": words, "COMP_CWORD": str(len(words.split()) - 1)}
    env["_ELEG_COMPLETE"] = "bash_complete"
    out = subprocess.run([ELEG], env=env, capture_output=True, text=True, check=True).stdout
    return [tuple(line.split(",", 1)) for line in out.splitlines()]


def test_bash_completes_commands_config_profile_and_hardware_names():
    assert ("plain", "sweep") in complete("eleg sw")
    assert ("plain", "mono") in complete("eleg simulate --config mo")
    assert ("plain", "sea") in complete("eleg sweep --config se")
    assert ("plain", "eleg140") in complete("eleg simulate --profile el")
    assert ("plain", "eleg-udp") in complete("eleg run-hardware --hardware eleg-u")
    assert ("plain", "base") not in complete("eleg simulate --config b")  # not a config to run
    source = subprocess.run(
        [ELEG], env={**os.environ, "_ELEG_COMPLETE": "bash_source"}, capture_output=True, text=True
    )
    assert "complete -o nosort -F _eleg_completion eleg" in source.stdout


@pytest.mark.parametrize("label", ["a\\nb", "x" * 81, "   "])
def test_a_bad_label_is_refused(tmp_path, label):
    label = label.replace("\\n", "\n")
    result = CliRunner().invoke(
        cli, ["simulate", "--duration", "0.1", "--label", label, "--out", str(tmp_path)]
    )
    assert result.exit_code == 2 and "--label" in result.output
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_labels_name_runs_in_tables_and_figures_and_are_escaped(tmp_path):
    labels = ["γ = 3e-7 <b>&'\"", "γ = 3e-7 / knee"]  # HTML specials and a path separator
    runs = []
    for label, gain in zip(labels, ("3e-7", "1e-6"), strict=True):
        result = CliRunner().invoke(
            cli,
            [
                "simulate",
                "--config",
                "mono",
                "--duration",
                "1",
                "--set",
                f"control.pretension.gain={gain}",
                "--label",
                label,
                "--json",
                "--out",
                str(tmp_path / "runs"),
            ],
        )
        assert result.exit_code == 0, result.output
        runs.append(json.loads(result.output)["run_dir"])
    result = CliRunner().invoke(cli, ["analyze", *runs, "--json"])
    assert result.exit_code == 0, result.output
    energy = pd.read_parquet(Path(runs[0]) / "analysis" / "energy.parquet")
    assert energy["run"].iloc[0] == labels[0]
    result = CliRunner().invoke(cli, ["report", *runs, "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    page = (tmp_path / "r" / "report.html").read_text()
    assert "γ = 3e-7 &lt;b&gt;&amp;" in page and "<b>&" not in page
    figures = list((tmp_path / "r" / "figures").iterdir())
    assert figures and all("/" not in f.name and "<" not in f.name for f in figures)
    assert (tmp_path / "r" / "figures").is_dir() and len(list(tmp_path.glob("r/*"))) == 2
