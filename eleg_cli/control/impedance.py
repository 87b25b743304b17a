"""Joint impedance control with gravity compensation (MODEL.md 5.1)."""

from numba import njit

from eleg_cli.control.filters import lowpass_update


@njit(cache=True)
def impedance_torque(q, qd, q_ref, qd_ref, G_joints, kp, kd, vel_err_filt, a):
    """τ_ref = −G + K_p (q_ref − q) + K_d (q̇_ref − q̇)_filt (N m); updates the filter state."""
    lowpass_update(vel_err_filt, qd_ref - qd, a)
    return -G_joints + kp * (q_ref - q) + kd * vel_err_filt
