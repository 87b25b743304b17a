"""Joint impedance control with gravity compensation (MODEL.md 5.1)."""

from numba import njit

from eleg_cli.control.filters import lowpass_step


@njit(cache=True, inline="always")
def impedance_torque(j, q, qd, q_ref, qd_ref, G_joints, kp, kd, vel_err_filt, a):
    """τ_ref,j = −G_j + K_p (q_ref − q)_j + K_d (q̇_ref − q̇)_filt,j (N m) of joint j; updates
    its filter state. Scalar, one joint at a time: the tick allocates no temporaries."""
    vel_err_filt[j] = lowpass_step(vel_err_filt[j], qd_ref[j] - qd[j], a)
    return -G_joints[j] + kp[j] * (q_ref[j] - q[j]) + kd[j] * vel_err_filt[j]
