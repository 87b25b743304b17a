"""Discrete first-order low-pass filter used by every loop (MODEL.md 5.1)."""

import math

from numba import njit


def lowpass_coefficient(period_s: float, cutoff_Hz: float) -> float:
    """a = x/(x+1) with x = 2π Ts f_c, for y ← a u + (1 − a) y."""
    x = 2.0 * math.pi * period_s * cutoff_Hz
    return x / (x + 1.0)


@njit(cache=True)
def lowpass_update(state, u, a):
    """Filter the array u into `state` in place and return it."""
    for i in range(state.shape[0]):
        state[i] = a * u[i] + (1.0 - a) * state[i]
    return state
