"""A URDF of the configured leg, for Foxglove's 3D panel, ROS tools and Pinocchio.

The model is planar in (x, y) with y up; the URDF puts that plane in (x, z), ROS's z up, so a
positive (counter-clockwise) model angle is a rotation about −y. Frames sit where the model puts
them: `foot` at the foot's CoM, `shank`, `thigh` and `trunk` at the ankle, knee and hip, each
link running along its frame's +z (the model's u(φ) at φ = 0). Masses, CoMs, inertias about the
out-of-plane axis and joint limits come from the config; the geometry is simple (a sole box,
cylinders, a trunk box).
"""

from xml.sax.saxutils import quoteattr

from eleg_cli.config.schema import Config
from eleg_cli.model.params import leg_params

AXIS = "0 -1 0"  # the model's counter-clockwise rotation in the URDF's x–z plane
LINKS = ("foot", "shank", "thigh", "trunk")
JOINTS = (("ankle", "foot", "shank"), ("knee", "shank", "thigh"), ("hip", "thigh", "trunk"))
RADIUS_M = 0.025  # of the shank and thigh cylinders, for the picture only


def _f(x: float) -> str:
    """A number as URDF wants it: shortest round-trip decimal."""
    return repr(float(x))


def _inertial(mass: float, com_z: float, inertia: float, com_x: float = 0.0) -> str:
    """Mass at (com_x, 0, com_z); `inertia` about the out-of-plane axis (y), and the same about
    x and z so that tools that want a full, physically valid tensor get one."""
    i = f'ixx="{_f(inertia)}" iyy="{_f(inertia)}" izz="{_f(inertia)}" ixy="0" ixz="0" iyz="0"'
    return (
        f'<inertial><origin xyz="{_f(com_x)} 0 {_f(com_z)}" rpy="0 0 0"/>'
        f'<mass value="{_f(mass)}"/><inertia {i}/></inertial>'
    )


def _visual(geometry: str, x: float, z: float, colour: str) -> str:
    return (
        f'<visual><origin xyz="{_f(x)} 0 {_f(z)}" rpy="0 0 0"/><geometry>{geometry}</geometry>'
        f'<material name="{colour}"/></visual>'
    )


def leg_urdf(config: Config) -> str:
    """The URDF text of the leg of `config` (SI units)."""
    lp = leg_params(config)
    m, inertia = lp.masses, lp.inertias
    sole = lp.r_heel + lp.r_toe
    links = {
        "foot": _inertial(m[0], 0.0, inertia[0])
        + _visual(f'<box size="{_f(sole)} 0.08 0.02"/>', (lp.r_toe - lp.r_heel) / 2, 0.0, "grey"),
        "shank": _inertial(m[1], lp.r2, inertia[1])
        + _visual(f'<cylinder radius="{RADIUS_M}" length="{_f(lp.l2)}"/>', 0.0, lp.l2 / 2, "blue"),
        "thigh": _inertial(m[2], lp.r3, inertia[2])
        + _visual(f'<cylinder radius="{RADIUS_M}" length="{_f(lp.l3)}"/>', 0.0, lp.l3 / 2, "blue"),
        "trunk": _inertial(m[3], lp.r4, inertia[3])
        + _visual(f'<box size="0.12 0.16 {_f(2 * lp.r4)}"/>', 0.0, lp.r4, "orange"),
    }
    origins = {"ankle": (-lp.r1, 0.0), "knee": (0.0, lp.l2), "hip": (0.0, lp.l3)}
    parts = [
        '<?xml version="1.0"?>',
        f"<robot name={quoteattr(f'eleg_{config.name}')}>",
        '<material name="grey"><color rgba="0.5 0.5 0.5 1"/></material>',
        '<material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>',
        '<material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>',
    ]
    parts += [f'<link name="{name}">{links[name]}</link>' for name in LINKS]
    for j, (name, parent, child) in enumerate(JOINTS):
        x, z = origins[name]
        parts.append(
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{_f(x)} 0 {_f(z)}" rpy="0 0 0"/>'
            f'<axis xyz="{AXIS}"/><limit lower="{_f(lp.q_min[j])}" upper="{_f(lp.q_max[j])}" '
            'effort="1000" velocity="20"/></joint>'
        )
    parts.append("</robot>")
    return "\n".join(parts) + "\n"
