"""What crosses the backend seam each tick: measurements in, motor currents out, what was applied.

Every backend (simulated plant, CAN drives, serial bridge, emulator) speaks these records, so the
controller and the loop never know which one they run on. All values SI; arrays per joint (3) or
per ESB slot (n).
"""

from typing import NamedTuple

import numpy as np
from numba import njit


class Measurements(NamedTuple):
    """Only what the leg's sensors give: no floating base, no contact forces."""

    q_rad: np.ndarray  # (3) joint angles from the output encoders
    qd_radps: np.ndarray  # (3)
    motor_rad: np.ndarray  # (3) PB motor angles after the gear, in joint radians
    motor_radps: np.ndarray  # (3)
    slider_m: np.ndarray  # (n) ESB slider (pretension) positions
    slider_mps: np.ndarray  # (n)
    tendon_force_N: np.ndarray  # (n) from the ball-screw nuts' strain gauges
    foot_pitch_rad: float  # from an IMU, or 0 when the foot is known to rest flat


class Setpoint(NamedTuple):
    """The profile's references for one tick."""

    q_rad: np.ndarray  # (3)
    qd_radps: np.ndarray  # (3)


class ControlOutput(NamedTuple):
    """The controller's commands and the torques it computed on the way."""

    i_pb_A: np.ndarray  # (3) PB motor current commands
    i_esb_A: np.ndarray  # (n) ESB motor current commands
    tau_ref_Nm: np.ndarray  # (3) impedance output
    tau_esb_Nm: np.ndarray  # (3) measured net ESB torque per joint, −Tᵀ F


class Applied(NamedTuple):
    """What the drives actually delivered after current and voltage limits (LeRobot's
    `send_action` returns the clipped action the same way)."""

    i_pb_A: np.ndarray  # (3)
    v_pb_V: np.ndarray  # (3)
    i_esb_A: np.ndarray  # (n)
    v_esb_V: np.ndarray  # (n)


# What an emulated bridge samples at a cycle, flat (one array, no Python objects between the
# plant's compiled step and the bridge's compiled answer): per joint the angle, rate, motor
# angle, motor rate and the PB current its drive measured; the foot's pitch; then per ESB slot
# the slider, tendon force, slider rate and ESB current. All SI.
SENSED_Q, SENSED_QD, SENSED_MOTOR, SENSED_MOTOR_RATE, SENSED_I_PB = 0, 3, 6, 9, 12
SENSED_FOOT_PITCH = 15
SENSED_ESB = 16  # slot e's four values start at SENSED_ESB + 4 e


def sensed_size(n_esb: int) -> int:
    return SENSED_ESB + 4 * n_esb


@njit(cache=True)
def write_sensed(meas, applied, out):
    """`meas` and the currents of `applied` into `out` (sensed_size of its ESB slots) in the
    layout above."""
    for j in range(3):
        out[SENSED_Q + j] = meas.q_rad[j]
        out[SENSED_QD + j] = meas.qd_radps[j]
        out[SENSED_MOTOR + j] = meas.motor_rad[j]
        out[SENSED_MOTOR_RATE + j] = meas.motor_radps[j]
        out[SENSED_I_PB + j] = applied.i_pb_A[j]
    out[SENSED_FOOT_PITCH] = meas.foot_pitch_rad
    for e in range((out.shape[0] - SENSED_ESB) // 4):
        b = SENSED_ESB + 4 * e
        out[b] = meas.slider_m[e]
        out[b + 1] = meas.tendon_force_N[e]
        out[b + 2] = meas.slider_mps[e]
        out[b + 3] = applied.i_esb_A[e]
