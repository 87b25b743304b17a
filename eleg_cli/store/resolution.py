"""What a stored signal keeps: its value rounded to a quantum of its unit, then to float32.

Each quantum is a power of two, at least 16× finer than the leg's sensors resolve (the shipped
hardware config's scaling), so no measurement loses anything; a value on that grid has its low
mantissa bits zero, which zstd stores in fewer bytes than float32 noise (digits of 1e-12 rad on
a 1e-3 rad deflection, far below any sensor). Electrical signals (W, V, A) keep what float32
keeps, relative precision down to zero, because analyses multiply and sum them: P = v i is
checked to 1e-5, and the energy balance ∫(v i − R i² − kₑ ω i) dt closes to 1e-6 J over a run,
which is also why the rates (rad/s, m/s) get quanta far finer than their sensors. Time (`t_s`)
is stored exactly (float64).
"""

import numpy as np

from eleg_cli import names

FLOAT32 = 2.0**-149  # float32's finest step: every float32 is on this grid, nothing is rounded
# unit → (quantum, the finest step the leg's sensors give, for the docs and the test that keeps
# every quantum far finer)
QUANTA: dict[str, tuple[float, float]] = {
    "rad": (2.0**-24, 1.2e-6),  # 6e-8 rad; motor encoder 1.2e-6 rad, output encoder 6e-6 rad
    "rad/s": (2.0**-24, 1e-3),  # 6e-8 rad/s; drives report 1 mrad/s
    "N m": (2.0**-18, 1e-3),  # 3.8e-6 N m; from 1.2e-6 rad deflections, ~1 mN m
    "N": (2.0**-14, 1e-3),  # 6.1e-5 N; tendon force in mN
    "m": (2.0**-28, 1e-7),  # 3.7e-9 m; slider 0.1 µm
    "m/s": (2.0**-32, 1e-5),  # 2.3e-10 m/s; slider velocity 10 µm/s
    "A": (FLOAT32, 1e-3),  # float32; current actual in mA
    "V": (FLOAT32, 1e-2),  # float32; a drive knows its output voltage to ~10 mV
    "W": (FLOAT32, 1e-3),  # float32
    "s": (2.0**-34, 1e-9),  # 5.8e-11 s; a tick's period and lateness come from a ns clock
}


def quanta(signals: list[str]) -> np.ndarray:
    """The quantum of each signal column (not `t_s`, which is stored exactly)."""
    return np.array([QUANTA[names.unit_of(c)][0] for c in signals])


def quantize(values: np.ndarray, quantum: np.ndarray) -> np.ndarray:
    """`values` rounded to the nearest multiple of `quantum` (broadcast; every quantum a
    power of two, so scaling is exact), as float32. NaN and ±inf stay what they are."""
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's values stay huge
        return (np.rint(values / quantum) * quantum).astype(np.float32, order="C")
