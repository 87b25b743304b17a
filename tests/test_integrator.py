"""The 1 ms semi-implicit Euler step against the fine-step RK4 reference (MODEL.md 7)."""

import pytest
from conftest import simulate

from eleg_cli.analysis.summary import run_summary

REFERENCE = ["simulation.integrator=rk4", "simulation.substeps=10"]  # RK4 at 0.1 ms


def _energy_error(name, duration_s):
    fast = run_summary(simulate(name, duration_s)[2])["energy_consumed_J"]
    ref = run_summary(simulate(name, duration_s, REFERENCE)[2])["energy_consumed_J"]
    return abs(fast - ref) / ref


@pytest.mark.parametrize("name", ["sea", "bi"])
def test_semi_implicit_matches_rk4_reference_over_the_first_squat(name):
    # 0–20 s: stand, move to half squat, hold, move to deep squat
    assert _energy_error(name, 20.0) < 0.005


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sea", "mono", "bi"])
def test_semi_implicit_matches_rk4_reference_over_140_s(name):
    assert _energy_error(name, None) < 0.005
