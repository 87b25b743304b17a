"""The simulation backend: the plant of model/ behind ideal sensors and current-source drives.

Its compiled pieces (`sense`, `drives`, `plant_fault`, `record_truth`) are what the generic
loop calls one by one through `SimBackend`, and what the fused fast path `run_ticks` inlines;
both therefore compute the same samples.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.config.schema import Config
from eleg_cli.control.controller import control_tick_into, new_control_output
from eleg_cli.control.records import (
    Applied,
    ControlOutput,
    Measurements,
    Setpoint,
    sensed_size,
    write_sensed,
)
from eleg_cli.control.safety import BACKEND_FAULT, OK, measurement_fault
from eleg_cli.errors import ModelError
from eleg_cli.kernel_cache import compile_aside, compile_with_callee, compiled_call, interpreted
from eleg_cli.loop import record_measured
from eleg_cli.model.actuators import tendon_force
from eleg_cli.model.electrical import drive_output
from eleg_cli.model.leg import N_JOINTS, N_Q, contact_force, contact_point
from eleg_cli.model.params import actuator_params, esb_slots, leg_params
from eleg_cli.model.plant import (
    SCHEME_RK4,
    SCHEME_SEMI_IMPLICIT,
    StepScratch,
    advance_rk4,
    advance_semi_implicit,
    new_step_scratch,
    split_state,
    step_rk4,
    step_semi_implicit,
)
from eleg_cli.sim.rest_cache import rest_state

DIVERGED = BACKEND_FAULT  # the plant's state became NaN or inf
_split_state = interpreted(split_state)  # from Python: slicing needs no compile


@njit(cache=True, inline="always")
def sense(pos, vel, ap):
    """Ideal sensors: output encoders, motor encoders, sliders, tendon force gauges, an IMU."""
    return sense_into(pos, vel, ap, np.empty(ap.topology.shape[0]))


@njit(cache=True, inline="always")
def sense_into(pos, vel, ap, force):
    """`sense` with the tendon forces written into `force` (n_esb)."""
    q, qd, theta_m, thetad_m, p, pd = split_state(pos, vel)
    q_j, qd_j = q[3:], qd[3:]
    for e in range(p.shape[0]):
        force[e] = tendon_force(
            e, p, pd, q_j, qd_j, ap.topology, ap.tendon_stiffness, ap.tendon_damping
        )
    return Measurements(q_j, qd_j, theta_m, thetad_m, p, pd, force, q[2])


def new_applied(n_esb: int) -> Applied:
    """Buffers that `drives` fills each tick."""
    return Applied(np.zeros(N_JOINTS), np.zeros(N_JOINTS), np.zeros(n_esb), np.zeros(n_esb))


class TickBuffers(NamedTuple):
    """Everything one tick writes besides the state and its row, allocated once per run: the
    fused loop allocates nothing per tick (each allocation costs about as much as a joint's
    control law)."""

    applied: Applied
    out: ControlOutput
    force: np.ndarray  # (n_esb) the measured tendon forces
    step: StepScratch


def new_tick_buffers(n_esb: int) -> TickBuffers:
    return TickBuffers(
        new_applied(n_esb), new_control_output(n_esb), np.empty(n_esb), new_step_scratch(n_esb)
    )


@njit(cache=True, inline="always")
def drives(out, vel, ap, applied):
    """Fill `applied` with the current and voltage each drive delivers for the commands, with
    the back-EMF of the plant's rotor and slider speeds (MODEL.md 4); returns it."""
    thetad_m, pd = vel[N_Q : N_Q + N_JOINTS], vel[N_Q + N_JOINTS :]
    pb_bemf = ap.pb_torque_constant * ap.pb_gear_ratio
    esb_bemf = ap.esb_torque_constant * ap.esb_ratio
    for j in range(N_JOINTS):
        applied.i_pb_A[j], applied.v_pb_V[j] = drive_output(
            out.i_pb_A[j],
            pb_bemf * thetad_m[j],
            ap.pb_resistance,
            ap.pb_current_max,
            ap.pb_voltage_max,
        )
    for e in range(pd.shape[0]):
        applied.i_esb_A[e], applied.v_esb_V[e] = drive_output(
            out.i_esb_A[e],
            esb_bemf * pd[e],
            ap.esb_resistance,
            ap.esb_current_max,
            ap.esb_voltage_max,
        )
    return applied


