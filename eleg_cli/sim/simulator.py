"""The simulation backend: plant + controller + drives ticked at 1 kHz in one compiled loop.

`Simulation` joins a config (the numbers), the model (the equations) and an integrator. The
loop runs in chunks so that the caller can show progress and stop between chunks.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd
from numba import njit

from eleg_cli.config.schema import Config, Profile
from eleg_cli.control.controller import control_tick, initial_controller_state
from eleg_cli.control.profile import ProfileError, References, sample_references
from eleg_cli.errors import ConfigError, ModelError
from eleg_cli.model.actuators import tendon_elongations, tendon_forces
from eleg_cli.model.electrical import drive_output
from eleg_cli.model.equilibrium import rest_state
from eleg_cli.model.leg import JOINT_NAMES, N_JOINTS, N_Q
from eleg_cli.model.plant import SCHEME_RK4, SCHEME_SEMI_IMPLICIT, advance, split_state
from eleg_cli.sim.build import actuator_params, control_params, esb_names, leg_params
from eleg_cli.sim.signals import column_names, signal_groups, write_row

OK, NOT_FINITE, FELL, JOINT_LIMIT, PRETENSION_RANGE = range(5)
CHUNK_TICKS = 2000


@njit(cache=True)
def fault_of(pos, vel, lp, ap):
    """(code, index) of the first fault of this state, (OK, -1) if none."""
    for i in range(pos.shape[0]):
        if not (np.isfinite(pos[i]) and np.isfinite(vel[i])):
            return NOT_FINITE, i
    if abs(pos[2]) > np.pi / 2:
        return FELL, 2
    for j in range(N_JOINTS):
        if pos[3 + j] < lp.q_min[j] or pos[3 + j] > lp.q_max[j]:
            return JOINT_LIMIT, j
    for e in range(ap.topology.shape[0]):
        p = pos[N_Q + N_JOINTS + e]
        if p < ap.pretension_min[e] or p > ap.pretension_max[e]:
            return PRETENSION_RANGE, e
    return OK, -1


@njit(cache=True)
def run_ticks(k0, k1, t, hip, q_ref, qd_ref, pos, vel, cs, scheme, substeps, lp, ap, cp, out):
    """Ticks k0..k1−1: measure, control, saturate, log, integrate. Returns (next k, code, index).

    A faulty state is logged at its tick and ends the loop.
    """
    n_esb = ap.topology.shape[0]
    i_pb = np.zeros(N_JOINTS)
    v_pb = np.zeros(N_JOINTS)
    i_esb = np.zeros(n_esb)
    v_esb = np.zeros(n_esb)
    pb_bemf = ap.pb_torque_constant * ap.pb_gear_ratio
    esb_bemf = ap.esb_torque_constant * ap.esb_ratio
    for k in range(k0, k1):
        code, index = fault_of(pos, vel, lp, ap)
        q, qd, theta_m, thetad_m, p, pd = split_state(pos, vel)
        elong, elong_rate = tendon_elongations(p, pd, q[3:], qd[3:], ap.topology)
        force = tendon_forces(elong, elong_rate, ap.tendon_stiffness, ap.tendon_damping)
        i_pb_cmd, i_esb_cmd, tau_ref, _ = control_tick(
            q, qd[3:], theta_m, thetad_m, p, force, q_ref[k], qd_ref[k], cp, lp, cs
        )
        for j in range(N_JOINTS):
            i_pb[j], v_pb[j] = drive_output(
                i_pb_cmd[j],
                pb_bemf * thetad_m[j],
                ap.pb_resistance,
                ap.pb_current_max,
                ap.pb_voltage_max,
            )
        for e in range(n_esb):
            i_esb[e], v_esb[e] = drive_output(
                i_esb_cmd[e],
                esb_bemf * pd[e],
                ap.esb_resistance,
                ap.esb_current_max,
                ap.esb_voltage_max,
            )
        write_row(
            out[k],
            t[k],
            hip[k],
            q_ref[k],
            qd_ref[k],
            pos,
            vel,
            elong,
            force,
            tau_ref,
            cs.pretension_ref,
            i_pb,
            v_pb,
            i_esb,
            v_esb,
            lp,
            ap,
        )
        if code != OK:
            return k + 1, code, index
        advance(pos, vel, i_pb, i_esb, cp.period_s, scheme, substeps, lp, ap)
    return k1, OK, -1


@dataclass
class SimResult:
    """Samples of a run and how it ended."""

    columns: list[str]
    data: np.ndarray  # (ticks run, columns)
    groups: list[tuple[str, list[str]]]
    references: References
    completed: bool
    aborted: bool = False
    failure: str | None = None
    failure_time_s: float | None = None

    def to_pandas(self) -> pd.DataFrame:
        """The samples as a table with the Parquet column names."""
        return pd.DataFrame(self.data, columns=self.columns)


class Simulation:
    """A configured leg, its profile references and its initial rest state, ready to run."""

    def __init__(self, config: Config, profile: Profile, duration_s: float | None = None):
        self.config = config
        self.lp = leg_params(config)
        self.ap = actuator_params(config)
        self.cp = control_params(config, self.ap)
        self.esb_names = esb_names(config)
        sim = config.simulation
        self.scheme = SCHEME_RK4 if sim.integrator == "rk4" else SCHEME_SEMI_IMPLICIT
        self.substeps = sim.substeps
        try:
            self.refs = sample_references(
                profile,
                sim.control_period_s,
                config.leg.shank.length_m,
                config.leg.thigh.length_m,
                duration_s,
            )
        except ProfileError as e:
            raise ConfigError(profile.name, str(e), key="poses") from None
        if self.refs.t_s.size == 0:
            raise ConfigError("--duration", f"{duration_s} s is shorter than one control period")
        self._check_references_inside_limits()
        try:
            self.pos, self.vel = rest_state(
                self.refs.q_ref_rad[0], self.lp, self.ap, config.control.pretension.range_margin_m
            )
        except ValueError as e:
            raise ModelError(str(e)) from None
        self.controller_state = initial_controller_state(self.pos[N_Q + N_JOINTS :])
        self.groups = signal_groups(self.esb_names)
        self.columns = column_names(self.esb_names)

    def _check_references_inside_limits(self):
        q = self.refs.q_ref_rad
        for j, name in enumerate(JOINT_NAMES):
            lo, hi = self.lp.q_min[j], self.lp.q_max[j]
            bad = np.flatnonzero((q[:, j] < lo) | (q[:, j] > hi))
            if bad.size:
                k = bad[0]
                raise ConfigError(
                    "profile",
                    f"at t = {self.refs.t_s[k]:.3f} s the {name} reference "
                    f"{np.degrees(q[k, j]):.1f}° is outside its limits "
                    f"[{np.degrees(lo):.1f}°, {np.degrees(hi):.1f}°]",
                )

    @property
    def n_ticks(self) -> int:
        return int(self.refs.t_s.size)

    def run(self, on_progress: Callable[[int], None] | None = None) -> SimResult:
        """Run every tick; `on_progress(ticks_done)` is called after each chunk."""
        out = np.empty((self.n_ticks, len(self.columns)))  # rows past a fault are cut off
        refs = self.refs
        k = 0
        code, index = OK, -1
        aborted = False
        try:
            while k < self.n_ticks and code == OK:
                k1 = min(k + CHUNK_TICKS, self.n_ticks)
                k, code, index = run_ticks(
                    k,
                    k1,
                    refs.t_s,
                    refs.hip_m,
                    refs.q_ref_rad,
                    refs.qd_ref_radps,
                    self.pos,
                    self.vel,
                    self.controller_state,
                    self.scheme,
                    self.substeps,
                    self.lp,
                    self.ap,
                    self.cp,
                    out,
                )
                if on_progress is not None:
                    on_progress(k)
        except KeyboardInterrupt:
            if k == 0:
                raise
            aborted = True  # between chunks: keep what was simulated
        done = code == OK and not aborted
        result = SimResult(
            self.columns, out[:k], self.groups, refs, completed=done, aborted=aborted
        )
        if aborted:
            result.failure = f"interrupted by the user at t = {refs.t_s[k - 1]:.3f} s"
        elif code != OK:
            result.failure_time_s = float(refs.t_s[k - 1])
            result.failure = f"t = {result.failure_time_s:.3f} s: {self._describe(code, index)}"
        return result

    def _describe(self, code: int, index: int) -> str:
        if code == NOT_FINITE:
            return "the state became non-finite (NaN or inf): the integration diverged"
        if code == FELL:
            return f"the foot fell over (pitch {np.degrees(self.pos[2]):.1f}°, beyond ±90°)"
        if code == JOINT_LIMIT:
            lo, hi = np.degrees(self.lp.q_min[index]), np.degrees(self.lp.q_max[index])
            return (
                f"{JOINT_NAMES[index]} angle {np.degrees(self.pos[3 + index]):.2f}° left its "
                f"limits [{lo:.1f}°, {hi:.1f}°]"
            )
        name = self.esb_names[index]
        p = self.pos[N_Q + N_JOINTS + index]
        return (
            f"{name} ESB pretension {p * 1000:.1f} mm left its range "
            f"[{self.ap.pretension_min[index] * 1000:.0f}, "
            f"{self.ap.pretension_max[index] * 1000:.0f}] mm"
        )
