"""Config → the numeric parameter tuples of the leg and actuator equations (PyBaMM's split:
the equations do not know the numbers; configs hold them)."""

import numpy as np

from eleg_cli import names
from eleg_cli.config.schema import Config
from eleg_cli.model.actuators import ActuatorParams
from eleg_cli.model.leg import LegParams


def esb_slots(config: Config) -> tuple[str, ...]:
    """The config's ESB slots (named after the motor driving each) in a fixed order."""
    return names.present_esb_slots(config.esb)


def leg_params(config: Config) -> LegParams:
    """The leg's masses, lengths, contact and joint limits (SI)."""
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
    """The power branches, ESB motors and tendons (SI), ESBs in `esb_slots` order."""
    pb, em = config.power_branch, config.esb_motor
    esbs = [config.esb[n] for n in esb_slots(config)]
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
