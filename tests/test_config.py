"""Configs: the shipped parameter sets carry MODEL.md's values; extends and --set behave."""

import math
import os

import pytest
from click.testing import CliRunner
from conftest import CONFIGS

from eleg_cli.cli.main import cli
from eleg_cli.config.loader import apply_overrides, deep_merge, load_config, parse_override
from eleg_cli.errors import ConfigError


@pytest.mark.parametrize(
    "name, m2, m3", [("sea", 3.080, 2.791), ("mono", 3.912, 3.600), ("bi", 3.196, 4.237)]
)
def test_shipped_configs_carry_the_design_masses(name, m2, m3):
    config, _ = load_config(name)
    assert config.leg.shank.mass_kg == m2 and config.leg.thigh.mass_kg == m3
    assert config.leg.trunk.mass_kg == 20.0
    assert config.control.pretension.gain == 3e-7


def test_esb_design_values_and_topologies():
    mono, _ = load_config("mono")
    bi, _ = load_config("bi")
    sea, _ = load_config("sea")
    assert sea.esb == {}
    assert mono.esb["ankle"].topology_m_per_rad == (-0.07, 0.0, 0.0)
    assert mono.esb["ankle"].stiffness_N_per_m == 5900
    assert bi.esb["ankle"].topology_m_per_rad == (-0.07, -0.035207, 0.0)
    assert bi.esb["ankle"].stiffness_N_per_m == 32000
    assert bi.esb["ankle"].pretension_range_m == (-0.024, 0.044)
    assert mono.esb["knee"] == bi.esb["knee"]  # one preset, shared
    assert math.isclose(mono.esb_motor.ratio_rad_per_m, 66601.76, rel_tol=1e-6)


def test_deep_merge_and_overrides():
    merged = deep_merge({"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"b": 5}})
    assert merged == {"a": {"b": 5, "c": 2}, "d": 3}
    assert parse_override("x.y=[1, 2]") == (["x", "y"], [1, 2])
    assert parse_override("x=text") == (["x"], "text")
    assert apply_overrides({"a": {"b": 1}}, ["a.b=2.5"]) == {"a": {"b": 2.5}}
    with pytest.raises(ConfigError, match="is a value"):
        apply_overrides({"a": 1}, ["a.b=2"])


@pytest.mark.parametrize("name", CONFIGS)
def test_every_shipped_config_validates(name):
    config, path = load_config(name)
    assert config.name == name and path.name == f"{name}.toml"


def test_extends_cycle_is_refused(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_config(str(tmp_path / "a.toml"))


def _abuse(tmp_path, kind):
    """Arguments of an `eleg` command for one kind of abusive input, made in tmp_path."""
    if kind == "fifo":
        fifo = tmp_path / "esb.toml"
        os.mkfifo(fifo)
        return ["simulate", "--config", "mono", "--esb", str(fifo)]
    if kind == "huge hold":
        profile = tmp_path / "forever.toml"
        profile.write_text(
            'name = "forever"\nstart = "stand"\n[poses]\nstand = [0.010, 0.650]\n'
            '[[segments]]\nkind = "hold"\nduration_s = 1e12\n'
        )
        return ["simulate", "--config", "mono", "--profile", str(profile)]
    if kind in ("bad esb", "empty esb"):
        esb = tmp_path / "esb.toml"
        esb.write_text('[esb.knee]\nstiffness_N_per_m = "x"\n' if kind == "bad esb" else "[esb]\n")
        return ["simulate", "--config", "mono", "--esb", str(esb)]
    if kind == "not utf-8":
        bad = tmp_path / "bad.toml"
        bad.write_bytes(b"\xff\xfe name = 1")
        return ["simulate", "--config", str(bad)]
    return {
        "tiny period": [
            "simulate",
            "--config",
            "mono",
            "--set",
            "simulation.control_period_s=1e-9",
        ],
        "denormal period": [
            "simulate",
            "--config",
            "mono",
            "--set",
            "simulation.control_period_s=1e-320",
        ],
        "infinite damping": [
            "simulate",
            "--config",
            "mono",
            "--set",
            "leg.joint_damping_Nms_per_rad=inf",
        ],
        "nan weight": ["optimize", "--config", "mono", "--set", "optimize.grid_step_rad=nan"],
        "dev zero": ["simulate", "--config", "mono", "--esb", "/dev/zero"],
        "string number": [
            "simulate",
            "--config",
            "mono",
            "--set",
            'leg.joint_damping_Nms_per_rad="1.7"',
        ],
        "bool number": ["simulate", "--config", "mono", "--set", "simulation.substeps=true"],
        "slash name": ["simulate", "--config", "mono", "--set", 'name="a/b"'],
        "dotdot name": ["simulate", "--config", "mono", "--set", 'name="../x"'],
        "newline name": ["simulate", "--config", "mono", "--set", 'name="a\\nb"'],
        "long name": ["simulate", "--config", "mono", "--set", f'name="{"n" * 300}"'],
        "tex name": ["simulate", "--config", "mono", "--set", 'name="a$b^{c}"'],
        "fine grid": ["optimize", "--config", "mono", "--set", "optimize.grid_step_rad=0.0005"],
        "huge stiffness": [
            "optimize",
            "--config",
            "mono",
            "--set",
            "esb.knee.stiffness_N_per_m=4.8e78",
        ],
    }[kind]


@pytest.mark.parametrize(
    "kind, words",
    [
        ("tiny period", "simulation.control_period_s: Input should be greater than or equal"),
        ("denormal period", "simulation.control_period_s"),
        ("infinite damping", "leg.joint_damping_Nms_per_rad: Input should be a finite number"),
        ("nan weight", "optimize.grid_step_rad"),
        ("dev zero", "/dev/zero: is not a regular file"),
        ("fifo", "esb.toml: is not a regular file"),
        ("huge hold", "exceed simulation.max_ticks = 1e+08"),
        ("fine grid", "optimize.max_poses: a step of 0.0005 rad makes a"),
        ("huge stiffness", "config mono: the optimised design is not finite"),
        ("not utf-8", "bad.toml: is not UTF-8 text"),
        ("bad esb", "esb.toml: esb.knee.topology_m_per_rad: required key is missing"),
        ("empty esb", "esb.toml: esb: expected an [esb.<motor>] table"),
        ("string number", "joint_damping_Nms_per_rad: Input should be a valid number"),
        ("bool number", "simulation.substeps: Input should be a valid integer"),
        ("slash name", "name: Value error, expected a plain name"),
        ("dotdot name", "expected a plain name"),
        ("newline name", "expected a plain name"),
        ("long name", "expected a plain name"),
        ("tex name", "expected a plain name"),
    ],
)
def test_abusive_input_is_refused_in_one_line_before_anything_is_allocated(tmp_path, kind, words):
    """Each of these once hung, exhausted memory or raised a traceback (issue 9)."""
    args = _abuse(tmp_path, kind) + ["--out", str(tmp_path / "runs")]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 2, res.output
    assert words in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("out", ["/dev/null", "a-file/runs"])
def test_an_out_that_cannot_hold_runs_is_one_line(tmp_path, monkeypatch, out):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a-file").write_text("")
    res = CliRunner().invoke(cli, ["simulate", "--config", "mono", "--duration", "1", "--out", out])
    assert res.exit_code == 2 and f"--out {out}: cannot hold run directories" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
