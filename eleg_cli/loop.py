"""The one control loop every backend runs: observe → control → actuate → record → advance.

`run_loop` drives any `Backend` tick by tick. A backend may also offer `run_chunk`, its ticks
of one chunk built from the same compiled pieces (`control_tick_into`, `record_measured`,
`measurement_fault`):
the simulator's fused loop, or a hardware backend's compiled tick between reading and writing
its link; the loop then hands it whole chunks. Either way the loop, not the backend, decides
when to stop: at the end of the references, on a fault, or when `stop` is set (a signal).

`record_measured` fills the measured columns of one samples row in `names.columns` order.
"""

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.backend import Backend
from eleg_cli.control.controller import ControllerState, ControlParams, control_tick
from eleg_cli.control.profile import References, ReferenceStream
from eleg_cli.control.records import Setpoint
from eleg_cli.control.safety import (
    BACKEND_FAULT,
    OK,
    SafetyLimits,
    describe_fault,
    measurement_fault,
)
from eleg_cli.model.actuators import ActuatorParams, tendon_elongation
from eleg_cli.model.leg import N_JOINTS
from eleg_cli.stop import StopRequest  # noqa: F401 - the loop's stop request, re-exported

CHUNK_TICKS = 2000  # rows handed to the recorder at once: ≤ 2 s at 1 kHz


class Controller(NamedTuple):
    """Everything the tick needs besides the backend: gains, state, limits, and the actuator
    constants the derived signals (SEA torque, elongation) are computed with."""

    params: ControlParams
    state: ControllerState
    limits: SafetyLimits
    actuators: ActuatorParams


@njit(cache=True, inline="always")
def record_measured(row, t, hip, sp, meas, out, applied, p_ref, ap):
    """Fill the measured columns of one row (references, sensors, controller, drives) and
    return the index of the next column. Derived signals use the config's actuator constants,
    so a hardware run computes them exactly as a simulation does. Written out joint by joint:
    this runs every tick and temporaries would cost more than the arithmetic."""
    q, qd = meas.q_rad, meas.qd_radps
    n = N_JOINTS
    row[0] = t
    row[1] = hip[0]
    row[2] = hip[1]
    c = 3
    positive = 0.0
    net = 0.0
    for j in range(n):
        defl = meas.motor_rad[j] - q[j]
        tau_pb = ap.pb_stiffness * defl + ap.pb_damping * (meas.motor_radps[j] - qd[j])
        tau_esb = out.tau_esb_Nm[j]
        row[c + j] = sp.q_rad[j]
        row[c + n + j] = sp.qd_radps[j]
        row[c + 2 * n + j] = q[j]
        row[c + 3 * n + j] = qd[j]
        row[c + 4 * n + j] = out.tau_ref_Nm[j]
        row[c + 5 * n + j] = tau_pb
        row[c + 6 * n + j] = tau_esb
        row[c + 7 * n + j] = tau_pb + tau_esb
        a = c + 8 * n + 1  # after the foot pitch: the PB actuator block
        power = applied.v_pb_V[j] * applied.i_pb_A[j]
        row[a + j] = meas.motor_rad[j]
        row[a + n + j] = meas.motor_radps[j]
        row[a + 2 * n + j] = defl
        row[a + 3 * n + j] = applied.i_pb_A[j]
        row[a + 4 * n + j] = applied.v_pb_V[j]
        row[a + 5 * n + j] = power
        positive += max(power, 0.0)
        net += power
    row[c + 8 * n] = meas.foot_pitch_rad
    c += 8 * n + 1 + 6 * n
    F = meas.tendon_force_N
    for e in range(F.shape[0]):
        power = applied.v_esb_V[e] * applied.i_esb_A[e]
        row[c] = meas.slider_m[e]
        row[c + 1] = meas.slider_mps[e]
        row[c + 2] = p_ref[e]
        row[c + 3] = tendon_elongation(meas.slider_m[e], ap.topology[e], q)
        row[c + 4] = F[e]
        c += 5
        for j in range(n):
            row[c] = -ap.topology[e, j] * F[e]
            c += 1
        row[c] = applied.i_esb_A[e]
        row[c + 1] = applied.v_esb_V[e]
        row[c + 2] = power
        c += 3
        positive += max(power, 0.0)
        net += power
    row[c] = positive
    row[c + 1] = net
    return c + 2


@njit(cache=True, inline="always")
def check_and_record(row, t, hip, sp, meas, out, applied, p_ref, ap, limits):
    """Record one tick's measured columns; (first truth column, code, index of a safety trip)."""
    c = record_measured(row, t, hip, sp, meas, out, applied, p_ref, ap)
    code, index = measurement_fault(meas, limits)
    return c, code, index


