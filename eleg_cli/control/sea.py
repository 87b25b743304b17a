"""SEA torque control of the power branch motors (MODEL.md 5.3)."""

from numba import njit

from eleg_cli.control.filters import lowpass_step


@njit(cache=True, inline="always")
def sea_motor_torque(j, tau_pb_ref, defl, defl_rate, k_pb, gear_ratio, k_m, d_m, rate_filt, a):
    """Motor shaft torque (N m) that makes SEA j deliver τ_pb,ref (scalars of joint j).

    Feed-forward τ_ref / r plus PD on the deflection error e = τ_ref/k_pb − Δ; the rate term
    uses the measured deflection rate ė = −Δ̇ (filtered), never a derivative of the reference.
    """
    rate_filt[j] = lowpass_step(rate_filt[j], -defl_rate, a)
    err = tau_pb_ref / k_pb - defl
    return tau_pb_ref / gear_ratio + k_m * (err + d_m * rate_filt[j])
