"""Config objects → the numeric parameter tuples the compiled model and controllers take."""

import numpy as np

from eleg_cli.config.schema import Config
from eleg_cli.control.controller import ControlParams
from eleg_cli.control.filters import lowpass_coefficient
from eleg_cli.model.actuators import ActuatorParams
from eleg_cli.model.leg import LegParams


def esb_names(config: Config) -> tuple[str, ...]:
    """ESB names (= the motor driving each) in a fixed order: ankle before knee."""
    return tuple(name for name in ("ankle", "knee") if name in config.esb)


def leg_params(config: Config) -> LegParams:
    leg, c = config.leg, config.contact
    lim = leg.joint_limits_deg
    return LegParams(
        g=leg.gravity_mps2,
        l2=leg.shank.length_m,
        l3=leg.thigh.length_m,
        r1=leg.foot.ankle_m,
        r2=leg.shank.com_m,
        r3=leg.thigh.com_m,
        r4=leg.trunk.com_m,
        r_heel=leg.foot.heel_m,
        r_toe=leg.foot.toe_m,
        masses=np.array(
            [leg.foot.mass_kg, leg.shank.mass_kg, leg.thigh.mass_kg, leg.trunk.mass_kg]
        ),
        inertias=np.array(
            [
                leg.foot.inertia_kgm2,
                leg.shank.inertia_kgm2,
                leg.thigh.inertia_kgm2,
                leg.trunk.inertia_kgm2,
            ]
        ),
        joint_damping=leg.joint_damping_Nms_per_rad,
        contact_stiffness=c.stiffness_N_per_m,
        contact_damping=c.damping_Ns_per_m,
        coulomb_force=c.coulomb_N,
        coulomb_slope=c.coulomb_slope_s_per_m,
        viscous_per_load=c.viscous_per_load_s_per_m,
        q_min=np.radians([lim.ankle[0], lim.knee[0], lim.hip[0]]),
        q_max=np.radians([lim.ankle[1], lim.knee[1], lim.hip[1]]),
    )


def actuator_params(config: Config) -> ActuatorParams:
    pb, em = config.power_branch, config.esb_motor
    esbs = [config.esb[n] for n in esb_names(config)]
    return ActuatorParams(
        pb_stiffness=pb.spring_stiffness_Nm_per_rad,
        pb_damping=pb.spring_damping_Nms_per_rad,
        pb_gear_ratio=pb.gear_ratio,
        pb_torque_constant=pb.torque_constant_Nm_per_A,
        pb_resistance=pb.resistance_ohm,
        pb_rotor_inertia=pb.rotor_inertia_kgm2,
        pb_motor_damping=pb.motor_damping_Nms_per_rad,
        pb_current_max=pb.current_max_A,
        pb_voltage_max=pb.voltage_max_V,
        topology=np.array([e.topology_m_per_rad for e in esbs], dtype=float).reshape(-1, 3),
        tendon_stiffness=np.array([e.stiffness_N_per_m for e in esbs], dtype=float),
        tendon_damping=np.full(len(esbs), config.tendon.damping_Ns_per_m),
        esb_ratio=em.ratio_rad_per_m,
        esb_torque_constant=em.torque_constant_Nm_per_A,
        esb_resistance=em.resistance_ohm,
        esb_rotor_inertia=em.rotor_inertia_kgm2,
        esb_motor_damping=em.motor_damping_Nms_per_rad,
        esb_current_max=em.current_max_A,
        esb_voltage_max=em.voltage_max_V,
        pretension_min=np.array([e.pretension_range_m[0] for e in esbs], dtype=float),
        pretension_max=np.array([e.pretension_range_m[1] for e in esbs], dtype=float),
    )


def control_params(config: Config, ap: ActuatorParams) -> ControlParams:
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
    )
