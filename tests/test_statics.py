"""Standing still: the leg rests on its contacts, the joints carry gravity, the CoP is static."""

import numpy as np
import pytest
from conftest import DATA, simulate

from eleg_cli import names
from eleg_cli.model.leg import gravity_force

JOINT = list(names.JOINTS)


@pytest.fixture(scope="module")
def standing_sea():
    return simulate("sea", profile=DATA / "stand.toml")


def test_initial_state_is_at_rest(standing_sea):
    _, result, df = standing_sea
    assert result.completed
    q = df[[f"q_{j}_rad" for j in JOINT]].to_numpy()
    assert np.abs(q - q[0]).max() < 1e-5  # nothing moves
    assert np.abs(df["base_vy_mps"]).max() < 1e-4
    assert df["power_positive_W"].max() < 1.1 * df["power_positive_W"].iloc[0] + 1e-3  # no spike


def test_joint_torques_equal_minus_gravity_within_the_pd_error(standing_sea):
    sim, _, df = standing_sea
    lp = sim.backend.lp
    kp, kd = 500.0, 60.0
    for _, row in df.iloc[::250].iterrows():
        q = row[["base_x_m", "base_y_m", "base_pitch_rad"] + [f"q_{j}_rad" for j in JOINT]]
        G = gravity_force(q.to_numpy(dtype=float), lp)[3:]
        tau = row[[f"tau_net_{j}_Nm" for j in JOINT]].to_numpy(dtype=float)
        err = row[[f"q_ref_{j}_rad" for j in JOINT]].to_numpy(dtype=float) - q.to_numpy()[3:]
        derr = -row[[f"qd_{j}_radps" for j in JOINT]].to_numpy(dtype=float)
        bound = kp * np.abs(err) + kd * np.abs(derr) + 1e-3
        assert np.all(np.abs(tau + G) <= bound)
        assert abs(G[1]) > 10  # the knee really carries load


def test_static_cop_formula_agrees_with_contact_forces(standing_sea):
    sim, _, df = standing_sea
    lp = sim.backend.lp
    row = df.iloc[-1]
    q = row[["base_x_m", "base_y_m", "base_pitch_rad"] + [f"q_{j}_rad" for j in JOINT]]
    q = q.to_numpy(dtype=float)
    G = gravity_force(q, lp)
    Fy = row["grf_heel_y_N"] + row["grf_toe_y_N"]
    assert Fy == pytest.approx(lp.masses.sum() * lp.g, rel=1e-4)
    cop_formula = -G[3] / Fy + q[0] - lp.r1
    # the formula leaves out the foot's own weight acting r1 ahead of the ankle
    foot_moment_shift = lp.masses[0] * lp.g * lp.r1 / Fy
    assert row["cop_x_m"] == pytest.approx(cop_formula + foot_moment_shift, abs=2e-4)
    assert q[0] - lp.r_heel < row["cop_x_m"] < q[0] + lp.r_toe


@pytest.mark.parametrize("name", ["mono", "bi"])
def test_tendons_carry_gravity_at_rest(name):
    _, result, df = simulate(name, profile=DATA / "stand.toml")
    assert result.completed
    knee_esb = df[names.tau_esb_total("knee")].iloc[-1]
    knee_net = df["tau_net_knee_Nm"].iloc[-1]
    assert knee_esb == pytest.approx(knee_net, rel=0.02)
    assert abs(df["tau_pb_knee_Nm"]).max() < 1.0
