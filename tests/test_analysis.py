"""Analysis tables on synthetic runs with known answers."""

import numpy as np
import pandas as pd
import pytest

from eleg_cli import names
from eleg_cli.analysis.energy import (
    MotorConstants,
    energy_balance,
    energy_row,
    five_second_averages,
    reductions,
)
from eleg_cli.analysis.power_flows import power_flow_table, tendon_power_flows
from eleg_cli.analysis.torques import torque_table

JOINTS = names.JOINTS


def synthetic(duration_s=20.0, ts=1e-3, power_W=(10.0, 4.0, 1.0)):
    """Samples of a leg whose PB motors draw constant power and whose joints swing."""
    t = np.arange(int(round(duration_s / ts))) * ts
    df = pd.DataFrame({"t_s": t})
    for j, p in zip(JOINTS, power_W, strict=True):
        df[f"power_pb_{j}_W"] = p
        df[f"i_pb_{j}_A"] = 2.0
        df[f"v_pb_{j}_V"] = p / 2.0
        df[f"thetad_m_{j}_radps"] = 0.1
        df[f"q_ref_{j}_rad"] = 0.1 * np.sin(t)
        df[f"q_{j}_rad"] = 0.1 * np.sin(t) - 0.001
        df[f"qd_{j}_radps"] = 0.1 * np.cos(t)
        for column in (names.tau_pb, names.tau_esb_total, names.tau_net):
            df[column(j)] = 0.0
    return df


def test_constant_power_gives_energy_power_times_time():
    df = synthetic(20.0)
    row = energy_row(df, (5.0, 15.0))
    assert row["energy_consumed_J"] == pytest.approx(15.0 * 20.0)
    assert row["energy_consumed_knee_pb_J"] == pytest.approx(4.0 * 20.0)
    assert row["energy_consumed_esb_J"] == 0.0
    assert row["peak_power_1s_W"] == pytest.approx(15.0)
    assert row["peak_power_5s_W"] == pytest.approx(15.0)
    assert row["mean_power_squat_W"] == pytest.approx(15.0)
    assert energy_row(df, (80.0, 120.0))["mean_power_squat_W"] is None  # not covered


def test_negative_power_is_not_consumed_but_counts_in_net_energy():
    df = synthetic(10.0, power_W=(-5.0, 5.0, 0.0))
    row = energy_row(df, (0.0, 10.0))
    assert row["energy_consumed_J"] == pytest.approx(50.0)
    assert row["energy_net_J"] == pytest.approx(0.0, abs=1e-9)


def test_reductions_against_the_baseline():
    rows = {
        "sea": {"energy_consumed_J": 200.0, "x": None},
        "mono": {"energy_consumed_J": 50.0, "x": 1.0},
    }
    red = reductions(rows, "sea")
    assert red["mono"]["energy_consumed_J"] == pytest.approx(0.75)
    assert red["sea"]["energy_consumed_J"] == 0.0
    assert red["mono"]["x"] is None


def test_five_second_averages_of_positive_power():
    df = synthetic(20.0)
    df.loc[df.t_s >= 10, "power_pb_ankle_W"] = -3.0  # regenerating: counts as 0
    avg = five_second_averages(df)
    assert list(avg["t_start_s"]) == [0.0, 5.0, 10.0, 15.0]
    assert avg["power_pb_ankle_W"].tolist() == pytest.approx([10, 10, 0, 0])
    assert avg["power_positive_W"].tolist() == pytest.approx([15, 15, 5, 5])


def test_the_last_partial_averaging_window_ends_with_the_run():
    avg = five_second_averages(synthetic(duration_s=8.0))
    assert avg["t_start_s"].tolist() == [0.0, 5.0]
    assert avg["t_end_s"].tolist() == pytest.approx([5.0, 8.0])


def test_a_tendon_that_only_transfers_power_does_no_net_work():
    df = synthetic(8 * np.pi)
    t = df["t_s"].to_numpy()
    # a biarticular tendon stretched by the knee and released by the ankle at the same rate
    df["qd_ankle_radps"] = np.cos(t)
    df["qd_knee_radps"] = np.cos(t)
    force = 100.0 + 10 * np.sin(t)
    df[names.tau_esb_on("ankle", "ankle")] = 0.05 * force
    df[names.tau_esb_on("ankle", "knee")] = -0.05 * force
    df[names.tau_esb_on("ankle", "hip")] = 0.0
    df["elong_ankle_m"] = 0.01
    tendons = {"ankle": ((-0.05, 0.05, 0.0), 20000.0)}
    table = power_flow_table(df, tendons).iloc[0]
    assert table.net_work_J == pytest.approx(0.0, abs=1e-9)
    assert table.moved_J > 10.0
    assert table.work_on_ankle_positive_J == pytest.approx(-table.work_on_knee_negative_J)
    series = tendon_power_flows(df, tendons)
    assert np.allclose(series["work_ankle_net_J"], 0.0, atol=1e-9)
    assert np.allclose(series["stored_ankle_J"], 0.5 * 20000 * 0.01**2)


def test_energy_balance_closes_for_a_consistent_motor():
    df = synthetic(5.0)
    R, k = 0.318, 6.8  # v = R i + k ω  ⇒  v i = R i² + k ω i
    df["v_pb_knee_V"] = R * df["i_pb_knee_A"] + k * df["thetad_m_knee_radps"]
    table = energy_balance(df, {"knee_pb": MotorConstants(R, k, "thetad_m_knee_radps")})
    row = table.iloc[0]
    assert row.copper_loss_J == pytest.approx(R * 4.0 * 5.0)
    assert row.mechanical_work_J == pytest.approx(k * 0.1 * 2.0 * 5.0)
    assert row.closing_error_J == pytest.approx(0.0, abs=1e-9)


def test_torque_table_tracking_error():
    table = torque_table(synthetic(5.0))
    assert table["tracking_rms_rad"].tolist() == pytest.approx([0.001] * 3)
