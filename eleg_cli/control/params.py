"""Config → the controller's parameters: gains, filters and its knowledge of leg and actuators."""

import numpy as np

from eleg_cli.config.schema import Config
from eleg_cli.control.controller import ControlParams
from eleg_cli.control.filters import lowpass_coefficient
from eleg_cli.model.params import actuator_params, leg_params


def control_params(config: Config) -> ControlParams:
    """The controller's parameters; what it knows of the hardware comes from the same config."""
    ap = actuator_params(config)
    c, ts = config.control, config.simulation.control_period_s
    margin = c.pretension.range_margin_m
    return ControlParams(
        period_s=ts,
        kp=np.full(3, c.impedance.stiffness_Nm_per_rad),
        kd=np.full(3, c.impedance.damping_Nms_per_rad),
        impedance_filter_a=lowpass_coefficient(ts, c.impedance.velocity_filter_Hz),
        pb_stiffness=ap.pb_stiffness,
        pb_gear_ratio=ap.pb_gear_ratio,
        pb_torque_constant=ap.pb_torque_constant,
        sea_gain=c.sea.gain_Nm_per_rad,
        sea_damping_s=c.sea.damping_s,
        sea_filter_a=lowpass_coefficient(ts, c.sea.rate_filter_Hz),
        topology=ap.topology.copy(),
        stiffness_hat=ap.tendon_stiffness.copy(),
        torque_weights=np.array(c.pretension.torque_weights, dtype=float),
        pretension_gain=c.pretension.gain,
        min_elongation_m=c.pretension.min_elongation_m,
        pretension_lo=ap.pretension_min + margin,
        pretension_hi=ap.pretension_max - margin,
        esb_ratio=ap.esb_ratio,
        esb_torque_constant=ap.esb_torque_constant,
        esb_gain=c.esb_motor.gain_Nm_per_m,
        esb_damping_s=c.esb_motor.damping_s,
        esb_filter_a=lowpass_coefficient(ts, c.esb_motor.rate_filter_Hz),
        leg=leg_params(config),
    )
