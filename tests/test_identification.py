"""The fit behind `eleg identify` on models whose answer is known: a linear model (its
covariance is exact), a parameter that changes nothing, two that only act as their sum."""

import numpy as np
import pytest

from eleg_cli.analysis.identification import fit_signals, uncertainty

T = np.linspace(0.0, 1.0, 400)


def many(evaluate):
    return lambda points: [evaluate(p) for p in points]


def test_a_linear_model_with_noise_is_fitted_with_its_textbook_sigma():
    """signals = a·sin + b·t: least squares has the closed form, and σ = σ_noise √diag((AᵀA)⁻¹)."""
    rng = np.random.default_rng(3)
    basis = np.stack([np.sin(6 * T), T])
    truth, noise = np.array([2.0, -0.5]), 0.01

    def evaluate(x):
        return (x @ basis)[None, :]

    measured = evaluate(truth) + rng.normal(0.0, noise, T.size)
    bounds = (np.full(2, -10.0), np.full(2, 10.0))
    fit = fit_signals(
        ["a", "b"],
        measured,
        np.array([1e-3]),
        np.array([1.0, 1.0]),
        bounds,
        evaluate,
        many(evaluate),
    )
    exact = np.linalg.lstsq(basis.T, measured[0], rcond=None)[0]
    np.testing.assert_allclose(fit.values, exact, rtol=1e-6)
    residual = measured[0] - exact @ basis
    s2 = residual @ residual / (T.size - 2)
    expected = np.sqrt(np.diag(np.linalg.inv(basis @ basis.T)) * s2)
    np.testing.assert_allclose(fit.sigma, expected, rtol=1e-3)
    assert fit.not_identifiable == [None, None]
    assert fit.rms_fitted[0] < fit.rms_start[0]
    assert fit.rms_fitted[0] == pytest.approx(noise, rel=0.15)


def test_a_parameter_that_changes_nothing_is_not_identifiable_and_keeps_its_start():
    def evaluate(x):
        return (x[0] * np.sin(6 * T))[None, :]  # x[1] is never used

    measured = evaluate(np.array([2.0, 0.0]))
    bounds = (np.zeros(2), np.full(2, 10.0))
    fit = fit_signals(
        ["a", "unused"],
        measured,
        np.array([1e-3]),
        np.array([1.0, 3.0]),
        bounds,
        evaluate,
        many(evaluate),
    )
    assert fit.values[0] == pytest.approx(2.0, rel=1e-6)
    assert fit.values[1] == 3.0
    assert fit.not_identifiable[0] is None
    assert "does not change" in fit.not_identifiable[1]
    assert np.isnan(fit.sigma[1])


def test_two_parameters_that_act_only_as_their_sum_cannot_be_told_apart():
    J = np.stack([T, T * (1 + 1e-9)], axis=1)
    _, corr, reasons = uncertainty(J, np.ones(T.size) * 1e-3, np.array([1.0, 1.0]), ["a", "b"])
    assert abs(corr[0, 1]) > 0.99
    assert "cannot be told apart from b" in reasons[0]
    assert "cannot be told apart from a" in reasons[1]
