"""Tests of context (reward-weight) sampling (irl/context.py)."""

from __future__ import annotations

import numpy as np
import pytest

from selfplay.context import ContextSampler, EpisodeRecord, archetype_returns


def on_simplex(w: np.ndarray) -> bool:
    return bool(np.all(w >= 0) and np.allclose(w.sum(-1), 1.0) and np.all(np.isfinite(w)))


@pytest.mark.parametrize("k", [1, 2, 5])
def test_alpha_zero_gives_every_one_hot_corner(k: int) -> None:
    s = ContextSampler(k, seed=0)
    assert s.mode == "one_hot"
    w = s.sample(500)
    assert w.shape == (500, k) and w.dtype == np.float64
    assert np.all(np.isin(w, [0.0, 1.0])) and np.all(w.sum(1) == 1.0)
    counts = w.sum(0)
    assert np.all(counts > 0)  # every corner drawn
    assert np.all(np.abs(counts / 500 - 1 / k) < 0.1)  # roughly uniform


@pytest.mark.parametrize("alpha", [0.05, 1.0, [0.5, 2.0, 3.0]])
def test_dirichlet_on_simplex_and_not_one_hot(alpha: float | list[float]) -> None:
    s = ContextSampler(3, alpha=alpha, seed=1)
    assert s.mode == "dirichlet"
    w = s.sample(1000)
    assert w.shape == (1000, 3) and on_simplex(w)
    assert np.mean(w.max(1) < 0.999) > 0.2  # real interior points, unlike alpha -> 0
    if np.ndim(alpha) == 1:  # mean of Dir(alpha) is alpha / sum(alpha)
        np.testing.assert_allclose(w.mean(0), np.asarray(alpha) / np.sum(alpha), atol=0.03)


def test_fixed_list_drawn_uniformly() -> None:
    fixed = np.array([[0.2, 0.8], [0.5, 0.5], [1.0, 0.0]])
    s = ContextSampler(2, weights=fixed, seed=2)
    assert s.mode == "fixed"
    w = s.sample(600)
    matches = (w[:, None, :] == fixed[None]).all(-1)
    assert np.all(matches.sum(1) == 1)  # every draw is one of the list
    freq = matches.mean(0)
    assert np.all(np.abs(freq - 1 / 3) < 0.08)


def test_seeded_reproducibility_and_state() -> None:
    for kwargs in ({}, {"alpha": 1.0}, {"weights": [[0.3, 0.3, 0.4], [0, 0, 1]]}):
        a = ContextSampler(3, seed=5, **kwargs)
        b = ContextSampler(3, seed=5, **kwargs)
        np.testing.assert_array_equal(a.sample(50), b.sample(50))
        state = a.state_dict()
        first = a.sample(20)
        a.load_state_dict(state)
        np.testing.assert_array_equal(first, a.sample(20))
    c = ContextSampler(3, alpha=1.0, seed=6)
    assert not np.array_equal(ContextSampler(3, alpha=1.0, seed=5).sample(5), c.sample(5))
    assert ContextSampler(3, seed=np.random.default_rng(0)).sample(0).shape == (0, 3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_subrewards": 0}, "num_subrewards"),
        ({"num_subrewards": 2.0}, "num_subrewards"),
        ({"num_subrewards": 2, "alpha": -1.0}, "alpha"),
        ({"num_subrewards": 2, "alpha": float("nan")}, "alpha"),
        ({"num_subrewards": 2, "alpha": [1.0, 1.0, 1.0]}, "alpha"),
        ({"num_subrewards": 2, "alpha": [0.0, 1.0]}, "alpha"),
        ({"num_subrewards": 2, "weights": [[0.6, 0.6]]}, "summing to 1"),
        ({"num_subrewards": 2, "weights": [[0.5, 0.5, 0.0]]}, "2 values"),
        ({"num_subrewards": 2, "alpha": 1.0, "weights": [[0.5, 0.5]]}, "either"),
    ],
)
def test_bad_arguments_raise(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ContextSampler(**kwargs)


def test_bad_sample_size() -> None:
    s = ContextSampler(2, seed=0)
    for n in (-1, 2.5, True):
        with pytest.raises(ValueError, match="n must"):
            s.sample(n)


def test_archetype_returns_groups_by_context() -> None:
    def rec(ret: float, w: list[float]) -> EpisodeRecord:
        return EpisodeRecord(ret, np.array([ret, 2 * ret]), 10, np.array(w), 0)

    out = archetype_returns(
        [rec(-1.0, [1, 0]), rec(-3.0, [1, 0]), rec(-2.0, [0, 1]), rec(-5.0, [0.5, 0.5])],
        ("a", "b"),
    )
    assert out["a"] == {"count": 2, "return": -2.0, "a": -2.0, "b": -4.0}
    assert out["b"]["count"] == 1 and out["mixed"]["return"] == -5.0


@pytest.mark.parametrize("k", [2, 3])
def test_morl_baselines_weight_sets_as_contexts(k: int) -> None:
    """``extrema`` draws only the corners; ``equally_spaced`` only its fixed even set, all of
    it in a long enough run (K = 2: w_0 in steps of 0.1)."""
    from selfplay.context import EQUALLY_SPACED, context_sampler
    from selfplay.weights import equally_spaced_weights

    corners = context_sampler("extrema", k, seed=0).sample(200)
    np.testing.assert_array_equal(np.sort(np.unique(corners, axis=0), axis=0),
                                  np.sort(np.eye(k), axis=0))
    spaced = context_sampler("equally_spaced", k, seed=0).sample(2000)
    expected = equally_spaced_weights(k, EQUALLY_SPACED[k > 2])
    assert {tuple(r) for r in spaced} == {tuple(r) for r in expected}
    if k == 2:
        np.testing.assert_allclose(np.sort(expected[:, 0]), np.linspace(0, 1, 11), atol=1e-12)
