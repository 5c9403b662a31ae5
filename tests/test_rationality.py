"""The rate of random actions as a continuous parameter of each player (irl.amortised.surrogate's
epsilon axis, ``Posterior.epsilon``), on synthetic response models whose truth is known:
at rate e the mean return is A w + e c (random actions cost both goals), noise N(0, I)."""

from __future__ import annotations

import numpy as np
import pytest

from irl.amortised import AmortisedConfig, AmortisedEstimator
from irl.response import ResponseModel
from irl.response.design import design_points

GAIN = 30.0 * np.array([[1.0, 0.1], [0.1, 1.0]])
COST = np.array([-25.0, -15.0])  # how the mean return moves per unit of random-action rate
NAMES = ("r0", "r1")


def at_rate(eps: float, seed: int, info: dict | None = None) -> ResponseModel:
    rng = np.random.default_rng(seed)
    design = design_points(2, 21)
    mean = design @ GAIN.T + eps * COST
    returns = mean[:, None, :] + rng.standard_normal((len(design), 256, 2))
    return ResponseModel(design, returns, NAMES, "0" * 64, {},
                         info=info if info is not None else {"epsilon": eps})


def players(eps: float, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    w0 = rng.uniform(0.1, 0.9, count)
    w = np.stack([w0, 1 - w0], 1)
    return w, (w @ GAIN.T + eps * COST)[:, None, :] + rng.standard_normal((count, 64, 2))


@pytest.fixture(scope="module")
def estimator() -> AmortisedEstimator:
    models = [at_rate(0.0, 0), at_rate(0.2, 1), at_rate(0.4, 2)]
    return AmortisedEstimator(models, AmortisedConfig(features="returns"))


def test_rates_between_the_simulated_ones_are_recovered(estimator) -> None:
    assert estimator.levels[:3] == ("sampled", "random0.025", "random0.05")
    assert len(estimator.levels) == 17  # 0, 0.025, ..., 0.4
    for eps, seed in ((0.1, 3), (0.3, 4)):  # neither was simulated
        w, returns = players(eps, 40, seed)
        post = estimator(returns)
        mean, lower, upper, other = post.epsilon()
        assert abs(np.median(mean) - eps) < 0.02, (eps, np.median(mean))
        inside = (lower <= eps) & (eps <= upper)
        assert 0.8 <= inside.mean() <= 1.0, inside.mean()
        np.testing.assert_allclose(other, 0.0, atol=1e-12)  # no greedy level given
        assert np.abs(post.mean - w).mean() < 0.02


def test_the_prior_gives_each_kind_of_player_one_share() -> None:
    # "Greedy" here: every return 8 above the sampling policy's, which no rate gives.
    greedy = at_rate(0.0, 5, info={"deterministic": True})
    greedy = ResponseModel(greedy.design, greedy.returns + 8.0, NAMES, "0" * 64, {},
                           info=greedy.info)  # fmt: skip
    for kind, expect in (("uniform", {"greedy": 1 / 2, "sampled": 1 / 2 / 17}),
                         ("spike", {"greedy": 1 / 3, "sampled": 1 / 3})):
        config = AmortisedConfig(features="returns", epsilon_prior=kind)
        est = AmortisedEstimator([at_rate(0.0, 0), at_rate(0.4, 2), greedy], config)
        prior = np.exp(est.tables.log_prior)
        np.testing.assert_allclose(prior.sum(), 1.0)
        for name, mass in expect.items():
            np.testing.assert_allclose(prior[list(est.levels).index(name)], mass)
        # However many rates were simulated, the prior stays the same.
        more = AmortisedEstimator([at_rate(0.0, 0), at_rate(0.2, 1), at_rate(0.4, 2), greedy],
                                  config)  # fmt: skip
        np.testing.assert_allclose(np.exp(more.tables.log_prior), prior)
    _, calm = players(0.0, 10, 6)
    _, noisy = players(0.3, 10, 8)
    p_calm = est(calm + 8.0).epsilon()[3]
    p_noisy = est(noisy).epsilon()[3]
    assert np.all(p_calm > 0.99) and np.all(p_noisy < 0.01), (p_calm, p_noisy)


def test_without_a_rate_axis_there_is_no_rate() -> None:
    est = AmortisedEstimator([at_rate(0.0, 0)], AmortisedConfig(features="returns"))
    _, returns = players(0.1, 3, 7)
    assert est(returns).epsilon() is None


def test_a_bad_rate_step_is_refused() -> None:
    with pytest.raises(ValueError, match="epsilon_step must lie in"):
        AmortisedConfig(epsilon_step=-0.1)


def test_the_shipped_rate_models_of_v2_read_a_players_rate() -> None:
    """The shipped v2 models at rates 0.1, 0.25 and 0.4 load against v2, and players whose
    episodes are drawn from the 0.25 model's own (at its design points) are read near 0.25,
    while players drawn from the sampling model's are read near 0."""
    from irl.response import load_response
    from irl.shipped import SHIPPED_POLICY_V2, response_files
    from selfplay.checkpoint import ContextualPolicy

    policy = ContextualPolicy.load(SHIPPED_POLICY_V2)
    stem = SHIPPED_POLICY_V2.with_suffix("")
    rates = [load_response(f"{stem}.random{e}.response.npz", policy) for e in (0.1, 0.25, 0.4)]
    sampled = load_response(response_files(SHIPPED_POLICY_V2)[0], policy)
    est = AmortisedEstimator([sampled, *rates])
    rng = np.random.default_rng(0)

    def draw(model: ResponseModel) -> np.ndarray:
        g = rng.integers(2, len(model.design) - 2, 30)  # away from the ends of w_0
        return model.returns[g[:, None], rng.integers(0, model.episodes, (30, 128))]

    noisy, noisy_lo, noisy_hi, _ = est(draw(rates[1])).epsilon()
    calm, calm_lo, _, _ = est(draw(sampled)).epsilon()
    assert 0.1 < np.median(noisy) < 0.35, np.median(noisy)
    assert np.mean((noisy_lo <= 0.25) & (noisy_hi >= 0.25)) >= 0.8
    # The policy's own players: rate 0 inside the interval for nearly all of them (the
    # posterior mean is pulled up by the prior's mass on rates the data cannot rule out:
    # in Derk the rate is weakly identified, and most intervals reach from 0 to ~0.3).
    assert np.mean(calm_lo == 0.0) >= 0.8 and np.median(calm) < np.median(noisy) - 0.05


def test_a_population_prior_over_the_levels_is_fitted_and_shared_by_shards(estimator) -> None:
    """Empirical Bayes over the levels: a population acting at rate 0.3 moves the prior's
    mass there; with that prior fixed, shards of the population give the same numbers."""
    _, returns = players(0.3, 60, 9)
    stats = estimator.stats(returns)
    prior = estimator.fit_level_prior(stats)
    rates = np.array([float(name[6:]) if name != "sampled" else 0.0
                      for name in estimator.levels])  # fmt: skip
    np.testing.assert_allclose(prior.sum(), 1.0)
    assert prior[(rates >= 0.2) & (rates <= 0.4)].sum() > 0.8, prior
    whole = estimator.infer(stats, prior)
    parts = [estimator.infer(stats.select(slice(a, b)), prior) for a, b in ((0, 7), (7, 60))]
    for name in ("mean", "lower", "upper", "rationality"):
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(whole, name))  # fmt: skip
    # The fitted prior pulls every player's rate towards the population's.
    assert abs(np.median(whole.epsilon()[0]) - 0.3) <= abs(
        np.median(estimator.infer(stats).epsilon()[0]) - 0.3) + 1e-9  # fmt: skip
    with pytest.raises(ValueError, match="level_prior must be 17 non-negative numbers"):
        estimator.infer(stats, np.ones(3) / 3)
