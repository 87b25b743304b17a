"""The MuJoCo baseline of issue 10: the same leg, actuators and controller in MuJoCo, driven from
Python at the control rate, for `make bench` to compare eleg's loop against (never used by the
product or the tests; `pip install -e '.[bench]'`).

Built from the values eleg's simulator uses (`leg_params`, `actuator_params` of a config):

* the leg as a planar chain (MuJoCo's z is the model's y; counter-clockwise about −y), the foot
  on two slide joints and a hinge at its centre of mass, joint damping d;
* each SEA as a rotor joint (armature I_m1 r², damping d_m1 r²) coupled to its joint by a fixed
  tendon θ_m − q with stiffness k_pb and damping d_pb;
* each ESB as a slider joint (armature I_m2 r_m2², damping d_m2 r_m2²) and a fixed tendon
  p + t·q whose spring acts only while the tendon is stretched (a dead band below zero);
* heel and toe as eleg's contact law (MODEL.md 2.3) for a foot that stays flat, as MuJoCo
  elements it integrates implicitly: each contact's height y1 ± d θ1 (sin θ1 = θ1 to 1e-9 at
  the foot's milliradians) is a fixed tendon whose spring (K_f, D_f) acts only below the
  floor, and friction, a 2 F_C × slope damper below the slip speed, is the damping of the
  foot's x joint (eleg's foot slips < 0.1 mm). Explicit contact forces diverge at 1 ms, and
  MuJoCo's own soft contacts rock the foot differently: mono's consumed energy differs by
  2.9 % with them (sea 0.7 %, bi 0.5 %); in the air both models give the same accelerations
  to every digit.

Every tick runs eleg's own controller and drive model on the MuJoCo state, sets the motor
torques, and steps MuJoCo once (1 ms, implicit in velocity), from eleg's rest state at the
profile's first pose. Two drivers: `run_mujoco(compiled=False)` calls them from Python per tick
(the issue's baseline: a generic engine driven from Python), `compiled=True` runs the ticks in
one numba loop that calls MuJoCo's C `mj_step` through ctypes (the fastest MuJoCo can be made
to run this leg). The consumed energy is Σ Ts max(v i, 0) as in MODEL.md 4, so the benchmark
checks that both models agree before comparing their speed.
"""

import ctypes
import time
from pathlib import Path

import mujoco
import numpy as np
from numba import njit

from eleg_cli.control.controller import (
    control_tick,
    control_tick_into,
    initial_controller_state,
    new_control_output,
)
from eleg_cli.control.records import Measurements, Setpoint
from eleg_cli.model.electrical import drive_output
from eleg_cli.sim.simulator import Simulation

_LIB = ctypes.CDLL(str(next(Path(mujoco.__file__).parent.glob("libmujoco.so*"))))
mj_step_c = _LIB.mj_step
mj_step_c.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
mj_step_c.restype = None

JOINTS = ("ankle", "knee", "hip")


def leg_mjcf(lp, ap, period_s: float) -> str:
    """The MJCF of the leg with its actuators (see the module docstring)."""
    m, inertia = lp.masses, lp.inertias
    r2 = ap.pb_gear_ratio**2
    s2 = ap.esb_ratio**2
    axis = 'axis="0 -1 0"'

    def inertial(k: int, z: float) -> str:
        return (
            f'<inertial pos="0 0 {z}" mass="{m[k]}" '
            f'diaginertia="{inertia[k]} {inertia[k]} {inertia[k]}"/>'
        )

    def link_joint(name: str) -> str:
        return f'<joint name="{name}" type="hinge" {axis} damping="{lp.joint_damping}"/>'

    rotors = "".join(
        f'<body name="rotor_{j}"><inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>'
        f'<joint name="rotor_{j}" type="hinge" axis="0 1 0" '
        f'armature="{ap.pb_rotor_inertia * r2}" damping="{ap.pb_motor_damping * r2}"/></body>'
        for j in JOINTS
    )
    sliders = "".join(
        f'<body name="slider_{e}"><inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>'
        f'<joint name="slider_{e}" type="slide" axis="1 0 0" '
        f'armature="{ap.esb_rotor_inertia * s2}" damping="{ap.esb_motor_damping * s2}"/></body>'
        for e in range(ap.topology.shape[0])
    )
    seas = "".join(
        f'<fixed name="sea_{j}" stiffness="{ap.pb_stiffness}" damping="{ap.pb_damping}" '
        f'springlength="0"><joint joint="rotor_{j}" coef="1"/><joint joint="{j}" coef="-1"/>'
        "</fixed>"
        for j in JOINTS
    )
    tendons = "".join(
        f'<fixed name="esb_{e}" stiffness="{ap.tendon_stiffness[e]}" '
        f'damping="{ap.tendon_damping[e]}" springlength="-1000 0">'
        f'<joint joint="slider_{e}" coef="1"/>'
        + "".join(
            f'<joint joint="{j}" coef="{ap.topology[e, i]}"/>'
            for i, j in enumerate(JOINTS)
            if ap.topology[e, i] != 0.0
        )
        + "</fixed>"
        for e in range(ap.topology.shape[0])
    )
    friction = 2 * lp.coulomb_force * lp.coulomb_slope  # both contacts, below the slip speed
    ground = "".join(
        f'<fixed name="{name}" stiffness="{lp.contact_stiffness}" '
        f'damping="{lp.contact_damping}" springlength="0 1000">'
        f'<joint joint="base_y" coef="1"/><joint joint="base_pitch" coef="{d}"/></fixed>'
        for name, d in (("heel", -lp.r_heel), ("toe", lp.r_toe))
    )
    return f"""
<mujoco model="eleg">
  <option timestep="{period_s}" gravity="0 0 {-lp.g}" integrator="implicitfast"/>
  <worldbody>
    <body name="foot">
      {inertial(0, 0.0)}
      <joint name="base_x" type="slide" axis="1 0 0" damping="{friction}"/>
      <joint name="base_y" type="slide" axis="0 0 1"/>
      <joint name="base_pitch" type="hinge" {axis}/>
      <body name="shank" pos="{-lp.r1} 0 0">
        {inertial(1, lp.r2)}{link_joint("ankle")}
        <body name="thigh" pos="0 0 {lp.l2}">
          {inertial(2, lp.r3)}{link_joint("knee")}
          <body name="trunk" pos="0 0 {lp.l3}">
            {inertial(3, lp.r4)}{link_joint("hip")}
          </body>
        </body>
      </body>
    </body>
    {rotors}{sliders}
  </worldbody>
  <tendon>{seas}{tendons}{ground}</tendon>
</mujoco>"""