@njit(cache=True, inline="always")
def plant_fault(pos, vel):
    """DIVERGED if any coordinate of the plant is NaN or inf."""
    for i in range(pos.shape[0]):
        if not (np.isfinite(pos[i]) and np.isfinite(vel[i])):
            return DIVERGED, i
    return OK, -1


@njit(cache=True, inline="always")
def record_truth(row, pos, vel, lp):
    """The plant-truth columns (names.base_columns): floating base, heel/toe GRF, CoP."""
    q, qd = pos[:6], vel[:6]
    for i in range(3):
        row[i] = q[i]
        row[3 + i] = qd[i]
    moment = 0.0  # Σ x Fy over the contacts, for the CoP
    load = 0.0
    for i in range(2):
        _, x, y, xd, yd = contact_point(i, q, qd, lp)
        fx, fy, _, _ = contact_force(y, xd, yd, lp)
        row[6 + 2 * i] = fx
        row[7 + 2 * i] = fy
        moment += x * fy
        load += fy
    row[10] = moment / load if load > 0.0 else np.nan


def _kernel(function):
    """`function` compiled as a loop kernel, with neither reference counting nor a C wrapper.

    Without numba's reference counting (`_nrt=False`): the loop holds views of the arrays it
    is given and allocates nothing, and an atomic increment and decrement for every view and
    tuple field it touches were two thirds of a tick. An allocation slipping in is a compile
    error, not a slowdown (RK4's step, which allocates, keeps its own). Division by zero gives
    inf/NaN as in NumPy, for the finiteness checks to report. No C-callable wrapper: only
    Python calls these (5 to 10 % of the loop's compile). The pieces are called in the
    body, not through an inlined helper: numba copies an inlined body whole into its caller,
    and one helper holding them all cost 3 s of a first run's compile (issue 27)."""
    options = {"error_model": "numpy", "_nrt": False, "no_cfunc_wrapper": True}
    return njit(cache=True, nogil=True, **options)(function)


@_kernel
def run_ticks(k0, k1, t, hip, q_ref, qd_ref, pos, vel, substeps, lp, ap, ctl, buffers, rows, step):
    """The fused fast path: ticks k0..k1−1 of observe → control → actuate → record → advance
    in one compiled loop, rows[k − k0] per tick, into `buffers` (`TickBuffers`), advanced by
    `substeps` calls of the integrator's `step` a tick. Returns (next k, fault code, index).

    `step` is an argument, not a name (SimBackend.run_chunk, kernel_cache.compile_with_callee):
    the loop compiles without it, while a first run compiles the step in a child process, and
    either integrator runs in the same loop."""
    cp, cs, limits, ap_log = ctl  # unpacked once: passing the whole tuple costs refcounts
    applied, out, force, ws = buffers
    p_ref = cs.pretension_ref
    h = cp.period_s / substeps
    for k in range(k0, k1):
        meas = sense_into(pos, vel, ap, force)
        code, index = plant_fault(pos, vel)
        sp = Setpoint(q_ref[k], qd_ref[k])
        control_tick_into(meas, sp, cp, cs, out)
        drives(out, vel, ap, applied)
        row = rows[k - k0]
        c = record_measured(row, t[k], hip[k], sp, meas, out, applied, p_ref, ap_log)
        record_truth(row[c:], pos, vel, lp)
        if code == OK:
            code, index = measurement_fault(meas, limits)
        if code != OK:
            return k + 1, code, index
        for _ in range(substeps):
            step(pos, vel, applied.i_pb_A, applied.i_esb_A, h, lp, ap, ws)
    return k1, OK, -1


