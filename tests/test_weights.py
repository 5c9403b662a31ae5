"""selfplay.weights: morl-baselines' weight sets (random, equally spaced, extrema)."""

import numpy as np
import pytest

from selfplay.weights import equally_spaced_weights, extrema_weights, random_weights


def _min_distance(x: np.ndarray) -> float:
    d = np.sqrt(((x[:, None] - x[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return float(d.min())


def _on_simplex(x: np.ndarray) -> bool:
    return bool(np.all(x >= 0) and np.allclose(x.sum(-1), 1.0))


def test_random_weights_are_morl_baselines_dirichlet_draws_for_the_same_seed():
    w = random_weights(3, 5, seed=1)
    np.testing.assert_array_equal(w, np.random.default_rng(1).dirichlet(np.ones(3), 5))
    np.testing.assert_array_equal(random_weights(3, 5, rng=np.random.default_rng(1)), w)
    assert w.shape == (5, 3) and _on_simplex(w)
    assert random_weights(4, seed=0).shape == (4,)  # n == 1: one vector, as in morl-baselines
    assert not np.array_equal(random_weights(3, 5, seed=2), w)


def test_random_dirichlet_weights_are_uniform_on_the_simplex():
    w = random_weights(3, 20_000, seed=0)
    # Uniform on the 2-simplex: w_0 ~ Beta(1, 2), P(w_0 < x) = 1 - (1 - x)^2.
    for x in (0.1, 0.3, 0.5, 0.8):
        assert abs(np.mean(w[:, 0] < x) - (1 - (1 - x) ** 2)) < 0.015
    np.testing.assert_allclose(w.mean(axis=0), 1 / 3, atol=0.01)


def test_random_gaussian_weights_and_bad_arguments():
    g = random_weights(3, 100, dist="gaussian", seed=0)
    assert g.shape == (100, 3) and _on_simplex(g)
    with pytest.raises(ValueError, match="dist"):
        random_weights(3, 2, dist="uniform", seed=0)
    with pytest.raises(ValueError, match="n: expected a positive integer"):
        random_weights(3, 0, seed=0)
    with pytest.raises(ValueError, match="dim"):
        extrema_weights(0)


def test_extrema_weights_are_the_corners():
    np.testing.assert_array_equal(extrema_weights(3), np.eye(3))
    assert [list(w) for w in extrema_weights(2)] == [[1.0, 0.0], [0.0, 1.0]]


def test_equally_spaced_weights_on_two_sub_rewards_are_the_grid():
    w = equally_spaced_weights(2, 11)
    np.testing.assert_allclose(w[:, 0], np.linspace(1, 0, 11))
    np.testing.assert_allclose(w.sum(1), 1.0)
    np.testing.assert_array_equal(equally_spaced_weights(2, 1), [[0.5, 0.5]])


@pytest.mark.parametrize(("dim", "n", "lattice"), [(3, 15, 0.25 * 2 ** 0.5),
                                                   (4, 20, 2 ** 0.5 / 3)])
def test_equally_spaced_weights_spread_like_a_simplex_lattice(dim, n, lattice):
    """n points nearly as far apart as the simplex lattice of the same size (the descent
    finds a local optimum of the energy: 0.97 and 0.75 of the lattice's spacing here), the
    corners among them, and far better spread than random draws."""
    w = equally_spaced_weights(dim, n)
    assert w.shape == (n, dim) and _on_simplex(w)
    np.testing.assert_array_equal(w[:dim], np.eye(dim))
    assert _min_distance(w) > 0.7 * lattice
    assert _min_distance(w) > 5 * _min_distance(random_weights(dim, n, seed=0))
    np.testing.assert_array_equal(equally_spaced_weights(dim, n), w)  # deterministic
    other = equally_spaced_weights(dim, n, seed=7)
    assert not np.allclose(other, w) and _min_distance(other) > 0.7 * lattice


def test_equally_spaced_weights_fewer_than_the_corners():
    np.testing.assert_array_equal(equally_spaced_weights(3, 2), np.eye(3)[:2])
    np.testing.assert_array_equal(equally_spaced_weights(1, 1), [[1.0]])
    with pytest.raises(ValueError, match="single weight vector"):
        equally_spaced_weights(1, 3)
