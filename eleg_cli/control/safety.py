"""Limits checked on the measurements every tick (MODEL.md 2.5, 3.2): the same on every backend.

A trip is a (code, index) pair so that the compiled loops can return it; `describe_fault`
turns it into the sentence a user reads.
"""

from typing import NamedTuple

import numpy as np
from numba import njit

from eleg_cli.config.schema import Config
from eleg_cli.names import ESB_SLOTS, JOINTS

OK, NOT_FINITE, FELL, JOINT_LIMIT, PRETENSION_RANGE = range(5)
BACKEND_FAULT = 100  # codes from here on are a backend's own (Backend.describe_fault)


class SafetyLimits(NamedTuple):
    q_min: np.ndarray  # (3) rad
    q_max: np.ndarray  # (3) rad
    pretension_min: np.ndarray  # (n) m
    pretension_max: np.ndarray  # (n) m


def safety_limits(config: Config) -> SafetyLimits:
    """Joint limits and ESB pretension ranges of a config; leaving one ends the run."""
    lim = config.leg.joint_limits_deg
    esbs = [config.esb[e] for e in ESB_SLOTS if e in config.esb]
    return SafetyLimits(
        np.radians([getattr(lim, j)[0] for j in JOINTS]),
        np.radians([getattr(lim, j)[1] for j in JOINTS]),
        np.array([e.pretension_range_m[0] for e in esbs], dtype=float),
        np.array([e.pretension_range_m[1] for e in esbs], dtype=float),
    )


@njit(cache=True, inline="always")
def _nan_if_not_finite(x) -> float:
    """0.0 if every entry of x is finite, else NaN: x·0 is NaN for ±inf and NaN. Branch-free,
    so the check of every measurement costs a few ns a tick."""
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i] * 0.0
    return s


@njit(cache=True, inline="always")
def measurement_fault(meas, limits):
    """(code, index) of the first limit the measurements break, (OK, −1) if none."""
    m = meas
    zero = (
        _nan_if_not_finite(m.q_rad)
        + _nan_if_not_finite(m.qd_radps)
        + _nan_if_not_finite(m.motor_rad)
        + _nan_if_not_finite(m.motor_radps)
        + _nan_if_not_finite(m.slider_m)
        + _nan_if_not_finite(m.slider_mps)
        + _nan_if_not_finite(m.tendon_force_N)
        + m.foot_pitch_rad * 0.0
    )
    if zero != 0.0:  # NaN compares unequal
        return NOT_FINITE, -1
    if abs(meas.foot_pitch_rad) > np.pi / 2:
        return FELL, 2
    for j in range(meas.q_rad.shape[0]):
        if meas.q_rad[j] < limits.q_min[j] or meas.q_rad[j] > limits.q_max[j]:
            return JOINT_LIMIT, j
    for e in range(meas.slider_m.shape[0]):
        p = meas.slider_m[e]
        if p < limits.pretension_min[e] or p > limits.pretension_max[e]:
            return PRETENSION_RANGE, e
    return OK, -1


def describe_fault(code, index, meas, limits, esb_slots) -> str:
    """The fault as a user reads it, with the measured value and the limit it broke."""
    if code == NOT_FINITE:
        return "a measurement became non-finite (NaN or inf)"
    if code == FELL:
        return f"the foot fell over (pitch {np.degrees(meas.foot_pitch_rad):.1f}°, beyond ±90°)"
    if code == JOINT_LIMIT:
        lo, hi = np.degrees(limits.q_min[index]), np.degrees(limits.q_max[index])
        return (
            f"{JOINTS[index]} angle {np.degrees(meas.q_rad[index]):.2f}° left its "
            f"limits [{lo:.1f}°, {hi:.1f}°]"
        )
    if code == PRETENSION_RANGE:
        return (
            f"{esb_slots[index]} ESB pretension {meas.slider_m[index] * 1000:.1f} mm left its "
            f"range [{limits.pretension_min[index] * 1000:.0f}, "
            f"{limits.pretension_max[index] * 1000:.0f}] mm"
        )
    raise ValueError(f"unknown fault code {code}")
