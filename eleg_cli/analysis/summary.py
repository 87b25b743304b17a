"""A run's headline numbers for summary.json (MODEL.md 4): energies, peak power, torques."""

import pandas as pd

from eleg_cli.analysis.energy import accumulate


def run_summary(df: pd.DataFrame, squat_window_s: tuple[float, float] = (80.0, 120.0)) -> dict:
    """The summary.json numbers of one run held as a table (J, W, N m, rad)."""
    return accumulate(df, squat_window_s).summary()
