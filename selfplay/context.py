"""Sampling reward-weight contexts w for contextual RL (Section 3.2.3).

The paper samples w ~ Dir(alpha) once per episode and recommends alpha -> 0: each episode
rewards a single sub-reward (a uniformly random corner of the simplex) and the network
interpolates between these archetypes. Real Dirichlet draws (alpha > 0), a mixture of the
two (``one_hot_share``) and a fixed list of weight vectors (e.g. a population of users, or an
even grid) are also available; :func:`context_sampler` names the trainer's choices.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from arena.protocol import check_simplex
from selfplay.weights import equally_spaced_weights, extrema_weights


class ContextSampler:
    """Seeded sampler of weight vectors on the K-simplex.

    Args:
        num_subrewards: K, the number of sub-rewards.
        alpha: Dirichlet concentration, a scalar or K values. 0 (the default, the paper's
            alpha -> 0 limit) draws uniformly random one-hot vectors.
        weights: optional (M, K) list of weight vectors; ``sample`` then picks rows
            uniformly at random. Mutually exclusive with a non-zero ``alpha``.
        seed: seed or ``np.random.Generator`` for all draws.
        one_hot_share: with ``alpha`` > 0, the probability that a draw is a uniformly random
            one-hot vector instead of a Dirichlet one (a mixture of the paper's corners and
            the simplex's interior). 0 (the default) draws every row from the Dirichlet.
    """

    def __init__(
        self,
        num_subrewards: int,
        alpha: float | Sequence[float] = 0.0,
        weights: np.ndarray | Sequence[Sequence[float]] | None = None,
        seed: int | np.random.Generator | None = None,
        one_hot_share: float = 0.0,
    ) -> None:
        if isinstance(num_subrewards, bool) or not isinstance(num_subrewards, (int, np.integer)):
            raise ValueError(f"num_subrewards must be an integer, got {num_subrewards!r}")
        if num_subrewards < 1:
            raise ValueError(f"num_subrewards must be >= 1, got {num_subrewards}")
        self.num_subrewards = int(num_subrewards)
        a = np.asarray(alpha, dtype=np.float64)
        if a.ndim > 1 or (a.ndim == 1 and a.shape != (self.num_subrewards,)):
            raise ValueError(
                f"alpha must be a scalar or {self.num_subrewards} values, got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"alpha must be finite and >= 0, got {a.tolist()}")
        if a.ndim == 1 and np.any(a == 0) and not np.all(a == 0):
            raise ValueError(f"alpha must be all zero (one-hot) or all positive, got {a.tolist()}")
        self.alpha = np.broadcast_to(a, (self.num_subrewards,)).copy()
        self.fixed: np.ndarray | None = None
        if weights is not None:
            if np.any(self.alpha > 0):
                raise ValueError("give either a Dirichlet alpha > 0 or a fixed list of weights")
            w = check_simplex(weights, self.num_subrewards, what="ContextSampler weights")
            if w.ndim != 2 or w.shape[0] < 1:
                raise ValueError(f"weights must be a non-empty (M, K) array, got shape {w.shape}")
            self.fixed = w.copy()
        if not 0.0 <= float(one_hot_share) <= 1.0:
            raise ValueError(f"one_hot_share must be in [0, 1], got {one_hot_share}")
        if one_hot_share and self.mode != "dirichlet":
            raise ValueError("one_hot_share mixes one-hot draws into Dirichlet ones: give an "
                             "alpha > 0 and no fixed weights")
        self.one_hot_share = float(one_hot_share)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)

    @property
    def mode(self) -> str:
        """``"fixed"``, ``"one_hot"`` or ``"dirichlet"``."""
        if self.fixed is not None:
            return "fixed"
        return "one_hot" if np.all(self.alpha == 0) else "dirichlet"

    def sample(self, n: int) -> np.ndarray:
        """Draw ``n`` weight vectors, (n, K) float64, every row on the simplex."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"n must be a non-negative integer, got {n!r}")
        k = self.num_subrewards
        if self.mode == "fixed":
            assert self.fixed is not None
            return self.fixed[self.rng.integers(0, len(self.fixed), size=n)].copy()
        if self.mode == "one_hot":
            return np.eye(k)[self.rng.integers(0, k, size=n)]
        w = self.rng.dirichlet(self.alpha, size=n)
        if self.one_hot_share:
            # Drawn after the Dirichlet rows so a share of 0 leaves the old stream untouched.
            corner = self.rng.random(n) < self.one_hot_share
            w[corner] = np.eye(k)[self.rng.integers(0, k, size=int(corner.sum()))]
        # Very small alpha can underflow to all-zero rows; fall back to the one-hot limit.
        sums = w.sum(axis=1, keepdims=True)
        bad = ~np.isfinite(sums[:, 0]) | (sums[:, 0] <= 0)
        if bad.any():
            w[bad] = np.eye(k)[self.rng.integers(0, k, size=int(bad.sum()))]
            sums[bad] = 1.0
        return w / sums

    def state_dict(self) -> dict[str, Any]:
        """The generator state, so a trainer can checkpoint and resume identically."""
        return {"bit_generator": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.rng.bit_generator.state = state["bit_generator"]

    def __repr__(self) -> str:
        extra = f", {len(self.fixed)} fixed" if self.fixed is not None else ""
        if self.one_hot_share:
            extra += f", one_hot_share={self.one_hot_share}"
        return f"ContextSampler(K={self.num_subrewards}, mode={self.mode}{extra})"


def simplex_grid(k: int, steps: int = 10) -> np.ndarray:
    """Every w on the K-simplex whose entries are multiples of 1 / ``steps``, (M, K)."""
    if k < 1 or steps < 1:
        raise ValueError(f"simplex_grid needs k >= 1 and steps >= 1, got {k}, {steps}")
    heads = [c for c in itertools.product(range(steps + 1), repeat=k - 1) if sum(c) <= steps]
    return np.array([[*c, steps - sum(c)] for c in heads], float) / steps


CONTEXTS = ("one_hot", "dirichlet", "mix", "grid", "extrema", "equally_spaced")
"""The context distributions a training run may name (``TrainConfig.context``)."""
EQUALLY_SPACED = (11, 32)
"""Vectors of the ``equally_spaced`` context: 11 for K = 2 (w_0 in steps of 0.1), else 32."""


def context_sampler(name: str, k: int, seed: int | np.random.Generator | None = None
                    ) -> ContextSampler:
    """The sampler a training run's ``context`` names (one of ``CONTEXTS``)."""
    if name == "one_hot":
        return ContextSampler(k, alpha=0.0, seed=seed)
    if name == "dirichlet":
        return ContextSampler(k, alpha=1.0, seed=seed)
    if name == "mix":
        return ContextSampler(k, alpha=1.0, one_hot_share=0.5, seed=seed)
    if name == "grid":
        return ContextSampler(k, weights=simplex_grid(k), seed=seed)
    # morl-baselines' weight sets (selfplay.weights), drawn uniformly among their vectors.
    if name == "extrema":
        return ContextSampler(k, weights=extrema_weights(k), seed=seed)
    if name == "equally_spaced":
        return ContextSampler(k, weights=equally_spaced_weights(k, EQUALLY_SPACED[k > 2]),
                              seed=seed)  # fmt: skip
    raise ValueError(f"context: expected one of {list(CONTEXTS)}, got {name!r}")


@dataclass(frozen=True)
class EpisodeRecord:
    """One finished episode of a learner row."""

    episode_return: float  # sum of w . phi
    subreward_returns: np.ndarray  # (K,) sums of each sub-reward
    length: int  # steps in which the row was active
    weights: np.ndarray  # (K,) the context w of the episode
    row: int  # env row it was played on


def archetype_returns(records: list[EpisodeRecord], names: tuple[str, ...]) -> dict[str, Any]:
    """Mean returns grouped by context: one-hot w are named after their sub-reward, any other
    w goes to ``"mixed"``. For logging "episode sub-reward returns per context archetype"."""
    groups: dict[str, list[EpisodeRecord]] = {}
    for r in records:
        key = names[int(np.argmax(r.weights))] if np.isclose(r.weights.max(), 1.0) else "mixed"
        groups.setdefault(key, []).append(r)
    return {
        key: {
            "count": len(rs),
            "return": float(np.mean([r.episode_return for r in rs])),
            **{
                n: float(np.mean([r.subreward_returns[i] for r in rs])) for i, n in enumerate(names)
            },
        }
        for key, rs in sorted(groups.items())
    }
