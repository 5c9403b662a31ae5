"""The K > 3 refinement of the amortised posterior (irl/refine.py), on synthetic response
models whose truth is known exactly: m(w) = A w, unit Gaussian noise per episode."""

from __future__ import annotations

import numpy as np
import pytest

from irl.amortised import AmortisedConfig, AmortisedEstimator, Posterior
from irl.response import ResponseModel
from irl.response.design import simplex_lattice

K = 4
NAMES = tuple(f"r{i}" for i in range(K))


def linear_model(gain: np.ndarray, seed: int, info: dict | None = None, offset: float = 0.0
                 ) -> ResponseModel:
    rng = np.random.default_rng(seed)
    design = simplex_lattice(K, 6)
    returns = (design @ gain.T + offset)[:, None, :] + rng.standard_normal((len(design), 256, K))
    return ResponseModel(design, returns, NAMES, "0" * 64, {}, info=info or {})


def players(gain: np.ndarray, count: int, episodes: int, seed: int, offset: float = 0.0
            ) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    w = rng.dirichlet(np.ones(K), count)
    return w, (w @ gain.T + offset)[:, None, :] + rng.standard_normal((count, episodes, K))


# Posteriors about 0.005 wide: far finer than 4096 uniform points on the 3-simplex (~0.06).
SHARP = 80.0 * (np.eye(K) + 0.2 * np.roll(np.eye(K), 1, axis=1))
CONFIG = AmortisedConfig(features="returns")


@pytest.fixture(scope="module")
def sharp_model() -> ResponseModel:
    return linear_model(SHARP, seed=0)


def test_refinement_sharpens_fine_posteriors_and_stays_calibrated(sharp_model) -> None:
    w, returns = players(SHARP, 240, 32, seed=1)
    coarse = AmortisedEstimator(sharp_model, AmortisedConfig(features="returns",
                                                             refine=False))(returns)
    fine = AmortisedEstimator(sharp_model, CONFIG)(returns)
    err_coarse, err_fine = np.abs(coarse.mean - w).mean(), np.abs(fine.mean - w).mean()
    inside = (w >= fine.lower) & (w <= fine.upper)
    print("MAE coarse", err_coarse, "refined", err_fine, "coverage", inside.mean())
    assert err_fine < 0.5 * err_coarse, (err_fine, err_coarse)
    assert 0.84 <= inside.mean() <= 0.97, inside.mean()
    assert np.all(fine.lower <= fine.mean + 1e-12) and np.all(fine.mean <= fine.upper + 1e-12)
    np.testing.assert_allclose(fine.mean.sum(axis=1), 1.0)
    np.testing.assert_allclose(fine.rationality, 1.0)


def test_refined_shards_give_identical_results(sharp_model) -> None:
    _, returns = players(SHARP, 70, 16, seed=2)
    whole = AmortisedEstimator(sharp_model, AmortisedConfig(features="returns", chunk=16))
    split = AmortisedEstimator(sharp_model, AmortisedConfig(features="returns", chunk=1000))
    a = whole(returns)
    parts = [split(returns[i:j]) for i, j in ((0, 5), (5, 41), (41, 70))]
    for name in Posterior.ARRAYS:
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in parts]),
                                      getattr(a, name))  # fmt: skip


def test_refinement_tells_rationality_levels_apart(sharp_model) -> None:
    # Another level: every return 3 higher, which no w on the simplex gives the first.
    greedy = linear_model(SHARP, seed=3, info={"deterministic": True}, offset=3.0)
    est = AmortisedEstimator([sharp_model, greedy], CONFIG)
    assert est.levels == ("sampled", "greedy")
    w_a, ret_a = players(SHARP, 20, 32, seed=4)
    w_b, ret_b = players(SHARP, 20, 32, seed=5, offset=3.0)
    post = est(np.concatenate([ret_a, ret_b]))
    assert np.all(post.rationality[:20, 0] > 0.99) and np.all(post.rationality[20:, 1] > 0.99)
    assert np.abs(post.mean - np.concatenate([w_a, w_b])).mean() < 0.01


def test_a_player_far_from_every_w_gets_a_valid_wide_posterior(sharp_model) -> None:
    far = np.full((1, 8, K), 500.0)  # no w comes near: the misfit flattens the likelihood
    post = AmortisedEstimator(sharp_model, CONFIG)(far)
    assert np.all(np.isfinite(post.mean)) and np.all(np.isfinite(post.sd))
    assert np.all(post.lower >= 0) and np.all(post.upper <= 1)
    np.testing.assert_allclose(post.mean.sum(axis=1), 1.0)


def test_bad_refinement_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="refine_samples must be >= 16"):
        AmortisedConfig(refine_samples=4)


def test_local_model_error_is_for_lattices_and_keeps_results_valid() -> None:
    """``model_error_at="local"`` reads the response model's error at every lattice point
    (K <= 3) and is refused on the K > 3 support; on K = 2 its posteriors stay valid."""
    from irl.response.design import design_points

    with pytest.raises(ValueError, match="needs a lattice support"):
        AmortisedEstimator(linear_model(SHARP, seed=0),
                           AmortisedConfig(features="returns", model_error_at="local"))
    rng = np.random.default_rng(0)
    design = design_points(2, 9)
    gain = np.array([[20.0, 0.0], [0.0, 20.0]])
    model = ResponseModel(design, (design @ gain.T)[:, None, :] + rng.standard_normal(
        (len(design), 64, 2)), ("a", "b"), "0" * 64, {})  # fmt: skip
    w0 = rng.uniform(0, 1, 200)
    w = np.stack([w0, 1 - w0], 1)
    returns = (w @ gain.T)[:, None, :] + rng.standard_normal((200, 64, 2))
    local = AmortisedEstimator(model, AmortisedConfig(features="returns",
                                                      model_error_at="local"))(returns)
    mean = AmortisedEstimator(model, AmortisedConfig(features="returns"))(returns)
    for post in (local, mean):
        inside = (w >= post.lower) & (w <= post.upper)
        assert 0.82 <= inside.mean() <= 0.99 and np.abs(post.mean - w).mean() < 0.02
    # Between design points the straight-line smoother's error is smaller than at them:
    # the local error's intervals differ from the averaged one's.
    assert not np.allclose(local.upper - local.lower, mean.upper - mean.lower)
    with pytest.raises(ValueError, match="model_error_at must be"):
        AmortisedConfig(model_error_at="everywhere")
