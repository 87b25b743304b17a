"""Rigid-body leg: mass matrix, gravity, Coriolis, contact and a passive drop."""

import numpy as np
import pytest
from conftest import random_pose

from eleg_cli.model.leg import (
    contact_forces,
    contact_points,
    gravity_force,
    joint_gravity_into,
    leg_dynamics_terms,
    mass_matrix,
    potential_energy,
)
from eleg_cli.model.plant import mechanical_energy, step_rk4


def test_mass_matrix_is_symmetric_positive_definite(params, rng):
    _, lp, _, _ = params
    for _ in range(20):
        M = mass_matrix(random_pose(rng, lp), lp)
        assert np.allclose(M, M.T, atol=1e-12)
        assert np.linalg.eigvalsh(M).min() > 1e-4


def test_total_mass_appears_in_translation(params, rng):
    _, lp, _, _ = params
    M = mass_matrix(random_pose(rng, lp), lp)
    assert M[0, 0] == pytest.approx(lp.masses.sum())
    assert M[1, 1] == pytest.approx(lp.masses.sum())


def test_gravity_is_minus_gradient_of_potential(params, rng):
    _, lp, _, _ = params
    h = 1e-6
    for _ in range(10):
        q = random_pose(rng, lp)
        G = gravity_force(q, lp)
        grad = np.array(
            [
                (potential_energy(q + h * e, lp) - potential_energy(q - h * e, lp)) / (2 * h)
                for e in np.eye(6)
            ]
        )
        assert np.allclose(G, -grad, atol=1e-5)
        assert G[1] == pytest.approx(-lp.masses.sum() * lp.g)


def test_closed_form_joint_gravity_equals_the_jacobian_one(params, rng):
    """What the controller compensates every tick is G(q)'s joint part, to round-off."""
    _, lp, _, _ = params
    for _ in range(20):
        q = random_pose(rng, lp)
        out = joint_gravity_into(q, lp, np.empty(3))
        assert out == pytest.approx(gravity_force(q, lp)[3:], rel=1e-13, abs=1e-12)


def test_coriolis_matches_christoffel_form(params, rng):
    _, lp, _, _ = params
    h = 1e-6
    for _ in range(5):
        q = random_pose(rng, lp)
        qd = rng.normal(size=6)
        dM = np.array(
            [(mass_matrix(q + h * e, lp) - mass_matrix(q - h * e, lp)) / (2 * h) for e in np.eye(6)]
        )  # dM[k] = ∂M/∂q_k
        # c_ijk = ½ (∂M_ij/∂q_k + ∂M_ik/∂q_j − ∂M_jk/∂q_i)
        christoffel = 0.5 * (
            np.einsum("kij->ijk", dM) + np.einsum("jik->ijk", dM) - np.einsum("ijk->ijk", dM)
        )
        expected = np.einsum("ijk,j,k->i", christoffel, qd, qd)
        _, _, Cqd = leg_dynamics_terms(q, qd, lp)
        assert np.allclose(Cqd, expected, atol=1e-6)


def test_contact_never_pulls_and_is_zero_in_the_air(mono_params, rng):
    _, lp, _, _ = mono_params
    for _ in range(200):
        pos = rng.uniform(-0.01, 0.01, 4)
        vel = rng.normal(scale=0.5, size=4)
        F, _ = contact_forces(pos, vel, lp)
        for i in range(2):
            assert F[2 * i + 1] >= 0.0
            if pos[2 * i + 1] > 0:
                assert F[2 * i] == 0.0 and F[2 * i + 1] == 0.0


def _drop(lp, ap, n_steps, h, height):
    """A passive leg (motors unpowered) dropped flat from `height`; energy and dissipated work."""
    q = np.array([0.0, height, 0.0, -0.2, 0.4, -0.2])
    n_esb = ap.topology.shape[0]
    pos = np.concatenate([q, q[3:], -ap.topology @ q[3:] + 0.002])
    vel = np.zeros_like(pos)
    zero_pb, zero_esb = np.zeros(3), np.zeros(n_esb)
    energy = [mechanical_energy(pos, vel, lp, ap)]
    for _ in range(n_steps):
        step_rk4(pos, vel, zero_pb, zero_esb, h, lp, ap)
        energy.append(mechanical_energy(pos, vel, lp, ap))
    return np.array(energy), pos, vel


def _lossless(lp, ap, contact_damping):
    lp = lp._replace(
        joint_damping=0.0, contact_damping=contact_damping, coulomb_force=0.0, viscous_per_load=0.0
    )
    ap = ap._replace(
        pb_damping=0.0,
        pb_motor_damping=0.0,
        esb_motor_damping=0.0,
        tendon_damping=np.zeros_like(ap.tendon_damping),
    )
    return lp, ap


def test_passive_drop_without_damping_conserves_energy(mono_params):
    _, lp, ap, _ = mono_params
    lp, ap = _lossless(lp, ap, contact_damping=0.0)
    energy, _, _ = _drop(lp, ap, n_steps=3000, h=1e-4, height=0.02)  # lands at ≈ 64 ms
    assert abs(energy[-1] - energy[0]) < 1e-3 * abs(energy[0])


def test_passive_drop_loses_what_the_contact_damper_dissipates(mono_params):
    _, lp, ap, _ = mono_params
    lp, ap = _lossless(lp, ap, contact_damping=500.0)
    q = np.array([0.0, 0.02, 0.0, -0.2, 0.4, -0.2])
    pos = np.concatenate([q, q[3:], -ap.topology @ q[3:] + 0.002])
    vel = np.zeros_like(pos)
    h, zero_pb, zero_esb = 1e-5, np.zeros(3), np.zeros(ap.topology.shape[0])
    e0 = mechanical_energy(pos, vel, lp, ap)
    dissipated = 0.0
    for _ in range(15000):
        cpos, cvel, _ = contact_points(pos[:6], vel[:6], lp)
        p0 = sum(
            lp.contact_damping * cvel[2 * i + 1] ** 2
            for i in range(2)
            if cpos[2 * i + 1] <= 0 and cvel[2 * i + 1] < 0
        )
        step_rk4(pos, vel, zero_pb, zero_esb, h, lp, ap)
        cpos, cvel, _ = contact_points(pos[:6], vel[:6], lp)
        p1 = sum(
            lp.contact_damping * cvel[2 * i + 1] ** 2
            for i in range(2)
            if cpos[2 * i + 1] <= 0 and cvel[2 * i + 1] < 0
        )
        dissipated += 0.5 * h * (p0 + p1)
    e1 = mechanical_energy(pos, vel, lp, ap)
    assert dissipated > 0.05  # it did land and press in
    assert e0 - e1 == pytest.approx(dissipated, rel=0.02)