def _emulated_period(scheme: int):
    """`period` for one integrator, a constant of the kernel: numba drops the other
    integrator's branch before it compiles, so an emulator compiles only the step it uses."""

    def period(due, out, sensed, pos, vel, period_s, substeps, lp, ap, buffers):
        """The plant's part of an emulated drive's cycle: `due` periods under the currents the
        drives deliver (their last commands), then, when `sensed` has room, the sensors and
        those currents into it (control.records' layout), then the drives take the commands
        `out`."""
        a, ws = buffers.applied, buffers.step
        for _ in range(due):
            if scheme == SCHEME_RK4:
                advance_rk4(pos, vel, a.i_pb_A, a.i_esb_A, period_s, substeps, lp, ap, ws)
            else:
                advance_semi_implicit(pos, vel, a.i_pb_A, a.i_esb_A, period_s, substeps, lp, ap, ws)
        if sensed.size:
            write_sensed(sense_into(pos, vel, ap, buffers.force), a, sensed)
        drives(out, vel, ap, a)

    period.__qualname__ = f"period_{SCHEME_NAMES[scheme]}"  # cached under a name of its own
    return _kernel(period)


SCHEME_NAMES = {SCHEME_SEMI_IMPLICIT: "semi_implicit", SCHEME_RK4: "rk4"}
EMULATED_PERIOD = {scheme: _emulated_period(scheme) for scheme in SCHEME_NAMES}