@dataclass
class LoopOutcome:
    """How a loop ended: ticks recorded, a fault (code, index) or OK, and the stop request."""

    ticks: int
    code: int = OK
    index: int = -1
    stopped: bool = False


def run_loop(
    backend: Backend,
    controller: Controller,
    refs: ReferenceStream,
    record: Callable[[np.ndarray], None],
    n_columns: int,
    stop: Callable[[], bool] = lambda: False,
    fused: bool = True,
    reuse_rows: bool = False,
    chunk_ticks: int = CHUNK_TICKS,
) -> LoopOutcome:
    """Tick `backend` through `refs`; every chunk of rows (≤ `chunk_ticks`) goes to `record`.

    References are computed a chunk at a time, so memory does not grow with the run. A faulty
    tick is recorded and ends the loop; `stop()` is asked between chunks (and every tick on the
    generic path and on hardware), so a signal ends the run with every tick before it recorded.
    `reuse_rows`: every chunk is written into the same array, for a `record` that is done with
    its rows when it returns (sweeps and tests, which keep only what their `record` computes).
    """
    k = 0
    outcome = LoopOutcome(0)
    use_chunks = fused and hasattr(backend, "run_chunk")
    buffer = None
    while k < refs.n_ticks:
        if stop():
            outcome.stopped = True
            break
        chunk = refs.chunk(k, k + chunk_ticks)
        if not reuse_rows or buffer is None:
            buffer = np.empty((chunk_ticks, n_columns))
        rows = buffer[: chunk.t_s.size]
        if use_chunks:
            done, code, index = backend.run_chunk(chunk, controller, rows, stop)
        else:
            done, code, index = _generic_chunk(backend, controller, chunk, rows, stop)
        record(rows[:done])
        k += done
        outcome.ticks = k
        if code != OK:
            outcome.code, outcome.index = code, index
            break
        if done < chunk.t_s.size:  # a stop request mid-chunk
            outcome.stopped = True
            break
    return outcome


def describe_outcome(
    backend: Backend, outcome: LoopOutcome, ctl: Controller, slots, meas=None
) -> str:
    """The sentence for the fault that ended a loop: the backend's own, or a safety trip on
    `meas`, the measurements of the faulty tick (by default observed again: only a simulation,
    whose state has not moved since, may do that)."""
    if outcome.code >= BACKEND_FAULT:
        return backend.describe_fault(outcome.code, outcome.index)
    meas = backend.observe() if meas is None else meas
    return describe_fault(outcome.code, outcome.index, meas, ctl.limits, slots)


def _generic_chunk(backend, ctl, refs, rows, stop):
    """The ticks of one chunk of references through the Backend interface, one call per step.
    Returns (ticks done, fault code, index)."""
    n = refs.t_s.size
    for k in range(n):
        if k > 0 and stop():
            return k, OK, -1
        meas = backend.observe()
        code, index = backend.fault()
        sp = Setpoint(refs.q_ref_rad[k], refs.qd_ref_radps[k])
        out = control_tick(meas, sp, ctl.params, ctl.state)
        applied = backend.actuate(out)
        c, trip, trip_index = check_and_record(
            rows[k], refs.t_s[k], refs.hip_m[k], sp, meas, out, applied,
            ctl.state.pretension_ref, ctl.actuators, ctl.limits,
        )  # fmt: skip
        backend.record_truth(rows[k, c:])  # then the backend's own columns
        if code == OK:
            code, index = trip, trip_index
        if code != OK:
            return k + 1, code, index
        backend.advance()
    return n, OK, -1


def controlled_stop(
    backend: Backend,
    ctl: Controller,
    hold: References,
    ramp_s: float,
    record: Callable[[np.ndarray], None],
    n_columns: int,
) -> int:
    """HARDWARE.md's stop: hold the pose in `hold` (one row of references: the measured pose,
    at rest) under impedance control while the current commands ramp linearly to zero over
    `ramp_s`; every tick is recorded. Returns the ticks it took. Faults no longer end it."""
    period = ctl.params.period_s
    n = max(1, int(round(ramp_s / period)))
    after = np.arange(1, n + 1)
    refs = replace(
        hold,
        t_s=hold.t_s[0] + after * period,
        hip_m=np.repeat(hold.hip_m[:1], n, axis=0),
        q_ref_rad=np.repeat(hold.q_ref_rad[:1], n, axis=0),
        qd_ref_radps=np.zeros((n, 3)),
    )
    rows = np.empty((n, n_columns))
    backend.run_chunk(refs, ctl, rows, scale=1.0 - after / n, until_fault=False)
    record(rows)
    return n
