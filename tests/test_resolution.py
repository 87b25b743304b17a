"""What a stored signal keeps (store/resolution.py): a power-of-two quantum per unit, finer than
the shipped leg's sensors resolve, and every stored value within half a quantum of the run's."""

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from eleg_cli import names
from eleg_cli.store.resolution import QUANTA, quanta, quantize
from eleg_cli.store.tables import samples_schema, write_part

SLOTS = ("ankle", "knee")
HARDWARE = Path(__file__).parent.parent / "configs" / "hardware" / "eleg-can.toml"


def test_every_quantum_is_a_power_of_two_16_times_finer_than_the_sensors_or_more():
    scaling = tomllib.loads(HARDWARE.read_text())["scaling"]
    sensors = {  # the finest step each unit is measured in on the shipped leg
        "rad": 1 / max(scaling["joint_counts_per_rad"], scaling["motor_counts_per_rad"]),
        "rad/s": 1 / scaling["velocity_counts_per_radps"],
        "m": 1 / scaling["slider_counts_per_m"],
        "m/s": 1 / scaling["slider_velocity_counts_per_mps"],
        "N": 1 / scaling["force_counts_per_N"],
        "A": 1 / scaling["current_counts_per_A"],
    }
    for unit, (quantum, resolution) in QUANTA.items():
        assert np.log2(quantum) == round(np.log2(quantum)), unit  # scaling by it is exact
        assert quantum <= resolution / 16, unit
        if unit in sensors:
            assert resolution == pytest.approx(sensors[unit], rel=0.01), unit
    used = {names.unit_of(c) for c in names.columns(SLOTS, with_truth=True)[1:]}
    assert used <= set(QUANTA)


def test_a_stored_value_is_the_nearest_multiple_of_its_quantum(tmp_path, rng):
    columns = names.columns(SLOTS, with_truth=True)
    n = 2000
    rows = rng.normal(0.0, 1.0, (n, len(columns))) * rng.choice([1e-4, 1.0, 300.0], len(columns))
    rows[:, 0] = np.arange(n) * 1e-3
    rows[5, 3] = np.nan  # what is not finite stays so (a failed run's end)
    write_part(tmp_path, 0, rows, samples_schema(columns, {}), 0)
    stored = pd.read_parquet(tmp_path).drop(columns="time_utc")
    assert stored.columns.tolist() == columns
    assert (stored[names.TIME].to_numpy() == rows[:, 0]).all()  # time exactly
    q = quanta(columns[1:])
    values = stored.to_numpy()[:, 1:].astype(np.float64)
    original = rows[:, 1:]
    finite = np.isfinite(original)
    assert np.isnan(values[5, 2])
    # within half a quantum, and half a float32 step where a value has more than 2^24 quanta
    float32_step = np.spacing(np.abs(original).astype(np.float32)).astype(np.float64)
    half_step = q / 2 + float32_step / 2 * (np.abs(original) > q * 2**24)
    assert (np.abs(values - original)[finite] <= half_step[finite]).all()
    small = finite & (np.abs(original) < q * 2**23)  # on the grid: a whole number of quanta
    assert (np.mod(values / q, 1.0)[small] == 0).all()


def test_quantize_rounds_to_nearest_and_keeps_sign_and_specials():
    q = np.array([0.25])
    got = quantize(np.array([[0.1], [0.13], [-0.13], [np.nan], [-np.inf], [1e300]]), q)
    assert got.dtype == np.float32
    assert got[:3, 0].tolist() == [0.0, 0.25, -0.25]
    assert np.isnan(got[3, 0]) and got[4, 0] == -np.inf and got[5, 0] == np.inf


def test_sums_over_a_long_run_keep_their_digits(rng):
    """Rounding errs by half a quantum at most and not in one direction: the energy of 140 000
    ticks of a smooth power is unchanged far below the 1e-6 relative the tests ask of it."""
    t = np.arange(140_000) * 1e-3
    power = 40 + 35 * np.sin(0.3 * t) + 5 * np.sin(7.1 * t + 0.4)
    stored = quantize(power[None, :], np.array([[QUANTA["W"][0]]]))[0].astype(np.float64)
    exact = 1e-3 * np.clip(power, 0, None).sum()
    assert abs(1e-3 * np.clip(stored, 0, None).sum() - exact) < 1e-6 * exact
    assert pa.array(stored.astype(np.float32)).type == pa.float32()
