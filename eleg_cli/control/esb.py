"""Position control of the ESB slider with tendon load compensation (MODEL.md 5.5)."""

from numba import njit

from eleg_cli.control.filters import lowpass_step


@njit(cache=True, inline="always")
def esb_motor_torque(e, p_ref, p, force_meas, ratio, k_pp, d_pp, err_prev, rate_filt, a, period_s):
    """Motor shaft torque (N m) of ESB e: F/r_m2 + k_pp (e_p + d_pp ė_p,filt).

    ė_p is the literal difference (e_p[k] − e_p[k−1])/Ts, so it contains ṗ_ref. Updates the
    previous-error and filter states of ESB e in place.
    """
    err = p_ref[e] - p[e]
    rate = (err - err_prev[e]) / period_s
    err_prev[e] = err
    rate_filt[e] = lowpass_step(rate_filt[e], rate, a)
    return force_meas[e] / ratio + k_pp * (err + d_pp * rate_filt[e])
