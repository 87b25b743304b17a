"""The signal vocabulary: every column has a unit, rows are filled in the order names lists,
hardware runs carry no plant truth."""

import numpy as np
import pytest

from eleg_cli import names
from eleg_cli.control.records import Applied, ControlOutput, Measurements, Setpoint
from eleg_cli.loop import record_measured
from eleg_cli.model.actuators import ActuatorParams
from eleg_cli.store.mcap_log import ros2_field_names


def test_every_column_names_its_unit_and_survives_ros2_lowercasing():
    cols = names.columns(names.ESB_SLOTS)
    assert len(cols) == len(set(cols))
    for c in cols:
        names.unit_of(c)
    ros2_field_names(cols)
    with pytest.raises(ValueError):
        names.unit_of("tau_net_knee")


def test_truth_columns_are_only_in_a_simulated_run():
    hw = names.columns(names.ESB_SLOTS, with_truth=False)
    sim = names.columns(names.ESB_SLOTS)
    assert set(sim) - set(hw) == set(names.base_columns())
    assert set(hw) - set(sim) == set(names.TIMING)
    groups = names.signal_groups(names.ESB_SLOTS)
    assert [g.kind for g in groups] == [names.MEASURED, names.MEASURED, names.TRUTH]


def test_the_esb_torque_columns_say_what_they_are():
    assert names.tau_esb_total("knee") == "tau_esb_total_on_knee_Nm"
    assert names.tau_esb_on("ankle", "knee") == "tau_ankle_esb_on_knee_Nm"


def test_record_measured_fills_every_measured_column_in_names_order():
    slots = names.ESB_SLOTS
    ap = ActuatorParams(
        *([2.0, 0.5] + [1.0] * 7),
        topology=np.array([[-0.07, -0.035, 0.0], [0.0, 0.06, 0.0]]),
        tendon_stiffness=np.ones(2),
        tendon_damping=np.ones(2),
        esb_ratio=1.0,
        esb_torque_constant=1.0,
        esb_resistance=1.0,
        esb_rotor_inertia=1.0,
        esb_motor_damping=1.0,
        esb_current_max=1.0,
        esb_voltage_max=1.0,
        pretension_min=np.zeros(2),
        pretension_max=np.ones(2),
    )
    meas = Measurements(
        np.array([0.1, 0.2, 0.3]),
        np.array([1.0, 2.0, 3.0]),
        np.array([0.11, 0.22, 0.33]),
        np.array([1.5, 2.5, 3.5]),
        np.array([0.01, 0.02]),
        np.array([0.001, 0.002]),
        np.array([100.0, 200.0]),
        0.05,
    )
    out = ControlOutput(
        np.array([1.0, 2.0, 3.0]),
        np.array([0.5, 0.6]),
        np.array([5.0, 6.0, 7.0]),
        np.array([-7.0, 12.0 - 3.5, 0.0]),
    )
    applied = Applied(
        np.array([1.0, 2.0, 3.0]),
        np.array([10.0, -20.0, 30.0]),
        np.array([0.5, 0.6]),
        np.array([4.0, 5.0]),
    )
    sp = Setpoint(np.array([0.3, 0.4, 0.5]), np.array([0.0, 0.1, 0.2]))
    cols = names.columns(slots, with_truth=False)[: -len(names.TIMING)]
    row = np.full(len(cols), np.nan)
    end = record_measured(
        row, 1.5, np.array([0.01, 0.6]), sp, meas, out, applied, np.array([0.03, 0.04]), ap
    )
    assert end == len(cols)
    v = dict(zip(cols, row, strict=True))
    assert v["t_s"] == 1.5 and v["hip_ref_y_m"] == 0.6 and v[names.FOOT_PITCH] == 0.05
    assert v[names.q_ref("knee")] == 0.4 and v[names.qd("hip")] == 3.0
    # SEA torque from the measured deflection and its rate: k Δ + d Δ̇
    assert v[names.tau_pb("ankle")] == pytest.approx(2.0 * 0.01 + 0.5 * 0.5)
    assert v[names.deflection("hip")] == pytest.approx(0.03)
    assert v[names.tau_net("knee")] == pytest.approx(v[names.tau_pb("knee")] + 8.5)
    assert v[names.elongation("ankle")] == pytest.approx(0.01 - 0.07 * 0.1 - 0.035 * 0.2)
    assert v[names.tau_esb_on("ankle", "knee")] == pytest.approx(0.035 * 100.0)
    assert v[names.tau_esb_on("knee", "knee")] == pytest.approx(-0.06 * 200.0)
    assert v[names.pretension_ref("knee")] == 0.04
    assert v[names.power("pb", "knee")] == -40.0
    assert v[names.power("esb", "knee")] == pytest.approx(3.0)
    assert v[names.POWER_POSITIVE] == pytest.approx(10 + 90 + 2 + 3)
    assert v[names.POWER_NET] == pytest.approx(10 - 40 + 90 + 2 + 3)
    assert not np.isnan(row).any()
