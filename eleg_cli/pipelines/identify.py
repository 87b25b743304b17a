"""`eleg identify`: fit the plant's parameters to a measured run (simulated or hardware).

The run is replayed: its profile under its own controller config (what the controller
believed), with the plant's fitted keys free, from rest at the first pose to the window's end.
The joint and motor angles, the currents and the pretensions are compared over the window
(analysis/identification.py fits them), the Jacobian's points running on a Dask cluster (the
sweep's: a local one, or `--scheduler`). Writes a `…_identify` directory: the parameter and
residual tables, the energies, `fitted.toml` (the run's config with the fitted values), a
figure, and the replay of the fitted plant as a run directory of its own.
"""

import contextlib
import difflib
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from eleg_cli import names
from eleg_cli.analysis.identification import Fit, fit_signals
from eleg_cli.config.loader import (
    PLANT_TABLES,
    dotted_values,
    dump_toml,
    parse_toml,
    validate,
    validate_config,
    with_values,
)
from eleg_cli.config.schema import Config, Profile
from eleg_cli.errors import ElegError
from eleg_cli.model.params import esb_slots
from eleg_cli.pipelines.recording import RunSettings, finite_or_none
from eleg_cli.pipelines.sweep.run import capped_workers, open_client, quiet_shutdown
from eleg_cli.report.identify_figures import measured_vs_replayed
from eleg_cli.report.output import save_figure
from eleg_cli.sim.simulator import Simulation
from eleg_cli.store import layout
from eleg_cli.store.rundir import RunDir
from eleg_cli.store.runs import open_run

MIN_SAMPLES_S = 2.0  # a shorter run (or window) informs nothing
FITTED = "fitted.toml"
PARAMETERS = "parameters.parquet"
RESIDUALS = "residuals.parquet"
# a simulated run has no encoders: the resolution of the shipped drives' (hardware/*.toml)
NOMINAL_RESOLUTION = {"joint": 1 / 166886.0, "motor": 1 / 834433.0, "current": 1e-3, "slider": 1e-7}


class IdentifyError(ElegError):
    """A run, key, bound or window that cannot be fitted; nothing is written."""

    exit_code = 2


def compared_signals(slots: tuple[str, ...]) -> list[tuple[str, str]]:
    """(column, sensor kind) of the signals compared: joint and motor angles and PB currents
    per joint, ESB current and slider (pretension) per tendon."""
    out = [(f"q_{j}_rad", "joint") for j in names.JOINTS]
    out += [(f"theta_m_{j}_rad", "motor") for j in names.JOINTS]
    out += [(f"i_pb_{j}_A", "current") for j in names.JOINTS]
    out += [(f"i_esb_{s}_A", "current") for s in slots]
    out += [(f"p_{s}_m", "slider") for s in slots]
    return out


def sensor_resolution(run_path: Path) -> dict[str, float]:
    """Per sensor kind, one count: from the run's hardware.toml if it has one."""
    hw = run_path / "hardware.toml"
    if not hw.is_file():
        return dict(NOMINAL_RESOLUTION)
    sc = parse_toml(layout.read_text(hw), str(hw)).get("scaling", {})
    keys = {
        "joint": "joint_counts_per_rad",
        "motor": "motor_counts_per_rad",
        "current": "current_counts_per_A",
        "slider": "slider_counts_per_m",
    }
    return {
        kind: 1.0 / float(sc[k]) if k in sc else NOMINAL_RESOLUTION[kind]
        for kind, k in keys.items()
    }


def schema_bounds(config: Config, key: str) -> tuple[float, float]:
    """The interval the schema allows a number at dotted `key` (an open end taken as the
    solver's bound: a replay exactly there fails to validate, and the solver steps back)."""
    *tables, field = key.split(".")
    node = config
    for part in tables:
        node = node[part] if isinstance(node, dict) else getattr(node, part)
    lo, hi = -math.inf, math.inf
    for m in type(node).model_fields[field].metadata:
        for name in ("gt", "ge"):
            if getattr(m, name, None) is not None:
                lo = max(lo, float(getattr(m, name)))
        for name in ("lt", "le"):
            if getattr(m, name, None) is not None:
                hi = min(hi, float(getattr(m, name)))
    return lo, hi


