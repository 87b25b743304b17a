"""`eleg --help` and `eleg --version` import no numerical stack: each command imports its
pipeline when it runs (a fresh interpreter, as a user's shell starts one)."""

import json
import subprocess
import sys

import pytest

HEAVY = ("numpy", "pandas", "scipy", "matplotlib", "numba", "pyarrow", "mcap", "can", "canopen")


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["simulate", "--help"]])
def test_help_and_version_load_no_numerical_package(args):
    probe = (
        "import sys, json\n"
        "from eleg_cli.cli.main import cli\n"
        f"try:\n    cli.main({args!r}, prog_name='eleg')\n"
        "except SystemExit:\n    pass\n"
        f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []


def test_a_simulation_imports_neither_pandas_nor_matplotlib(tmp_path):
    """A run writes its samples through pyarrow alone: pandas (0.2 s) and matplotlib are for
    what reads runs (analyze, report)."""
    probe = (
        "import sys, json\n"
        "from eleg_cli.cli.main import cli\n"
        "args = ['simulate', '--config', 'sea', '--duration', '0.5', '--out', sys.argv[1]]\n"
        "try:\n    cli.main(args, prog_name='eleg')\n"
        "except SystemExit as e:\n    assert not e.code, e.code\n"
        "print(json.dumps([m for m in ('pandas', 'matplotlib') if m in sys.modules]))\n"
    )
    cmd = [sys.executable, "-c", probe, str(tmp_path)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
    assert len(list(tmp_path.glob("*_sea_sim/samples.parquet/part-*.parquet"))) == 1
