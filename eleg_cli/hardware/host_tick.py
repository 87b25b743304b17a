"""The host's tick on hardware, compiled: a transport's per-channel counts in; SI measurements,
freshness, drive-state and limit checks, the controller of `simulate`, clamped command counts,
the motor model's power and the samples row out (HARDWARE.md, "The run loop").

Every transport decodes its frames into the same `HostState.counts` rows (channels.py), so
counts → SI, the checks and the motor model are written once, here. The state is a tuple of
arrays allocated once per run, which the compiled code updates in place, so that a call
passes plain arrays and allocates nothing (README, "Real time" has what it costs).
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.control.controller import control_tick_into
from eleg_cli.control.records import Applied, Measurements, Setpoint
from eleg_cli.control.safety import BACKEND_FAULT, OK, measurement_fault
from eleg_cli.hardware.channels import (
    CURRENT,
    DRIVES,
    FIRST_ESB,
    FORCE,
    IMU_CHANNEL,
    JOINT,
    MOTOR,
    N_CHANNELS,
    PITCH,
    RATE,
    SLIDER,
    SLIDER_RATE,
    VALUES,
)
from eleg_cli.hardware.cia402 import State, state_code
from eleg_cli.loop import record_measured
from eleg_cli.motor import winding_voltage

STALE, EMCY, DRIVE_FAULT, HEARTBEAT_LOST, BUS_ERROR, DEADLINES, CURRENT_FAULT, DEFLECTION = range(
    BACKEND_FAULT, BACKEND_FAULT + 8
)
ENABLE_TICKS_MAX = 3  # ticks a drive may take to show Operation Enabled once commanded

# HostState.limits
STALE_MAX, DEFLECTION_MAX, CURRENT_MARGIN, I_MAX_PB, I_MAX_ESB = range(5)
PERMILLE_PER_A_PB, PERMILLE_PER_A_ESB, HEARTBEAT_TIMEOUT = range(5, 8)
# HostState.flags
ENABLED, ENABLING_TICKS, EMCY_CODE, EMCY_CHANNEL, FAULT_CODE, FAULT_INDEX = range(6)
# the backend's columns of a row, after the measured ones (names.TIMING)
PERIOD, LATENESS, ROUND_TRIP, HOST_WORK = range(4)

_OPERATION_ENABLED, _FAULT = int(State.OPERATION_ENABLED), int(State.FAULT)


class HostState(NamedTuple):
    """What the host knows of the leg between ticks; arrays only, updated in place."""

    counts: np.ndarray  # int64 (channels, VALUES): this tick's counts, as the transport read
    fresh: np.ndarray  # int64 (channels): 1 where this tick's counts came
    status: np.ndarray  # int64 (channels): statusword low byte
    present: np.ndarray  # int64 (channels): 1 for a channel this leg has
    index: np.ndarray  # int64 (channels): the joint or ESB slot a channel measures
    esb_channel: np.ndarray  # int64 (n_esb): the channel of each ESB slot
    stale: np.ndarray  # int64 (channels): ticks in a row without fresh counts
    heard: np.ndarray  # float64 (channels): perf_counter of the last heartbeat (NaN: unwatched)
    per_count: np.ndarray  # float64 (8): SI units per count (channels.JOINT ...)
    limits: np.ndarray  # float64: STALE_MAX ... HEARTBEAT_TIMEOUT
    flags: np.ndarray  # int64: ENABLED ... FAULT_INDEX
    fault_value: np.ndarray  # float64 (1): the value a latched fault is about
    timing: np.ndarray  # float64 (4): this tick's PERIOD ... HOST_WORK (s)
    q: np.ndarray  # the measurements (SI), a stale channel keeping its last values
    qd: np.ndarray
    motor: np.ndarray
    motor_rate: np.ndarray
    slider: np.ndarray
    slider_rate: np.ndarray
    force: np.ndarray
    pitch: np.ndarray  # (1)
    i_pb: np.ndarray  # measured winding currents (A) and the motor model's voltages (V)
    v_pb: np.ndarray
    i_esb: np.ndarray
    v_esb: np.ndarray
    permille: np.ndarray  # int64 (drives): the commands, ‰ of each drive's rated current


def new_host_state(
    esb_channels: list[int],
    imu: bool,
    per_count: tuple[float, ...],
    limits: tuple[float, ...],
) -> HostState:
    """The state of a leg whose ESB slots sit on `esb_channels` (with an IMU if `imu`)."""
    n = len(esb_channels)
    present = np.zeros(N_CHANNELS, np.int64)
    index = np.zeros(N_CHANNELS, np.int64)
    present[:FIRST_ESB] = 1
    index[:FIRST_ESB] = np.arange(FIRST_ESB)
    for e, c in enumerate(esb_channels):
        present[c], index[c] = 1, e
    present[IMU_CHANNEL] = int(imu)
    return HostState(
        np.zeros((N_CHANNELS, VALUES), np.int64),
        np.zeros(N_CHANNELS, np.int64),
        np.zeros(N_CHANNELS, np.int64),
        present,
        index,
        np.array(esb_channels, np.int64),
        np.zeros(N_CHANNELS, np.int64),
        np.full(N_CHANNELS, np.nan),
        np.array(per_count, float),
        np.array(limits, float),
        np.zeros(6, np.int64),
        np.zeros(1),
        np.zeros(4),
        *(np.zeros(k) for k in (3, 3, 3, 3, n, n, n, 1, 3, 3, n, n)),
        np.zeros(DRIVES, np.int64),
    )


def measurements_of(h: HostState) -> Measurements:
    """A copy of the host's measurements (for Python that keeps them past the next tick)."""
    arrays = (h.q, h.qd, h.motor, h.motor_rate, h.slider, h.slider_rate, h.force)
    return Measurements(*(a.copy() for a in arrays), float(h.pitch[0]))


