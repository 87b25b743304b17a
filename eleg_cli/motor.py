"""The motor model every layer shares: a winding's voltage v = R i + kₑ ω (MODEL.md 4).

The simulated drives, the host's tick on hardware and the emulated drives all compute the
electrical power from it, so that energy means the same thing on every backend.
"""

from numba import njit


@njit(cache=True, inline="always")
def winding_voltage(current_A, resistance_ohm, back_emf_V_per_unit, speed):
    """Terminal voltage (V) of a winding carrying `current_A` at `speed` (rad/s of the joint
    side, or m/s of a slider), with `back_emf_V_per_unit` the back-EMF constant in V per unit
    of that speed (kₜ times the gear ratio)."""
    return resistance_ohm * current_A + back_emf_V_per_unit * speed
