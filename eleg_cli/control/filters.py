"""Discrete first-order low-pass filter used by every loop (MODEL.md 5.1)."""

import math

from numba import njit


def lowpass_coefficient(period_s: float, cutoff_Hz: float) -> float:
    """a = x/(x+1) with x = 2π Ts f_c, for y ← a u + (1 − a) y."""
    x = 2.0 * math.pi * period_s * cutoff_Hz
    return x / (x + 1.0)


@njit(cache=True, inline="always")
def lowpass_step(state, u, a):
    """The filter's next state for input u: a u + (1 − a) state."""
    return a * u + (1.0 - a) * state