def check_keys(config: Config, keys: list[str], bounds: list[str]) -> tuple[np.ndarray, ...]:
    """(start values, lower, upper) of the fitted keys; IdentifyError for a key that is not a
    number of the plant, or a --bounds that is not LO:HI around its start."""
    values = dotted_values(config)
    if not keys:
        raise IdentifyError("--fit: name at least one plant key, e.g. --fit leg.trunk.mass_kg")
    if len(set(keys)) != len(keys):
        raise IdentifyError(f"--fit: a key is given twice ({', '.join(keys)})")
    for key in keys:
        if key.split(".")[0] not in PLANT_TABLES:
            raise IdentifyError(
                f"--fit {key}: identify fits the plant ({', '.join(PLANT_TABLES)}); this key "
                "is the controller's or the run's"
            )
        if key not in values and any(k.startswith(f"{key}.") for k in values):
            raise IdentifyError(f"--fit {key}: a table, not a number: name one of its keys")
        if key not in values:
            near = difflib.get_close_matches(key, list(values), n=1)
            hint = f" (did you mean {near[0]}?)" if near else ""
            raise IdentifyError(f"--fit {key}: unknown key in this run's config{hint}")
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise IdentifyError(f"--fit {key}: not a number in this run's config ({v!r})")
    x0 = np.array([float(values[k]) for k in keys])
    lower, upper = zip(*(schema_bounds(config, k) for k in keys), strict=True)
    lower, upper = np.array(lower), np.array(upper)
    for text in bounds:
        key, sep, span = text.partition("=")
        lo, colon, hi = span.partition(":")
        if not sep or not colon or key not in keys:
            raise IdentifyError(f"--bounds {text}: expected KEY=LO:HI with KEY one of --fit")
        try:
            lo_v, hi_v = float(lo), float(hi)
        except ValueError:
            raise IdentifyError(f"--bounds {text}: LO and HI must be numbers") from None
        i = keys.index(key)
        if not (lo_v < x0[i] < hi_v) or not (math.isfinite(lo_v) and math.isfinite(hi_v)):
            raise IdentifyError(
                f"--bounds {text}: expected finite LO < {x0[i]:g} (the run's value) < HI"
            )
        lower[i], upper[i] = max(lower[i], lo_v), min(upper[i], hi_v)
    return x0, lower, upper


@dataclass(frozen=True)
class Replay:
    """What reproduces a run: its config's data (the controller's), the profile, the ticks up
    to the window's end, and the compared columns; picklable, for the cluster's workers."""

    data: dict
    config: Config
    profile: Profile
    keys: tuple[str, ...]
    end_s: float
    window: slice  # ticks compared
    columns: tuple[str, ...]

    def plant(self, x: np.ndarray) -> Config:
        values = {k: float(v) for k, v in zip(self.keys, x, strict=True)}
        return validate_config(with_values(self.data, values, "identify"), "the fitted plant")

    def rows(self, x: np.ndarray) -> pd.DataFrame | None:
        """Every sample of the replay with the plant at `x`; None if it cannot run it (a leg
        that cannot stand, a fault before the window's end)."""
        try:
            sim = Simulation(self.config, self.profile, self.end_s, self.plant(x))
        except ElegError:
            return None
        result = sim.run()
        return result.to_pandas() if result.completed else None

    def signals(self, x: np.ndarray) -> np.ndarray:
        """(compared signals, window samples); NaN where the replay cannot run."""
        rows = self.rows(x)
        n = self.window.stop - self.window.start
        if rows is None:
            return np.full((len(self.columns), n), np.nan)
        return rows[list(self.columns)].to_numpy()[self.window].T


def replay_signals(replay: Replay, x: np.ndarray) -> np.ndarray:
    """What a cluster worker runs: one replay's signals."""
    return replay.signals(x)


@dataclass
class MeasuredRun:
    """A run as identify reads it: its config data, profile, measured profile samples."""

    path: Path
    data: dict
    config: Config
    profile: Profile
    samples: pd.DataFrame  # the profile's ticks only (no start ramp, no controlled stop)
    period_s: float


def read_measured(path: Path) -> MeasuredRun:
    """The run at `path`; IdentifyError (or its config's ConfigError) when it cannot be fitted."""
    run = open_run(path)
    config_path = path / layout.CONFIG
    data = parse_toml(layout.read_text(config_path), str(config_path))
    if not data.get("esb", True):  # a run without tendons records `esb = {}`
        del data["esb"]
    if run.profile_text is None:
        raise IdentifyError(f"{path}: {layout.PROFILE} is missing: the profile cannot be replayed")
    profile = validate(Profile, parse_toml(run.profile_text, "profile"), str(path / layout.PROFILE))
    meta = run.metadata
    first = int(meta.get("start_ramp_ticks") or 0)
    n = int(meta.get("profile_ticks") or meta.get("ticks") or 0)
    samples = run.samples().iloc[first : first + n].reset_index(drop=True)
    period = run.config.simulation.control_period_s
    if len(samples) * period < MIN_SAMPLES_S:
        raise IdentifyError(
            f"{path}: {len(samples) * period:.3f} s of profile samples; identify needs at "
            f"least {MIN_SAMPLES_S:g} s"
        )
    return MeasuredRun(path, data, run.config, profile, samples, period)


