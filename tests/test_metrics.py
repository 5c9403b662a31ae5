"""Weight-recovery metrics (irl/metrics.py) against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from irl.metrics import (
    mae,
    normalised_regret,
    pearson,
    per_subreward,
    regret,
    skl,
    skl_baseline,
)


def test_skl_hand_value_symmetry_and_zero() -> None:
    p, q = np.array([0.5, 0.5]), np.array([0.25, 0.75])
    # 0.25 ln(0.5/0.25) + 0.25 ln(0.75/0.5) ... = 0.25 (ln 2 + ln 1.5) = 0.25 ln 3
    assert skl(p, q) == pytest.approx(0.25 * math.log(3.0), rel=1e-5)
    assert skl(q, p) == pytest.approx(skl(p, q), rel=1e-12)
    assert skl(p, p) == 0.0
    batch = skl(np.array([p, q]), q)  # broadcasts over rows
    np.testing.assert_allclose(batch, [0.25 * math.log(3.0), 0.0], rtol=1e-5, atol=1e-12)


def test_skl_epsilon_keeps_zeros_finite() -> None:
    # p = [1, 0] is floored to [1, 1e-6] / (1 + 1e-6): about 0.5 ln 2 + 0.5 ln(0.5 / 1e-6).
    value = skl(np.array([1.0, 0.0]), np.array([0.5, 0.5]))
    assert np.isfinite(value)
    assert value == pytest.approx(0.5 * math.log(2) + 0.5 * math.log(0.5 / 1e-6), rel=1e-4)


def test_skl_baseline_matches_closed_form_k2() -> None:
    # K=2, alpha=1: w_1 = b ~ U(0,1) and sKL(p, 1/2) = (b - 1/2) ln(b / (1 - b)), whose mean
    # is 2 * int_0^1 (b - 1/2) ln b db = 2 * (-1/4 + 1/2) = 1/2.
    value = skl_baseline(1.0, 2, samples=200_000, seed=0)
    assert value == pytest.approx(0.5, abs=0.01)
    assert skl_baseline(1.0, 2, samples=1000, seed=3) == skl_baseline(1.0, 2, samples=1000,
                                                                      seed=3)
    # A concentrated Dirichlet sits near 1/K: a much smaller baseline.
    assert skl_baseline(100.0, 3, samples=20_000) < 0.05 < skl_baseline(1.0, 3, samples=20_000)


def test_pearson_and_mae_hand_values() -> None:
    x, y = np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 7.0])
    # dx = (-1, 0, 1), dy = (-7/3, -1/3, 8/3): rho = 5 / sqrt(2 * 114 / 9)
    assert pearson(x, y) == pytest.approx(5.0 / math.sqrt(2 * 114 / 9), rel=1e-12)
    assert pearson(x, -y) == pytest.approx(-pearson(x, y))
    assert math.isnan(pearson(x, np.ones(3)))
    assert mae([0.1, 0.5], [0.2, 0.2]) == pytest.approx(0.2)
    with pytest.raises(ValueError):
        pearson([1.0], [1.0])


def test_per_subreward_table() -> None:
    t = np.array([[0.9, 0.1], [0.5, 0.5], [0.2, 0.8]])
    r = np.array([[0.8, 0.2], [0.5, 0.5], [0.275, 0.725]])  # r = 0.5 + 0.75 (t - 0.5)
    out = per_subreward(t, r, ["dmg", "heal"])
    assert out["dmg"]["mae"] == pytest.approx(0.175 / 3)
    assert out["dmg"]["rho"] == pytest.approx(1.0)
    assert out["heal"]["rho"] == pytest.approx(1.0)
    assert out["_all"]["skl_mean"] == pytest.approx(float(np.mean(skl(t, r))))


def test_regret_and_normalised_regret_signs() -> None:
    returns = np.array([[-1.0, -2.0], [-3.0, -4.0]])
    assert regret(returns, np.array([0.5, 0.5])) == pytest.approx(-2.5)
    # Negative returns (navigation): the paper's (r_hat / r_gen)^-1.
    assert normalised_regret(-4.0, -2.0) == pytest.approx(0.5)
    # Positive returns: r_hat / r_gen, so worse is still < 1.
    assert normalised_regret(2.0, 4.0) == pytest.approx(0.5)
    assert normalised_regret(-3.0, -3.0) == normalised_regret(5.0, 5.0) == 1.0
    # Increasing in r_hat for either sign of the reference.
    for r_gen in (-2.0, 3.0):
        values = [normalised_regret(r, r_gen) for r in (-8.0, -4.0, -2.5, -1.0)]
        assert values == sorted(values), (r_gen, values)
    assert normalised_regret(0.5, -2.0) == math.inf
    assert math.isnan(normalised_regret(1.0, 0.0))
