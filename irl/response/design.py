"""The design of a response model: which weight vectors are simulated, how many episodes
each, and the polynomial features m(w) is regressed on (:mod:`irl.response.simulate` builds
on it)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import combinations_with_replacement

import numpy as np

__all__ = ["MAX_DESIGN_POINTS", "QUICK_DESIGN", "DesignConfig", "default_grid", "design_points",
           "design_size", "finest_grid", "lattice_grid", "poly_features", "simplex_lattice"]


@dataclass(frozen=True)
class DesignConfig:
    """How the response model is simulated and smoothed. The defaults are the design of the
    response models shipped beside the default policy (41 points x 256 episodes)."""

    episodes: int = 256
    """Episodes simulated at every design point."""
    grid: int = 41
    """Design points per axis: ``grid`` evenly spaced w_0 for K = 2, the simplex lattice
    with ``grid - 1`` divisions for K > 2 (where no grid is given, the command lines take
    21 for K = 3 and 4 and fewer beyond: :func:`lattice_grid`)."""
    degree: int = 3
    """Total degree of the polynomial regression of m(w) and S(w) on the design."""
    seed: int = 0
    """Root seed; episode e of design point g is seeded by (seed, g, 5, e) alone."""
    learner_unit: int = 0
    """Arena unit (0 = home_0) the policy plays; the other units are played by the bot."""
    max_slots: int = 512
    """Episodes played side by side in one batched rollout (bounds memory)."""
    workers: int = 0
    """Processes simulating batches side by side (0: one per usable CPU). One process plays
    a design of at most ``max_slots`` episodes, or a policy, env or bot that cannot be
    pickled; the numbers are the same either way."""
    deterministic: bool = False
    """Play the policy's most likely action instead of sampling."""
    epsilon: float = 0.0
    """Rate of uniformly random valid actions (:class:`irl.response.rationality.RandomActing`)."""

    def __post_init__(self) -> None:
        for name, least in (("episodes", 2), ("grid", 2), ("degree", 1), ("max_slots", 1),
                            ("workers", 0)):  # fmt: skip
            if int(getattr(self, name)) < least:
                raise ValueError(f"DesignConfig.{name} must be >= {least}, got "
                                 f"{getattr(self, name)}")  # fmt: skip
        if not 0.0 <= self.epsilon <= 1.0 or (self.epsilon > 0 and self.deterministic):
            raise ValueError("DesignConfig.epsilon must lie in [0, 1], and not with "
                             "deterministic")  # fmt: skip


QUICK_DESIGN = DesignConfig(grid=21)
"""21 points x 256 episodes: half the simulation of the default, for the identifiability
diagnostic (``irl.diagnose``) and the models the demo simulates when none is shipped; the
rate-of-random-action models shipped beside the default policy use it too."""


def simplex_lattice(k: int, divisions: int) -> np.ndarray:
    """Every w on the simplex with entries in {0, 1/d, ..., 1}, (C(d + k - 1, k - 1), k).
    For K = 2 the points run from w_0 = 0 to 1."""
    pts = []
    for combo in combinations_with_replacement(range(k), divisions):
        pts.append(np.bincount(combo, minlength=k))
    w = np.asarray(pts, np.float64) / divisions
    return w[np.lexsort(w.T[::-1])]  # sorted by w_0, then w_1, ...


def design_points(k: int, grid: int) -> np.ndarray:
    """The design of :class:`DesignConfig`: ``grid`` points for K = 2, the lattice beyond."""
    return simplex_lattice(k, grid - 1)


MAX_DESIGN_POINTS = 2000
"""The most design points the checks accept (:func:`irl.infer_options.check_design`). The
lattice grows as grid^(K-1): 41 per axis is 41 points for K = 2 but 12,341 for K = 4 and
1.2 million for K = 6 (fruit-tree), days of simulation for a model a degree-3 polynomial
fits from a few dozen points."""


def design_size(k: int, grid: int) -> int:
    """The number of points of :func:`design_points` (k, grid), without building them."""
    return math.comb(grid - 1 + k - 1, k - 1)


def finest_grid(k: int, max_points: int = MAX_DESIGN_POINTS) -> int:
    """The largest grid whose design for K = ``k`` >= 2 has at most ``max_points`` points."""
    if k < 2 or max_points < 2:  # one sub-reward: every grid is one point
        raise ValueError(f"finest_grid: expected K >= 2 and max_points >= 2, got {k} and "
                         f"{max_points}")
    grid = 2
    while design_size(k, grid + 1) <= max_points:
        grid += 1
    return grid


def lattice_grid(k: int) -> int:
    """The default grid of a simulated response model for K > 2 sub-rewards: 21 per axis
    (231 points for K = 3, as the MO experiments validated), or the finest within
    :data:`MAX_DESIGN_POINTS` (K >= 5: 9 per axis for K = 6)."""
    return min(21, finest_grid(k))


def default_grid(k: int) -> int:
    """The grid of a response model simulated without one given: :class:`DesignConfig`'s 41
    points for K = 2, :func:`lattice_grid` beyond."""
    return DesignConfig.grid if k <= 2 else lattice_grid(k)


def poly_features(w: np.ndarray, degree: int) -> np.ndarray:
    """Monomials of total degree <= ``degree`` in w_0..w_{K-2}; (M, F). The last weight is
    1 minus the others, so it carries no information of its own."""
    x = np.asarray(w, np.float64)[:, :-1]
    cols = {(): np.ones(len(x))}
    for d in range(1, degree + 1):
        for combo in combinations_with_replacement(range(x.shape[1]), d):
            # Each monomial from the one a degree below: the same left-to-right products
            # as multiplying its factors in order, without re-multiplying them.
            cols[combo] = cols[combo[:-1]] * x[:, combo[-1]]
    return np.stack(list(cols.values()), axis=1)
