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
