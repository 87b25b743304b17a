"""Position control of the ESB slider with tendon load compensation (MODEL.md 5.5)."""

from numba import njit


@njit(cache=True)
def esb_motor_torque(p_ref, p, force_meas, ratio, k_pp, d_pp, err_prev, rate_filt, a, period_s):
    """Motor shaft torque (N m) per ESB: F/r_m2 + k_pp (e_p + d_pp ė_p,filt).

    ė_p is the literal difference (e_p[k] − e_p[k−1])/Ts, so it contains ṗ_ref. Updates the
    previous-error and filter states in place.
    """
    n = p.shape[0]
    tau = p.copy()
    for e in range(n):
        err = p_ref[e] - p[e]
        rate = (err - err_prev[e]) / period_s
        err_prev[e] = err
        rate_filt[e] = a * rate + (1.0 - a) * rate_filt[e]
        tau[e] = force_meas[e] / ratio + k_pp * (err + d_pp * rate_filt[e])
    return tau
