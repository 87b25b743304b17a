"""Fitting a model's parameters to measured signals (`eleg identify`), whatever computes the
signals: weighted least squares (scipy's trust-region reflective solver) with a forward-difference
Jacobian whose points the caller may evaluate in parallel, the parameters' ±1σ and correlations
from that Jacobian at the optimum, and which parameters the signals cannot inform.

Each signal's residual is divided by its scale: first the sensor's resolution, then, pass after
pass, the residual RMS the last fit left on that signal (floored at the resolution). This is
feasible generalised least squares: a signal that no parameter explains (a slow drift that the
model lacks) does not outweigh the others, and the last pass's residuals have about unit variance,
so that the Jacobian's covariance is in the signals' own noise.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

Signals = np.ndarray  # (signals, samples)
Evaluate = Callable[[np.ndarray], Signals]  # parameters → simulated signals
EvaluateMany = Callable[[list[np.ndarray]], list[Signals]]  # the same, for several at once

REL_STEP = 1e-4  # forward-difference step, relative to each parameter
MAX_PASSES = 4  # reweighting passes
SCALE_CHANGE = 0.1  # passes stop once every signal's scale moved less than this (relative)
CORRELATED = 0.99  # |correlation| above which two parameters cannot be told apart
UNINFORMED = 1.0  # a ±1σ larger than this × |value|: the run does not inform the parameter


@dataclass
class Fit:
    """The outcome: values, their ±1σ and correlation (NaN where not identifiable), for each
    parameter the reason it is not identifiable (None if it is), the residual RMS of each
    signal (in its units) at the start and at the end, and the work done."""

    start: np.ndarray
    values: np.ndarray
    sigma: np.ndarray
    correlation: np.ndarray
    not_identifiable: list[str | None]
    rms_start: np.ndarray
    rms_fitted: np.ndarray
    passes: int
    evaluations: int
    message: str


def weighted_jacobian(
    x: np.ndarray, at_x: Signals, scale: np.ndarray, upper: np.ndarray, many: EvaluateMany
) -> np.ndarray:
    """d(residuals)/dx by forward differences: one step along each parameter (backwards where
    it would pass its upper bound), the points evaluated together by `many`."""
    steps = REL_STEP * np.maximum(np.abs(x), 1e-12)
    steps = np.where(x + steps > upper, -steps, steps)
    moved = many([x + np.eye(x.size)[i] * steps[i] for i in range(x.size)])
    columns = [((s - at_x) / scale[:, None]).ravel() / h for s, h in zip(moved, steps, strict=True)]
    return np.stack(columns, axis=1)


def fit_signals(
    keys: Sequence[str],
    measured: Signals,
    resolution: np.ndarray,
    x0: np.ndarray,
    bounds: tuple[np.ndarray, np.ndarray],
    evaluate: Evaluate,
    many: EvaluateMany,
) -> Fit:
    """Fit the parameters `keys` (start `x0`, within `bounds`) so that `evaluate(x)` matches
    `measured`, each signal weighted as the module says. `many` evaluates several points (the
    Jacobian's) at once: the caller runs them in parallel."""
    x0 = np.asarray(x0, float)
    upper = np.asarray(bounds[1], float)
    count = [0]
    last: dict[bytes, Signals] = {}

    def signals(x: np.ndarray) -> Signals:
        """evaluate(x), kept for the Jacobian that least_squares asks for at the same point."""
        key = np.asarray(x, float).tobytes()
        if key not in last:
            last.clear()
            last[key] = evaluate(x)
            count[0] += 1
        return last[key]

    def counted(points: list[np.ndarray]) -> list[Signals]:
        count[0] += len(points)
        return many(points)

    rms_start = rms(signals(x0) - measured)
    scale, x, passes, message = np.asarray(resolution, float), x0, 0, ""
    while passes < MAX_PASSES:
        passes += 1
        weights = scale[:, None]
        result = least_squares(
            lambda y, w=weights: ((signals(y) - measured) / w).ravel(),
            x,
            jac=lambda y, s=scale: weighted_jacobian(y, signals(y), s, upper, counted),
            bounds=bounds,
            x_scale=np.abs(x0) + 1e-12,
            method="trf",
        )
        x, message = result.x, result.message
        new_scale = np.maximum(rms(signals(x) - measured), resolution)
        settled = bool(np.all(np.abs(new_scale / scale - 1.0) < SCALE_CHANGE))
        scale = new_scale
        if settled:
            break
    J = weighted_jacobian(x, signals(x), scale, upper, counted)
    r = ((signals(x) - measured) / scale[:, None]).ravel()
    sigma, corr, reasons = uncertainty(J, r, np.maximum(np.abs(x), np.abs(x0)), keys)
    rms_fitted = rms(signals(x) - measured)
    return Fit(x0, x, sigma, corr, reasons, rms_start, rms_fitted, passes, count[0], message)


def uncertainty(
    J: np.ndarray, r: np.ndarray, magnitude: np.ndarray, keys: Sequence[str] | None = None
) -> tuple[np.ndarray, np.ndarray, list[str | None]]:
    """±1σ, correlation and the not-identifiable reasons from the weighted Jacobian `J` and
    residuals `r` at the optimum: cov = s² (JᵀJ)⁻¹ with s² = |r|²/(m − n), over the parameters
    that move the signals at all; a σ above a parameter's `magnitude` (the larger of its start
    and fitted values) means the run does not inform it. This assumes independent residuals: a
    drift correlated over many samples makes σ a lower bound. `keys` name the parameters."""
    n = magnitude.size
    keys = list(keys) if keys is not None else [f"parameter {i}" for i in range(n)]
    reasons: list[str | None] = [None] * n
    norms = np.linalg.norm(J, axis=0)
    moves = norms > 1e-12 * max(float(norms.max(initial=0.0)), 1.0)
    for i in np.flatnonzero(~moves):
        reasons[i] = "it does not change the compared signals in this run"
    sigma = np.full(n, np.nan)
    corr = np.full((n, n), np.nan)
    free = np.flatnonzero(moves)
    if free.size:
        Jf = J[:, free]
        s2 = float(r @ r) / max(r.size - free.size, 1)
        cov = np.linalg.pinv(Jf.T @ Jf) * s2
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        c = cov / np.outer(sd, sd) if np.all(sd > 0) else np.full_like(cov, np.nan)
        sigma[free] = sd
        corr[np.ix_(free, free)] = c
        for a, i in enumerate(free):
            if sd[a] > UNINFORMED * magnitude[i]:
                reasons[i] = f"this run does not inform it (±1σ {sd[a]:.3g} exceeds its value)"
            for b, j in enumerate(free):
                if b != a and abs(c[a, b]) > CORRELATED and reasons[i] is None:
                    reasons[i] = (
                        f"it cannot be told apart from {keys[j]} (correlation {c[a, b]:+.3f})"
                    )
    for i in range(n):
        if reasons[i] is not None:
            sigma[i] = np.nan
    return sigma, corr, reasons


def rms(residual: Signals) -> np.ndarray:
    """Each signal's root-mean-square over its samples."""
    return np.sqrt(np.mean(np.square(residual), axis=1))
