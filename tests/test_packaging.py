"""A non-editable install (what a sweep worker or a lab machine has) finds the shipped configs
as package data, from any working directory."""

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The project built as a wheel and installed (without dependencies) into a directory."""
    tmp = tmp_path_factory.mktemp("install")
    pip = [sys.executable, "-m", "pip", "-q"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", tmp / "wheel", REPO],
        check=True,
        capture_output=True,
    )
    wheel = next((tmp / "wheel").glob("eleg-*.whl"))
    subprocess.run(
        [*pip, "install", "--no-deps", "--target", tmp / "site", wheel],
        check=True,
        capture_output=True,
    )
    return tmp / "site"


def run_installed(site: Path, code: str, cwd: Path, timeout: float = 60):
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "HOME": str(cwd)}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_the_wheel_ships_the_configs_and_finds_them_from_anywhere(installed, tmp_path):
    code = (
        "import eleg_cli; from eleg_cli.config.loader import load_config, resolve_profile_path\n"
        "c, p = load_config('bi'); print(eleg_cli.__file__); print(p)\n"
        "print(resolve_profile_path(c, p, None)); print(c.leg.thigh.mass_kg)"
    )
    out = run_installed(installed, code, tmp_path)
    assert out.returncode == 0, out.stderr
    module, config, profile, mass = out.stdout.split()
    assert module.startswith(str(installed))  # the installed copy, not the source tree
    assert config == str(installed / "eleg_cli" / "configs" / "bi.toml")
    assert profile.endswith("eleg_cli/configs/profiles/eleg140.toml")
    assert float(mass) == pytest.approx(4.237)


def test_a_config_dir_of_your_own_comes_first(installed, tmp_path):
    mine = tmp_path / "lab-configs"
    mine.mkdir()
    (mine / "mono.toml").write_text('extends = "../elsewhere.toml"\n')
    code = "from eleg_cli.config import loader; print(loader.find_config('mono', ['lab-configs']))"
    out = run_installed(installed, code, tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "lab-configs/mono.toml"


@pytest.mark.slow
def test_eleg_simulate_runs_from_a_non_editable_install(installed, tmp_path):
    code = (
        "import sys; from eleg_cli.cli.main import cli; "
        "sys.argv = ['eleg', 'simulate', '--config', 'mono', '--duration', '1', '--json']; cli()"
    )
    out = run_installed(installed, code, tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    assert '"status": "completed"' in out.stdout


def test_eleg_config_path_names_directories_of_named_configs(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from eleg_cli.cli.main import cli

    lab = tmp_path / "lab"
    lab.mkdir()
    shipped = REPO / "configs" / "mono.toml"
    (lab / "heavy.toml").write_text(
        f'extends = "{shipped}"\nname = "heavy"\n[leg.trunk]\nmass_kg = 22.0\n'
    )
    monkeypatch.setenv("ELEG_CONFIG_PATH", f"{tmp_path / 'nowhere'}:{lab}")
    res = CliRunner().invoke(
        cli, ["simulate", "--config", "heavy", "--duration", "0.5", "--out", str(tmp_path / "r")]
    )
    assert res.exit_code == 0, res.output
    run = next((tmp_path / "r").iterdir())
    assert run.name.endswith("_heavy_sim") and "mass_kg = 22.0" in (run / "config.toml").read_text()
    res = CliRunner().invoke(cli, ["simulate", "--config", "light", "--out", str(tmp_path / "r")])
    assert res.exit_code == 2 and "heavy" in res.output  # the known names include the lab's


@pytest.mark.slow
def test_a_dask_worker_of_a_non_editable_install_runs_sweep_points(installed, tmp_path):
    """A scheduler and a worker started as on a cluster node, from the wheel (configs from
    package data, no source tree): the sweep's points run there and equal local results."""
    from distributed import Client

    from eleg_cli.pipelines import sweep as S
    from eleg_cli.pipelines.recording import RunSettings

    env = {"PYTHONPATH": str(installed), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    address_file = tmp_path / "scheduler.json"
    common = ["--scheduler-file", str(address_file), "--no-dashboard"]
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", "0", *common],
        env=env,
        cwd=tmp_path,
        stderr=subprocess.DEVNULL,
    )
    worker = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_worker", "--nthreads", "1", *common],
        env=env,
        cwd=tmp_path,
        stderr=subprocess.DEVNULL,
    )
    try:
        with Client(scheduler_file=str(address_file), timeout="60s") as client:
            client.wait_for_workers(1, timeout=60)
            where = client.run(lambda: __import__("eleg_cli").__file__)
            address = client.scheduler.address
        assert all(w.startswith(str(installed)) for w in where.values()), where
        plan = S.plan_sweep(["mono"], ["control.pretension.gain=[1e-7, 1e-6]"], [], duration_s=0.5)
        outcome = S.run_sweep(
            plan, RunSettings(tmp_path / "runs", ["test"]), S.SweepOptions(scheduler=address)
        )
        assert (outcome.status, outcome.completed) == ("completed", 2)
        rows = S.read_results(outcome.run.path).to_pandas().set_index("point")
        for p in plan.points:
            local = S.run_point(plan.config(p), plan.profiles["mono"], plan.duration_s)
            assert rows.loc[p.index, "energy_consumed_J"] == local["energy_consumed_J"]
            assert rows.loc[p.index, "worker"] in where
    finally:
        for proc in (worker, scheduler):
            proc.terminate()
            proc.wait(timeout=30)


def test_make_demo_installs_the_runtime_only_and_make_test_adds_the_dev_extra(tmp_path):
    """What each README command would install on a fresh machine (`make -n`: printed, not run)."""

    def planned(target: str) -> list[str]:
        make = ["make", "-n", "-C", str(REPO), target, f"VENV={tmp_path / 'venv'}"]
        out = subprocess.run(make, capture_output=True, text=True, check=True).stdout
        return [line for line in out.splitlines() if " pip install " in line]

    demo, test = planned("demo"), planned("test")
    assert demo and all("[dev" not in line for line in demo), demo
    assert any(line.endswith("install -q -e .") for line in demo), demo
    assert any("'.[dev]'" in line for line in test), test
