"""Motor drives as current sources with current and voltage limits (MODEL.md 4).

Current dynamics are neglected: v = R i + k_t ω, with ω the rotor speed. The back-EMF voltage
k_t ω is passed in as `bemf_V`.
"""

import numpy as np
from numba import njit

from eleg_cli.motor import winding_voltage


@njit(cache=True)
def drive_output(i_cmd_A, bemf_V, resistance_ohm, i_max_A, v_max_V):
    """Current and voltage the drive delivers for a commanded current, after saturation.

    First |i| ≤ i_max; then if |v| > v_max the voltage sits at ±v_max and the current is what
    that voltage drives through the winding, clipped to i_max again. v = R i + bemf holds always.
    """
    i = min(max(i_cmd_A, -i_max_A), i_max_A)
    v = winding_voltage(i, resistance_ohm, 1.0, bemf_V)
    if abs(v) > v_max_V:
        v = np.sign(v) * v_max_V
        i = (v - bemf_V) / resistance_ohm
        i = min(max(i, -i_max_A), i_max_A)
    return i, winding_voltage(i, resistance_ohm, 1.0, bemf_V)