@njit(cache=True, inline="always")
def latch(h, code, index, value):
    """A trip: the first one latches (with the channel or joint it concerns and its value)."""
    if h.flags[FAULT_CODE] == OK:
        h.flags[FAULT_CODE] = code
        h.flags[FAULT_INDEX] = index
        h.fault_value[0] = value


@njit(cache=True, inline="always")
def measure(h):
    """This tick's counts in SI units; a channel without fresh counts keeps its last values,
    and `limits[STALE_MAX]` ticks of that in a row trip. An EMCY trips first (it says why a
    drive faults); once enabled, a drive must show Operation Enabled (ENABLE_TICKS_MAX ticks
    after being commanded) and FAULT trips at once. Returns the `Measurements`."""
    if h.flags[EMCY_CODE] != 0:
        latch(h, EMCY, h.flags[EMCY_CHANNEL], h.flags[EMCY_CODE])
    enabled = h.flags[ENABLED] != 0
    s = h.per_count
    for c in range(N_CHANNELS):
        if h.present[c] == 0:
            continue
        if h.fresh[c] != 0:
            h.stale[c] = 0
        else:
            h.stale[c] += 1
            if h.stale[c] >= h.limits[STALE_MAX]:
                latch(h, STALE, c, h.stale[c])
            continue
        v, i = h.counts[c], h.index[c]
        if c < FIRST_ESB:
            h.q[i] = v[0] * s[JOINT]
            h.motor[i] = v[1] * s[MOTOR]
            h.qd[i] = v[2] * s[RATE]
            h.motor_rate[i] = v[3] * s[RATE]
            h.i_pb[i] = v[4] * s[CURRENT]
        elif c < IMU_CHANNEL:
            h.slider[i] = v[0] * s[SLIDER]
            h.force[i] = v[1] * s[FORCE]
            h.slider_rate[i] = v[2] * s[SLIDER_RATE]
            h.i_esb[i] = v[3] * s[CURRENT]
        else:
            h.pitch[0] = v[0] * s[PITCH]
            continue
        if enabled:
            state = state_code(h.status[c])
            if state == _FAULT:
                latch(h, DRIVE_FAULT, c, state)
            elif state != _OPERATION_ENABLED and h.flags[ENABLING_TICKS] > ENABLE_TICKS_MAX:
                latch(h, DRIVE_FAULT, c, state)
    if enabled:
        h.flags[ENABLING_TICKS] += 1
    return Measurements(
        h.q, h.qd, h.motor, h.motor_rate, h.slider, h.slider_rate, h.force, h.pitch[0]
    )