class SimBackend:
    """The plant at rest at the first pose, integrated one control period per `advance`."""

    name = "sim"
    with_truth = True

    def __init__(self, config: Config, initial_q_rad: np.ndarray):
        self.lp = leg_params(config)
        self.ap = actuator_params(config)
        self.esb_slots = esb_slots(config)
        sim = config.simulation
        self.period_s = sim.control_period_s
        self.scheme = SCHEME_RK4 if sim.integrator == "rk4" else SCHEME_SEMI_IMPLICIT
        # the integrator's own kernels, called from Python (where `inline` has no effect) and
        # by the fused loop: only the one a run uses is compiled (RK4's was most of an
        # emulator's first start)
        rk4 = self.scheme == SCHEME_RK4
        self._advance = advance_rk4 if rk4 else advance_semi_implicit
        self._step = step_rk4 if rk4 else step_semi_implicit
        self.substeps = sim.substeps
        n = self.ap.topology.shape[0]
        self._buffers = new_tick_buffers(n)
        # arguments of the types the fused loop calls the step with
        state, a = np.zeros(N_Q + N_JOINTS + n), self._buffers.applied
        h = self.period_s / self.substeps
        self._step_args = (state, state, a.i_pb_A, a.i_esb_A, h, self.lp, self.ap,
                           self._buffers.step)  # fmt: skip
        # on a first run the step compiles in a child process meanwhile (compile_aside)
        compile_aside(self._step, *self._step_args)
        self._loop_compiled = False
        try:
            self.pos, self.vel = rest_state(
                initial_q_rad, self.lp, self.ap, config.control.pretension.range_margin_m
            )
        except ValueError as e:  # one line, with what to look at
            detail = " ".join(str(e).split())
            raise ModelError(
                f"config {config.name}: leg: {detail} (look at the masses, lengths and the "
                "contact model of this config)"
            ) from None

    # a simulated leg has no link to open and no drives to switch on or off
    def open(self) -> None:
        pass

    def commission(self) -> None:
        pass

    def prepare(self, ctl, n_columns: int) -> None:
        pass  # Simulation loads the fused loop when it is built

    def enable(self) -> None:
        pass

    def first_feedback(self) -> np.ndarray:
        return self.observe().q_rad.copy()

    def disable(self) -> None:
        pass

    def close(self) -> None:
        pass

    @property
    def pretension_m(self) -> np.ndarray:
        return _split_state(self.pos, self.vel)[4]

    def observe(self) -> Measurements:
        return sense(self.pos, self.vel, self.ap)

    def fault(self) -> tuple[int, int]:
        return plant_fault(self.pos, self.vel)

    def actuate(self, out) -> Applied:
        return drives(out, self.vel, self.ap, self._buffers.applied)

    def record_truth(self, row: np.ndarray) -> None:
        record_truth(row, self.pos, self.vel, self.lp)

    def describe_fault(self, code: int, index: int) -> str:
        if code == DIVERGED:
            return "the state became non-finite (NaN or inf): the integration diverged"
        raise ValueError(f"not a simulation backend fault: {code}")

    def advance(self) -> None:
        a = self._buffers.applied
        self._advance(
            self.pos,
            self.vel,
            a.i_pb_A,
            a.i_esb_A,
            self.period_s,
            self.substeps,
            self.lp,
            self.ap,
            self._buffers.step,
        )

    def warm_up(self, whole_cycles: bool = False) -> None:
        """Compile (or load) what an emulator calls every frame, and call it from here on
        without numba's type dispatch, leaving the state as it was: an emulator must not spend
        its first frames in the compiler. `whole_cycles`: `period` alone (the serial bridge's
        cycle is one call); else observe, actuate and advance (the CAN emulator's steps)."""
        n = self.ap.topology.shape[0]
        out = ControlOutput(np.zeros(3), np.zeros(n), np.zeros(3), np.zeros(3))
        a, b = self._buffers.applied, self._buffers.step
        if whole_cycles:
            kernel, plant = EMULATED_PERIOD[self.scheme], self._plant()
            period_ = compiled_call(kernel, 0, out, np.zeros(sensed_size(n)), *plant)
            self.period = lambda due, out, sensed: period_(due, out, sensed, *plant)
            return
        sense_ = compiled_call(sense, self.pos, self.vel, self.ap)
        drives_ = compiled_call(drives, out, self.vel, self.ap, a)
        step = (self.period_s, self.substeps, self.lp, self.ap, b)
        advance_ = compiled_call(self._advance, self.pos, self.vel, a.i_pb_A, a.i_esb_A, *step)
        self.observe = lambda: sense_(self.pos, self.vel, self.ap)
        self.actuate = lambda out: drives_(out, self.vel, self.ap, a)
        self.advance = lambda: advance_(self.pos, self.vel, a.i_pb_A, a.i_esb_A, *step)

    def period(self, due: int, out: ControlOutput, sensed: np.ndarray) -> None:
        """An emulated drive's cycle, compiled: `due` periods under the currents delivered,
        the sensors and those currents into `sensed` (unless it is empty), then the drives take
        `out` (emulated_period)."""
        EMULATED_PERIOD[self.scheme](due, out, sensed, *self._plant())

    def _plant(self) -> tuple:
        """The plant's arguments to its `EMULATED_PERIOD` kernel."""
        return (self.pos, self.vel, self.period_s, self.substeps, self.lp, self.ap,
                self._buffers)  # fmt: skip

    def run_chunk(self, refs, ctl, rows, stop=None):
        """The ticks of one chunk of references on the fused compiled path (a chunk takes
        milliseconds: `stop` is asked between chunks)."""
        args = (
            0,
            refs.t_s.size,
            refs.t_s,
            refs.hip_m,
            refs.q_ref_rad,
            refs.qd_ref_radps,
            self.pos,
            self.vel,
            self.substeps,
            self.lp,
            self.ap,
            ctl,
            self._buffers,
            rows,
        )
        if not self._loop_compiled:  # or loaded: the types of a backend's arguments are fixed
            compile_with_callee(run_ticks, args, self._step, self._step_args)
            self._loop_compiled = True
        return run_ticks(*args, self._step)
