"""Controllers: the pretension gradient law, its clamps, and SEA torque tracking."""

import numpy as np
import pytest
from conftest import simulate

from eleg_cli import names
from eleg_cli.control.pretension import update_pretension


def _step(p, torque_err, q, T, k_hat, lo, hi):
    """One pretension update at γ = 3e-7, Ts = 1 ms, Δ_min = 1 mm, W = I."""
    update_pretension(
        p,
        np.asarray(torque_err, float),
        np.asarray(q, float),
        np.array([T]),
        np.array([k_hat]),
        np.ones(3),
        3e-7,
        1e-3,
        1e-3,
        np.array([lo]),
        np.array([hi]),
    )


def test_gradient_step_moves_pretension_against_the_pb_demand():
    p = np.array([0.02])
    # the knee needs more extension torque than the tendon gives: e < 0 → more pretension
    _step(p, [0.0, -10.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.06, 0.0], 8600.0, -0.02, 0.064)
    assert p[0] == pytest.approx(0.02 + 1e-3 * 3e-7 * 8600 * 0.06 * 10.0)


def test_pretension_is_clamped_taut_and_inside_its_range():
    T = [-0.07, 0.0, 0.0]
    q = [-0.3, 0.0, 0.0]  # t·q = 0.021: taut needs p ≥ −0.021 + Δ_min
    p = np.array([0.0])
    _step(p, [-1e9, 0.0, 0.0], q, T, 5900.0, -0.05, 0.05)  # a huge step towards slack
    assert p[0] == pytest.approx(-0.021 + 1e-3)
    _step(p, [1e9, 0.0, 0.0], q, T, 5900.0, -0.05, 0.05)  # and towards the range's end
    assert p[0] == pytest.approx(0.05)


@pytest.mark.parametrize("name", ["mono", "bi"])
def test_gradient_law_drives_the_mean_pb_torque_towards_zero(name):
    """Through stand → half squat → deep squat, the adapting ESBs leave less to the SEAs."""
    fixed = simulate(name, 25.0, ["control.pretension.gain=0"])[2]
    adapting = simulate(name, 25.0, ["control.pretension.gain=1e-6"])[2]
    late = fixed["t_s"] > 20.0  # holding the deep squat
    for joint in ("ankle", "knee"):
        col = names.tau_pb(joint)
        assert abs(adapting.loc[late, col].mean()) < 0.5 * abs(fixed.loc[late, col].mean()) + 0.2


def test_sea_tracks_the_torque_reference():
    """Within 0.6 N m RMS over 10 s of SEA-only (up to 70 N m at the knee): the knee, the most
    loaded, is at 0.51 N m with the shipped d_m = 0.01 s (0.47 with MODEL.md's 0.02 s, which
    a period of command delay makes unstable; README, Running on hardware), the others 0.27."""
    _, _, df = simulate("sea", 10.0)
    for j in names.JOINTS:
        err = df[names.tau_ref(j)] - df[names.tau_pb(j)]
        assert np.sqrt(np.mean(err**2)) < 0.6


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_any_non_finite_measurement_trips_not_finite(bad):
    """Every sensor array and the foot pitch: one NaN or inf anywhere is NOT_FINITE."""
    from eleg_cli.control.records import Measurements
    from eleg_cli.control.safety import FELL, NOT_FINITE, OK, SafetyLimits, measurement_fault

    limits = SafetyLimits(-np.ones(3), np.ones(3), -np.ones(2), np.ones(2))
    fine = Measurements(*(np.zeros(3),) * 4, *(np.zeros(2),) * 3, 0.0)
    assert measurement_fault(fine, limits) == (OK, -1)
    for field in range(7):
        for index in range(fine[field].shape[0]):
            arrays = [a.copy() for a in fine[:7]]
            arrays[field][index] = bad
            assert measurement_fault(Measurements(*arrays, 0.0), limits) == (NOT_FINITE, -1)
    assert measurement_fault(fine._replace(foot_pitch_rad=bad), limits) == (NOT_FINITE, -1)
    assert measurement_fault(fine._replace(foot_pitch_rad=2.0), limits) == (FELL, 2)