def parse_window(text: str | None, measured: MeasuredRun) -> slice:
    """--window START:END (s of the profile) as ticks, inside the run and ≥ MIN_SAMPLES_S."""
    n = len(measured.samples)
    end_of_run = n * measured.period_s
    if text is None:
        return slice(0, n)
    start, colon, end = text.partition(":")
    try:
        t0, t1 = float(start or 0.0), float(end) if end else end_of_run
    except ValueError:
        t0 = t1 = math.nan
    if not colon or not (0.0 <= t0 < t1 <= end_of_run + 1e-9):
        raise IdentifyError(
            f"--window {text}: expected START:END in seconds with 0 ≤ START < END ≤ "
            f"{end_of_run:g} (the run's profile samples)"
        )
    if t1 - t0 < MIN_SAMPLES_S:
        raise IdentifyError(f"--window {text}: at least {MIN_SAMPLES_S:g} s are needed")
    return slice(round(t0 / measured.period_s), min(round(t1 / measured.period_s), n))


@dataclass
class IdentifyOutcome:
    run: RunDir
    summary: dict
    fit: Fit


def energy_J(rows: pd.DataFrame, window: slice, period_s: float) -> float:
    """Consumed electrical energy over the window's ticks (positive power only)."""
    return float(rows["power_positive_W"].to_numpy()[window].sum() * period_s)


def identify(
    path: Path,
    keys: list[str],
    bounds: list[str],
    window_text: str | None,
    settings: RunSettings,
    scheduler: str | None = None,
    workers: int | None = None,
) -> IdentifyOutcome:
    """Check everything (nothing is written on bad input), fit, then write the directory."""
    measured = read_measured(path)
    x0, lower, upper = check_keys(measured.config, keys, bounds)
    window = parse_window(window_text, measured)
    columns, kinds = zip(*compared_signals(esb_slots(measured.config)), strict=True)
    resolution = sensor_resolution(path)
    replay = Replay(
        measured.data,
        measured.config,
        measured.profile,
        tuple(keys),
        window.stop * measured.period_s,
        window,
        tuple(columns),
    )
    target = measured.samples[list(columns)].to_numpy()[window].T
    if not np.isfinite(target).all():  # a run that failed may end in NaN (its cause)
        first = int(np.argmin(np.isfinite(target).all(axis=0))) + window.start
        raise IdentifyError(
            f"{path}: non-finite measured samples from t = {first * measured.period_s:.3f} s: "
            "fit a --window that ends before"
        )
    if replay.rows(x0) is None:
        raise IdentifyError(f"{path}: the run's own config cannot replay its profile")
    started = time.perf_counter()
    noise = np.array([resolution[k] for k in kinds])
    with replays(replay, scheduler, capped_workers(workers, len(keys))) as many:
        fit = fit_signals(keys, target, noise, x0, (lower, upper), replay.signals, many)
    fit_s = time.perf_counter() - started
    return write_identify(measured, replay, fit, (lower, upper), fit_s, settings)


@contextlib.contextmanager
def replays(replay: Replay, scheduler: str | None, workers: int):
    """`many(points)`: the replays of several points at once, on a Dask cluster (the local one
    of `workers` processes, or `scheduler`'s); in this process when one local worker is all
    there would be (a single key's Jacobian is one replay: a cluster would only add its start)."""
    if scheduler is None and workers == 1:
        yield lambda points: [replay.signals(x) for x in points]
        return
    client, cluster = open_client(scheduler, workers)
    try:
        on_cluster = client.scatter(replay, broadcast=True)
        yield lambda points: client.gather(
            client.map(replay_signals, [on_cluster] * len(points), points, pure=False)
        )
    finally:
        with quiet_shutdown():
            client.close()
            if cluster is not None:
                cluster.close()


def fitted_values(fit: Fit) -> np.ndarray:
    """The fitted values, the start value where a parameter is not identifiable."""
    ok = np.array([r is None for r in fit.not_identifiable])
    return np.where(ok, fit.values, fit.start)


