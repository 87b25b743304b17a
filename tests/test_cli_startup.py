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


def test_a_first_run_on_a_cold_kernel_cache_says_it_is_compiling(tmp_path):
    """Before the imports and the compile (5 to 30 s), so a first run does not look
    like a hang; `--help` never says it."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    eleg = str(Path(sys.executable).with_name("eleg"))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path / "cache")  # empty: nothing compiled yet
    args = ["simulate", "--config", "mono", "--duration", "0.01", "--out", str(tmp_path)]
    helped = subprocess.run([eleg, "simulate", "--help"], env=env, capture_output=True, text=True)
    assert "compiling" not in helped.stderr
    proc = subprocess.Popen([eleg, *args], env=env, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stderr.readline()
    finally:
        proc.kill()
        proc.communicate()
    assert first.startswith("eleg: compiling the model for this machine, once"), first


@pytest.mark.parametrize(
    ("integrator", "used", "unused"),
    [("semi-implicit-euler", "semi_implicit", "rk4"), ("rk4", "rk4", "semi_implicit")],
)
def test_an_emulated_plant_compiles_only_the_integrator_it_uses(integrator, used, unused):
    """The emulator steps its plant from Python once per period: it compiles that integrator's
    kernel alone (both, behind one branch, made an emulator's first start 21 s, not 8)."""
    probe = (
        "import json\n"
        "from eleg_cli.config.loader import load_config\n"
        "from eleg_cli.model import plant\n"
        "from eleg_cli.sim.backend import SimBackend\n"
        f"config, _ = load_config('mono', ['simulation.integrator={integrator}'])\n"
        "SimBackend(config, (0.0, 0.3, -0.3)).warm_up()\n"
        "print(json.dumps({n: len(getattr(plant, n).signatures) for n in\n"
        "    ('advance_semi_implicit', 'step_semi_implicit', 'advance_rk4', 'step_rk4')}))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled[f"advance_{unused}"] == compiled[f"step_{unused}"] == 0, compiled
    assert compiled[f"advance_{used}"] == 1, compiled


@pytest.mark.slow
def test_a_first_run_compiles_only_the_kernels_it_runs(tmp_path):
    """On an empty cache `simulate` compiles its one integrator's fused loop and what it calls:
    not RK4's, nor the rest state's kernels, which it interprets (issue 27). Its step compiled
    in a child process (kernel_cache.compile_aside), it computes what the next, warm run does,
    to the bit."""
    import os
    from pathlib import Path

    kernels = tmp_path / "kernels"
    env = {**os.environ, "NUMBA_CACHE_DIR": str(kernels)}
    eleg = str(Path(sys.executable).with_name("eleg"))
    args = ["simulate", "--config", "mono", "--duration", "1", "--out", str(tmp_path), "--json"]
    cold, warm = (
        json.loads(subprocess.run([eleg, *args], env=env, capture_output=True, check=True).stdout)
        for _ in range(2)
    )
    assert cold["energy_consumed_J"] == warm["energy_consumed_J"] > 0
    assert cold["energy_consumed_by_motor_J"] == warm["energy_consumed_by_motor_J"]
    compiled = {p.name.split("-")[0] for p in kernels.rglob("*.nbi")}
    assert "backend.run_ticks" in compiled, compiled
    assert "plant.step_semi_implicit" in compiled, compiled
    assert not [name for name in compiled if "rk4" in name], compiled
    rest_state = {"leg.gravity_force", "leg.link_chain", "leg.contact_points", "plant.split_state"}
    assert not compiled & rest_state, compiled
