"""Reward-weight vectors on the simplex, under morl-baselines' names.

morl-baselines (``morl_baselines.common.weights``) names the weight sets that multi-objective
RL code draws from; the same names here do the same job, in numpy, with every random draw
through a seeded generator:

- :func:`random_weights` ``(dim, n=1, dist="dirichlet", seed=None, rng=None)``: Dirichlet(1)
  draws, uniform on the simplex (or ``dist="gaussian"``: normalised absolute normals). As in
  morl-baselines, ``n == 1`` gives one vector ``(dim,)``, otherwise ``(n, dim)``.
- :func:`equally_spaced_weights` ``(dim, n, seed=42)``: ``n`` vectors spread evenly over the
  simplex. morl-baselines takes them from pymoo's Riesz s-energy reference directions; here
  the same idea without pymoo: the ``dim`` corners (when ``n >= dim``) and ``n - dim`` seeded
  points pushed apart by projected descent on the Riesz s-energy. ``dim == 2`` gives the
  exact grid ``w_0 = 1, 1 - 1/(n-1), ..., 0``. The points differ from pymoo's, not their
  purpose.
- :func:`extrema_weights` ``(dim)``: the corners, one one-hot vector per sub-reward.

Where morl-baselines returns a list of vectors, these return one ``(n, dim)`` float64 array
(iterating over it gives the same vectors).
"""

from __future__ import annotations

import numpy as np


def random_weights(dim: int, n: int = 1, dist: str = "dirichlet", seed: int | None = None,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """``n`` random weight vectors of ``dim`` values on the simplex.

    ``dist="dirichlet"`` (default) is Dirichlet(1, ..., 1), uniform on the simplex;
    ``"gaussian"`` normalises the absolute values of standard normals (not uniform). ``rng``
    wins over ``seed``; ``seed=None`` without ``rng`` draws from fresh OS entropy. Returns
    ``(dim,)`` when ``n == 1``, else ``(n, dim)``, float64.
    """
    _check(dim, n)
    rng = rng if rng is not None else np.random.default_rng(seed)
    if dist == "dirichlet":
        w = rng.dirichlet(np.ones(dim), n)
    elif dist == "gaussian":
        w = np.abs(rng.standard_normal((n, dim)))
        w = w / w.sum(axis=1, keepdims=True)
    else:
        raise ValueError(f"dist: expected 'dirichlet' or 'gaussian', got {dist!r}")
    return w[0] if n == 1 else w


def extrema_weights(dim: int) -> np.ndarray:
    """The ``dim`` corners of the simplex, ``(dim, dim)``: all weight on one sub-reward."""
    _check(dim, 1)
    return np.eye(dim)


def equally_spaced_weights(dim: int, n: int, seed: int = 42, iterations: int = 600
                           ) -> np.ndarray:
    """``n`` weight vectors spread evenly over the simplex, ``(n, dim)``, deterministic.

    The corners come first (when ``n >= dim``) and stay put; the other points start as
    seeded Dirichlet draws and move by ``iterations`` steps of projected descent on the
    Riesz s-energy ``sum_{i<j} |w_i - w_j|^-s`` (``s = dim``), with a shrinking step. The
    result is a local optimum: e.g. 15 points on 3 sub-rewards come within 3% of the simplex
    lattice's spacing, 20 points on 4 within 25%.
    """
    _check(dim, n)
    if dim == 1:
        if n != 1:
            raise ValueError(f"n: one sub-reward has a single weight vector, got n={n}")
        return np.ones((1, 1))
    if dim == 2:
        w0 = np.linspace(1.0, 0.0, n) if n > 1 else np.array([0.5])
        return np.stack([w0, 1.0 - w0], axis=1)
    rng = np.random.default_rng(seed)
    corners = np.eye(dim)[: min(n, dim)]
    x = np.concatenate([corners, rng.dirichlet(np.ones(dim), n - len(corners))])
    free = np.arange(n) >= len(corners)
    if not free.any():
        return x
    s = float(dim)
    spacing = n ** (-1.0 / (dim - 1))  # the distance between neighbours of an even spread
    steps = spacing * 0.5 * np.geomspace(1.0, 1e-3, iterations)
    for step in steps:
        diff = x[:, None, :] - x[None, :, :]
        dist = np.sqrt((diff ** 2).sum(-1))
        np.fill_diagonal(dist, np.inf)
        dist = np.maximum(dist, 1e-12)
        push = (diff / dist[..., None] ** (s + 2)).sum(axis=1)[free]  # -grad of the energy
        push -= push.mean(axis=1, keepdims=True)  # stay in the simplex's plane
        norm = np.linalg.norm(push, axis=1).max()
        if norm > 0:
            x[free] = _project_to_simplex(x[free] + step * push / norm)
    return x


def _project_to_simplex(v: np.ndarray) -> np.ndarray:
    """Euclidean projection of each row onto the probability simplex (sort-based)."""
    u = np.sort(v, axis=1)[:, ::-1]
    css = np.cumsum(u, axis=1) - 1.0
    k = np.arange(1, v.shape[1] + 1)
    rho = (u - css / k > 0).sum(axis=1)
    theta = css[np.arange(len(v)), rho - 1] / rho
    return np.maximum(v - theta[:, None], 0.0)


def _check(dim: int, n: int) -> None:
    for name, value in (("dim", dim), ("n", n)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