@njit(cache=True, inline="always")
def check_link_and_limits(h, now_s):
    """The checks of a running leg: heartbeats (where watched) within their timeout, SEA
    deflection within its maximum, measured currents within their margin."""
    if h.flags[ENABLED] != 0:
        for c in range(N_CHANNELS):
            silent = now_s - h.heard[c]
            if h.present[c] != 0 and silent > h.limits[HEARTBEAT_TIMEOUT]:  # NaN: unwatched
                latch(h, HEARTBEAT_LOST, c, silent)
    worst, joint = -1.0, 0
    for j in range(h.q.shape[0]):
        d = abs(h.motor[j] - h.q[j])
        if d > worst:
            worst, joint = d, j
    if worst > h.limits[DEFLECTION_MAX]:
        latch(h, DEFLECTION, joint, worst)
    for j in range(h.i_pb.shape[0]):
        if abs(h.i_pb[j]) > h.limits[CURRENT_MARGIN] * h.limits[I_MAX_PB]:
            latch(h, CURRENT_FAULT, j, h.i_pb[j])
            break
    for e in range(h.i_esb.shape[0]):
        if abs(h.i_esb[e]) > h.limits[CURRENT_MARGIN] * h.limits[I_MAX_ESB]:
            latch(h, CURRENT_FAULT, FIRST_ESB + e, h.i_esb[e])
            break


@njit(cache=True, inline="always")
def permille(current_A, limit_A, permille_per_A):
    """A current command clamped to its limit (NaN: none), in ‰ of the rated current, rounded
    half to even and saturated to int16, as the drives take it."""
    amps = 0.0 if current_A != current_A else max(-limit_A, min(limit_A, current_A))
    return max(-32768, min(32767, int(np.rint(amps * permille_per_A))))


@njit(cache=True, inline="always")
def command(h, out, scale):
    """The controller's currents (times `scale`: the controlled stop's ramp) as drive counts."""
    for j in range(out.i_pb_A.shape[0]):
        out.i_pb_A[j] *= scale
        h.permille[j] = permille(out.i_pb_A[j], h.limits[I_MAX_PB], h.limits[PERMILLE_PER_A_PB])
    for e in range(out.i_esb_A.shape[0]):
        out.i_esb_A[e] *= scale
        h.permille[h.esb_channel[e]] = permille(
            out.i_esb_A[e], h.limits[I_MAX_ESB], h.limits[PERMILLE_PER_A_ESB]
        )


@njit(cache=True, inline="always")
def delivered(h, ap):
    """What the drives delivered: the measured winding currents, with v = R i + kₑ ω from the
    motor model (the paper's electrical power, as in a simulated run)."""
    pb_bemf = ap.pb_torque_constant * ap.pb_gear_ratio
    esb_bemf = ap.esb_torque_constant * ap.esb_ratio
    for j in range(h.i_pb.shape[0]):
        h.v_pb[j] = winding_voltage(h.i_pb[j], ap.pb_resistance, pb_bemf, h.motor_rate[j])
    for e in range(h.i_esb.shape[0]):
        h.v_esb[e] = winding_voltage(h.i_esb[e], ap.esb_resistance, esb_bemf, h.slider_rate[e])
    return Applied(h.i_pb, h.v_pb, h.i_esb, h.v_esb)


# Compiled on its own, not inlined: both transports' ticks share it (and its cache entry), and
# numba copies an inlined body whole into each caller, which cost seconds of a first compile.
# It allocates nothing and returns scalars, so it runs without numba's reference counting:
# no atomic increment and decrement for each array it touches, and half the code to compile.
@njit(cache=True, _nrt=False)
def host_tick(k, refs, scale, now_s, h, ctl, out, row):
    """One tick of the running leg, after the transport put its counts in `h`: measure, check,
    control (`simulate`'s controller), command, record `row` (the measured columns, then
    h.timing). `refs` = (t, hip, q_ref, qd_ref) arrays, tick k; `ctl` = the loop's Controller.
    Returns (fault code, index): the backend's latched trip, else the measurements' own."""
    t, hip, q_ref, qd_ref = refs
    cp, cs, limits, ap = ctl
    meas = measure(h)
    check_link_and_limits(h, now_s)
    sp = Setpoint(q_ref[k], qd_ref[k])
    control_tick_into(meas, sp, cp, cs, out)
    command(h, out, scale)
    applied = delivered(h, ap)
    c = record_measured(row, t[k], hip[k], sp, meas, out, applied, cs.pretension_ref, ap)
    for i in range(4):
        row[c + i] = h.timing[i]
    if h.flags[FAULT_CODE] != OK:
        return h.flags[FAULT_CODE], h.flags[FAULT_INDEX]
    return measurement_fault(meas, limits)