def write_identify(
    measured: MeasuredRun, replay: Replay, fit: Fit, bounds, fit_s: float, settings: RunSettings
) -> IdentifyOutcome:
    """The `…_identify` directory: tables, fitted.toml, figure, the fitted replay run."""
    from eleg_cli.pipelines.simulate import run_simulation

    keys, period, window = list(replay.keys), measured.period_s, replay.window
    values = fitted_values(fit)
    before, after = replay.rows(fit.start), replay.rows(values)
    run = RunDir.create(settings.out_root, measured.config.name, "identify", settings.command)
    try:
        fitted_path = run.write(FITTED, fitted_config(measured, replay, values, run))
        replay_settings = RunSettings(run.path, settings.command, replay.end_s, "fitted replay")
        replayed = run_simulation(
            measured.config, measured.profile, replay_settings, replay.plant(values)
        )
        parameters = parameter_table(keys, fit, values, bounds)
        pq.write_table(
            pa.Table.from_pandas(parameters, preserve_index=False), run.path / PARAMETERS
        )
        residuals = pd.DataFrame(
            {
                "signal": list(replay.columns),
                "rms_start": fit.rms_start,
                "rms_fitted": fit.rms_fitted,
            }
        )
        pq.write_table(pa.Table.from_pandas(residuals, preserve_index=False), run.path / RESIDUALS)
        t = measured.samples[names.TIME].to_numpy()[window]
        cols = list(replay.columns)
        every = max(1, t.size // 5000)  # a drawing, not the data
        figure = measured_vs_replayed(
            t[::every],
            cols,
            measured.samples[cols].to_numpy()[window][::every].T,
            before[cols].to_numpy()[window][::every].T,
            after[cols].to_numpy()[window][::every].T,
            f"{measured.path.name}: measured and replayed",
        )
        figures = save_figure(figure, run.path / "figures", "measured_vs_replayed")
        summary = {
            "status": "completed",
            "measured_run": str(measured.path),
            "window_s": [window.start * period, window.stop * period],
            "parameters": {
                row["key"]: {k: _finite(row[k]) for k in ("start", "fitted", "sigma")}
                | {
                    "lower": _finite(row["lower"]),
                    "upper": _finite(row["upper"]),
                    "not_identifiable": row["not_identifiable"],
                    "at_bound": bool(row["at_bound"]),
                    "correlation": {o: _finite(row[f"correlation_{o}"]) for o in keys},
                }
                for row in parameters.to_dict("records")
            },
            "residual_rms": {
                c: {"start": float(a), "fitted": float(b)}
                for c, a, b in zip(replay.columns, fit.rms_start, fit.rms_fitted, strict=True)
            },
            "energy_consumed_J": {
                "measured": energy_J(measured.samples, window, period),
                "run_config": energy_J(before, window, period),
                "fitted_plant": energy_J(after, window, period),
            },
            "solver": {
                "passes": fit.passes,
                "evaluations": fit.evaluations,
                "message": fit.message,
                "wall_s": fit_s,
            },
            "fitted_config": str(fitted_path),
            "replay_run": str(replayed.run.path),
            "figures": [f"figures/{f}" for f in figures],
        }
        summary = finite_or_none(summary)
        run.write_json(layout.SUMMARY, summary)
        run.finish("completed")
    except OSError as e:
        raise run.fail_writing(e) from None
    except BaseException as e:
        run.finish("failed", f"{type(e).__name__}: {e}")
        raise
    return IdentifyOutcome(run, summary, fit)


def fitted_config(measured: MeasuredRun, replay: Replay, values: np.ndarray, run: RunDir) -> str:
    """The run's config with the fitted values, its profile copied beside it (profile.toml):
    what `eleg simulate --config fitted.toml` takes."""
    run.write(layout.PROFILE, layout.read_text(measured.path / layout.PROFILE))
    data = with_values(replay.data, dict(zip(replay.keys, map(float, values), strict=True)), FITTED)
    data["simulation"] = {**data.get("simulation", {}), "profile": layout.PROFILE}
    data["description"] = f"{measured.config.description} (fitted to {measured.path.name})"
    return dump_toml(validate_config(data, FITTED))


def parameter_table(keys: list[str], fit: Fit, values: np.ndarray, bounds) -> pd.DataFrame:
    """One row per parameter: start, fitted (NaN if not identifiable), σ, bounds, reason and
    its correlation with each parameter."""
    identifiable = np.array([r is None for r in fit.not_identifiable])
    table = pd.DataFrame(
        {
            "key": keys,
            "start": fit.start,
            "fitted": np.where(identifiable, values, np.nan),
            "sigma": fit.sigma,
            "lower": bounds[0],
            "upper": bounds[1],
            "not_identifiable": fit.not_identifiable,
            "at_bound": at_bound(values, fit.start, bounds),
        }
    )
    for j, key in enumerate(keys):
        table[f"correlation_{key}"] = fit.correlation[:, j]
    return table


def at_bound(values: np.ndarray, start: np.ndarray, bounds) -> np.ndarray:
    """Whether each value stopped at a bound (within 1e-6 of its size): its σ from the
    Jacobian then says little."""
    near = 1e-6 * np.maximum(np.abs(values), np.abs(start))
    return (np.abs(values - bounds[0]) <= near) | (np.abs(values - bounds[1]) <= near)


def _finite(x) -> float | None:
    return float(x) if x is not None and np.isfinite(x) else None
