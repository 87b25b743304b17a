"""Tendons, ESB torques, SEA torque and the drives' electrical model."""

import numpy as np
import pytest

from eleg_cli.model.actuators import (
    esb_joint_torques,
    tendon_elongations,
    tendon_force,
    tendon_forces,
)
from eleg_cli.model.electrical import drive_output


def test_tendons_never_push(rng):
    k = np.array([5900.0, 8600.0])
    d = np.array([0.2, 0.2])
    for _ in range(500):
        elong = rng.normal(scale=0.01, size=2)
        rate = rng.normal(scale=1.0, size=2)
        F = tendon_forces(elong, rate, k, d)
        assert np.all(F >= 0.0)
        assert np.all(F[elong <= 0] == 0.0)


def test_taut_tendon_is_a_spring_damper():
    F = tendon_forces(np.array([0.01]), np.array([0.1]), np.array([32000.0]), np.array([0.2]))
    assert F[0] == pytest.approx(32000 * 0.01 + 0.2 * 0.1)


def test_esb_torque_is_minus_topology_transpose_force(rng):
    T = np.array([[-0.07, -0.035207, 0.0], [0.0, 0.06, 0.0]])
    F = rng.uniform(0, 500, 2)
    assert np.allclose(esb_joint_torques(F, T), -T.T @ F)
    # the biarticular tendon's torque ratio between ankle and knee is its radius ratio
    tau = esb_joint_torques(np.array([100.0, 0.0]), T)
    assert tau[0] / tau[1] == pytest.approx(0.07 / 0.035207)
    assert tau[2] == 0.0


def test_elongation_follows_topology():
    T = np.array([[-0.07, -0.035207, 0.0]])
    elong, rate = tendon_elongations(
        np.array([0.01]),
        np.array([0.001]),
        np.array([-0.2, 0.5, 0.1]),
        np.array([1.0, 2.0, 3.0]),
        T,
    )
    assert elong[0] == pytest.approx(0.01 + 0.07 * 0.2 - 0.035207 * 0.5)
    assert rate[0] == pytest.approx(0.001 - 0.07 - 2 * 0.035207)


@pytest.mark.parametrize(
    "i_cmd, bemf",
    [(3.0, 10.0), (-12.0, 30.0), (40.0, 5.0), (25.0, 47.0), (-30.0, -46.0), (2.0, 60.0)],
)
def test_drive_power_is_copper_loss_plus_back_emf_power(i_cmd, bemf):
    R, i_max, v_max = 0.318, 30.0, 48.0
    i, v = drive_output(i_cmd, bemf, R, i_max, v_max)
    assert v * i == pytest.approx(R * i**2 + bemf * i)
    assert abs(i) <= i_max + 1e-12
    if abs(R * np.clip(i_cmd, -i_max, i_max) + bemf) <= v_max:
        assert i == pytest.approx(np.clip(i_cmd, -i_max, i_max))


def test_voltage_limit_caps_the_current():
    i, v = drive_output(30.0, 45.0, 0.318, 30.0, 48.0)  # R i + bemf = 54.5 V > 48 V
    assert v == pytest.approx(48.0)
    assert i == pytest.approx(3.0 / 0.318)


def test_the_per_tendon_force_of_the_tick_equals_the_array_one(rng):
    T = np.array([[-0.07, -0.035207, 0.0], [0.0, 0.06, 0.0]])
    k, d = np.array([5900.0, 8600.0]), np.array([0.2, 0.2])
    for _ in range(200):
        p, pd = rng.normal(scale=0.02, size=2), rng.normal(size=2)
        q, qd = rng.uniform(-1, 1, 3), rng.normal(size=3)
        F = tendon_forces(*tendon_elongations(p, pd, q, qd, T), k, d)
        assert [tendon_force(e, p, pd, q, qd, T, k, d) for e in range(2)] == list(F)