class _Layout:
    """Where each signal sits in MuJoCo's qpos, qvel and tendon arrays."""

    def __init__(self, model, n_esb: int):
        qadr = {model.joint(i).name: model.jnt_qposadr[i] for i in range(model.njnt)}
        vadr = {model.joint(i).name: model.jnt_dofadr[i] for i in range(model.njnt)}
        self.qadr = qadr
        self.joints = np.array([qadr[j] for j in JOINTS], dtype=np.int64)
        self.joints_v = np.array([vadr[j] for j in JOINTS], dtype=np.int64)
        self.rotors = np.array([qadr[f"rotor_{j}"] for j in JOINTS], dtype=np.int64)
        self.rotors_v = np.array([vadr[f"rotor_{j}"] for j in JOINTS], dtype=np.int64)
        self.sliders = np.array([qadr[f"slider_{e}"] for e in range(n_esb)], dtype=np.int64)
        self.sliders_v = np.array([vadr[f"slider_{e}"] for e in range(n_esb)], dtype=np.int64)
        self.pitch = qadr["base_pitch"]
        self.tendons = np.array([model.tendon(f"esb_{e}").id for e in range(n_esb)], dtype=np.int64)


def run_mujoco(config, profile, duration_s=None, compiled=False) -> tuple[float, float, int]:
    """(wall time s, consumed energy J, ticks) of the profile in MuJoCo with eleg's controller;
    compiling and model building excluded from the time."""
    sim = Simulation(config, profile, duration_s)  # eleg's references, rest state and controller
    lp, ap, cp = sim.backend.lp, sim.backend.ap, sim.controller.params
    n_esb = ap.topology.shape[0]
    model = mujoco.MjModel.from_xml_string(leg_mjcf(lp, ap, cp.period_s))
    data = mujoco.MjData(model)
    at = _Layout(model, n_esb)
    pos = sim.backend.pos  # eleg's rest state: [x1, y1, θ1, q (3), θ_m (3), p (n)]
    for name, value in zip(("base_x", "base_y", "base_pitch"), pos[:3], strict=True):
        data.qpos[at.qadr[name]] = value
    data.qpos[at.joints] = pos[3:6]
    data.qpos[at.rotors] = pos[6:9]
    data.qpos[at.sliders] = pos[9:]
    mujoco.mj_forward(model, data)
    state = initial_controller_state(pos[9:].copy())
    ticks = _python_ticks if not compiled else _compiled_ticks
    if compiled:  # compile on a copy of the state, outside the timing
        scratch = mujoco.MjData(model)
        mujoco.mj_copyData(scratch, model, data)
        spare = state.__class__(*(a.copy() for a in state))
        _compiled_ticks(model, scratch, at, sim.refs.chunk(0, 1), cp, spare, ap)
    energy = 0.0
    done = 0
    start = time.perf_counter()
    for k0 in range(0, sim.refs.n_ticks, 2000):
        refs = sim.refs.chunk(k0, k0 + 2000)
        energy += ticks(model, data, at, refs, cp, state, ap)
        done += refs.t_s.size
    return time.perf_counter() - start, energy, done


