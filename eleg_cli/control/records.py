"""What crosses the backend seam each tick: measurements in, motor currents out, what was applied.

Every backend (simulated plant, CAN drives, serial bridge, emulator) speaks these records, so the
controller and the loop never know which one they run on. All values SI; arrays per joint (3) or
per ESB slot (n).
"""

from typing import NamedTuple

import numpy as np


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
