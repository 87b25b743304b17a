"""The 1 kHz eLeg controller: impedance → torque distribution → SEA and ESB motor currents.

One implementation, called per tick by every backend's loop. It sees only `Measurements` (what
the leg's sensors give), the profile's `Setpoint`, its own parameters and its own state; gravity
compensation uses the controller's model of the leg (`ControlParams.leg`) at the measured pose.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.control.esb import esb_motor_torque
from eleg_cli.control.impedance import impedance_torque
from eleg_cli.control.pretension import update_pretension
from eleg_cli.control.records import ControlOutput
from eleg_cli.control.sea import sea_motor_torque
from eleg_cli.model.leg import N_JOINTS, N_Q, LegParams, joint_gravity_into


class ControlParams(NamedTuple):
    """Gains and the controller's knowledge of the actuators (SI; per-joint arrays of 3)."""

    period_s: float
    kp: np.ndarray  # N m/rad
    kd: np.ndarray  # N m s/rad
    impedance_filter_a: float
    pb_stiffness: float  # k_pb the SEA loop assumes (N m/rad)
    pb_gear_ratio: float
    pb_torque_constant: float  # N m/A
    sea_gain: float  # k_m, motor shaft N m per rad of deflection error
    sea_damping_s: float  # d_m (s)
    sea_filter_a: float
    topology: np.ndarray  # T the pretension law uses (n_esb × 3, m/rad)
    stiffness_hat: np.ndarray  # k̂_p per ESB (N/m)
    torque_weights: np.ndarray  # diag W (3)
    pretension_gain: float  # γ (m s⁻¹ per N N m)
    min_elongation_m: float
    pretension_lo: np.ndarray  # commanded range, margin applied (m)
    pretension_hi: np.ndarray
    esb_ratio: float  # r_m2 (rad/m)
    esb_torque_constant: float  # N m/A
    esb_gain: float  # k_pp, motor shaft N m per m
    esb_damping_s: float  # d_pp (s)
    esb_filter_a: float
    leg: LegParams  # the controller's model of the leg, for gravity compensation


class ControllerState(NamedTuple):
    """Filter and integrator states, mutated in place each tick."""

    velocity_error_filt: np.ndarray  # (3) rad/s
    deflection_rate_filt: np.ndarray  # (3) rad/s
    pretension_ref: np.ndarray  # (n_esb) m
    slider_error_prev: np.ndarray  # (n_esb) m
    slider_error_rate_filt: np.ndarray  # (n_esb) m/s
    pose: np.ndarray  # (6) scratch: the measured pose gravity compensation is evaluated at
    gravity: np.ndarray  # (3) scratch: the joint gravity torques at that pose
    torque_error: np.ndarray  # (3) scratch: τ_pb,ref, what the SEAs must deliver


def initial_controller_state(pretension_m: np.ndarray) -> ControllerState:
    """State at rest: filters at zero, p_ref(0) = p(0)."""
    n = pretension_m.shape[0]
    return ControllerState(
        np.zeros(3),
        np.zeros(3),
        pretension_m.astype(float).copy(),
        np.zeros(n),
        np.zeros(n),
        np.zeros(N_Q),
        np.zeros(N_JOINTS),
        np.zeros(N_JOINTS),
    )


def new_control_output(n_esb: int) -> ControlOutput:
    """Buffers that `control_tick_into` fills each tick."""
    return ControlOutput(
        np.zeros(N_JOINTS), np.zeros(n_esb), np.zeros(N_JOINTS), np.zeros(N_JOINTS)
    )


@njit(cache=True, inline="always")
def measured_pose(meas, q):
    """Fill q = [x1, y1, θ1, q1, q2, q3] as the sensors know it: the foot's position is unknown
    and does not matter (G depends on the link angles only); its pitch is measured."""
    q[0] = 0.0
    q[1] = 0.0
    q[2] = meas.foot_pitch_rad
    for j in range(N_JOINTS):
        q[3 + j] = meas.q_rad[j]
    return q


@njit(cache=True)
def control_tick(meas, setpoint, cp, cs):
    """Motor current commands for one tick from `Measurements` and a `Setpoint` (SI).

    Updates the controller state `cs` in place and returns a new `ControlOutput`.
    """
    n_esb = meas.slider_m.shape[0]
    out = ControlOutput(np.empty(N_JOINTS), np.empty(n_esb), np.empty(N_JOINTS), np.empty(N_JOINTS))
    return control_tick_into(meas, setpoint, cp, cs, out)


@njit(cache=True, inline="always")
def control_tick_into(meas, setpoint, cp, cs, out):
    """`control_tick` into the buffers of `out` (see `new_control_output`), which it returns:
    the simulator's fused loop allocates nothing per tick. Joint by joint in scalars."""
    q, qd = meas.q_rad, meas.qd_radps
    n_esb = meas.slider_m.shape[0]
    tau_ref, tau_esb, i_pb, i_esb = out.tau_ref_Nm, out.tau_esb_Nm, out.i_pb_A, out.i_esb_A
    tau_pb_ref = cs.torque_error
    G_joints = joint_gravity_into(measured_pose(meas, cs.pose), cp.leg, cs.gravity)
    F = meas.tendon_force_N
    for j in range(N_JOINTS):
        tau_ref[j] = impedance_torque(
            j,
            q,
            qd,
            setpoint.q_rad,
            setpoint.qd_radps,
            G_joints,
            cp.kp,
            cp.kd,
            cs.velocity_error_filt,
            cp.impedance_filter_a,
        )
        # the measured ESB torque −Tᵀ F; the slow ESBs give what they give, the SEAs close
        # the loop on the rest (torque distribution)
        t = 0.0
        for e in range(n_esb):
            t -= cp.topology[e, j] * F[e]
        tau_esb[j] = t
        tau_pb_ref[j] = tau_ref[j] - t
        tau_m1 = sea_motor_torque(
            j,
            tau_pb_ref[j],
            meas.motor_rad[j] - q[j],
            meas.motor_radps[j] - qd[j],
            cp.pb_stiffness,
            cp.pb_gear_ratio,
            cp.sea_gain,
            cp.sea_damping_s,
            cs.deflection_rate_filt,
            cp.sea_filter_a,
        )
        i_pb[j] = tau_m1 / cp.pb_torque_constant
    update_pretension(
        cs.pretension_ref,
        tau_pb_ref,
        q,
        cp.topology,
        cp.stiffness_hat,
        cp.torque_weights,
        cp.pretension_gain,
        cp.period_s,
        cp.min_elongation_m,
        cp.pretension_lo,
        cp.pretension_hi,
    )
    for e in range(n_esb):
        tau_m2 = esb_motor_torque(
            e,
            cs.pretension_ref,
            meas.slider_m,
            F,
            cp.esb_ratio,
            cp.esb_gain,
            cp.esb_damping_s,
            cs.slider_error_prev,
            cs.slider_error_rate_filt,
            cp.esb_filter_a,
            cp.period_s,
        )
        i_esb[e] = tau_m2 / cp.esb_torque_constant
    return out