@njit(cache=True)
def apply_drives(out, qvel, rotors_v, sliders_v, ap, period_s, qfrc) -> float:
    """What the drives deliver for the controller's current commands (eleg's `drive_output`,
    back-EMF from the rotor and slider speeds), as motor forces into qfrc; returns the tick's
    consumed energy Ts Σ max(v i, 0) (J)."""
    energy = 0.0
    motors = ((out.i_pb_A, rotors_v, ap.pb_torque_constant * ap.pb_gear_ratio, ap.pb_resistance,
               ap.pb_current_max, ap.pb_voltage_max),
              (out.i_esb_A, sliders_v, ap.esb_torque_constant * ap.esb_ratio, ap.esb_resistance,
               ap.esb_current_max, ap.esb_voltage_max))  # fmt: skip
    for commands, dofs, bemf, resistance, i_max, v_max in motors:
        for k in range(dofs.shape[0]):
            i, v = drive_output(commands[k], bemf * qvel[dofs[k]], resistance, i_max, v_max)
            qfrc[dofs[k]] = bemf * i
            energy += period_s * max(v * i, 0.0)
    return energy


def _python_ticks(model, data, at, refs, cp, state, ap) -> float:
    """One chunk of ticks driven from Python; returns its consumed energy (J)."""
    n_esb = at.sliders.size
    force = np.zeros(n_esb)
    qfrc = data.qfrc_applied
    energy = 0.0
    for k in range(refs.t_s.size):
        for e in range(n_esb):
            stretch = data.ten_length[at.tendons[e]]
            f = (
                ap.tendon_stiffness[e] * stretch
                + ap.tendon_damping[e] * data.ten_velocity[at.tendons[e]]
            )
            force[e] = max(0.0, f) if stretch > 0.0 else 0.0
        meas = Measurements(
            data.qpos[at.joints],
            data.qvel[at.joints_v],
            data.qpos[at.rotors],
            data.qvel[at.rotors_v],
            data.qpos[at.sliders],
            data.qvel[at.sliders_v],
            force,
            data.qpos[at.pitch],
        )
        out = control_tick(meas, Setpoint(refs.q_ref_rad[k], refs.qd_ref_radps[k]), cp, state)
        energy += apply_drives(out, data.qvel, at.rotors_v, at.sliders_v, ap, cp.period_s, qfrc)
        mujoco.mj_step(model, data)
    return energy


def _compiled_ticks(model, data, at, refs, cp, state, ap) -> float:
    n_esb = at.sliders.size
    meas = Measurements(*(np.zeros(k) for k in (3, 3, 3, 3, n_esb, n_esb, n_esb)), 0.0)
    return _ticks_loop(
        model._address,
        data._address,
        data.qpos,
        data.qvel,
        data.ten_length,
        data.ten_velocity,
        data.qfrc_applied,
        at.joints,
        at.joints_v,
        at.rotors,
        at.rotors_v,
        at.sliders,
        at.sliders_v,
        at.pitch,
        at.tendons,
        refs.q_ref_rad,
        refs.qd_ref_radps,
        cp,
        state,
        ap,
        meas,
        new_control_output(n_esb),
    )


@njit(cache=True)
def _ticks_loop(
    m_ptr,
    d_ptr,
    qpos,
    qvel,
    ten_len,
    ten_vel,
    qfrc,
    jq,
    jv,
    rq,
    rv,
    sq,
    sv,
    pitch,
    tendons,
    q_ref,
    qd_ref,
    cp,
    cs,
    ap,
    meas,
    out,
):
    """`_python_ticks` in one compiled loop, MuJoCo stepped through its C API."""
    energy = 0.0
    for k in range(q_ref.shape[0]):
        for j in range(3):
            meas.q_rad[j] = qpos[jq[j]]
            meas.qd_radps[j] = qvel[jv[j]]
            meas.motor_rad[j] = qpos[rq[j]]
            meas.motor_radps[j] = qvel[rv[j]]
        for e in range(sq.shape[0]):
            meas.slider_m[e] = qpos[sq[e]]
            meas.slider_mps[e] = qvel[sv[e]]
            stretch = ten_len[tendons[e]]
            f = ap.tendon_stiffness[e] * stretch + ap.tendon_damping[e] * ten_vel[tendons[e]]
            meas.tendon_force_N[e] = max(0.0, f) if stretch > 0.0 else 0.0
        m = Measurements(
            meas.q_rad,
            meas.qd_radps,
            meas.motor_rad,
            meas.motor_radps,
            meas.slider_m,
            meas.slider_mps,
            meas.tendon_force_N,
            qpos[pitch],
        )
        control_tick_into(m, Setpoint(q_ref[k], qd_ref[k]), cp, cs, out)
        energy += apply_drives(out, qvel, rv, sv, ap, cp.period_s, qfrc)
        mj_step_c(m_ptr, d_ptr)
    return energy
