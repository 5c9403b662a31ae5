"""Per-player summaries of episode returns: the features amortised IRL matches.

:class:`Features` maps each episode's sub-reward return vector to D features: the returns
themselves, or, per sub-reward, the indicators 1{r_k <= q} at cut points q taken from a
response model's pooled design returns (so a player's mean feature vector is their
empirical distribution of each return at a few cut points). :func:`player_stats` validates
the raw returns and summarises every player's features by their mean, covariance and count.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from irl.response.model import ResponseModel

QUANTILE_LEVELS = (0.1, 0.25, 0.5, 0.75, 0.9)


@dataclass(frozen=True)
class PlayerStats:
    """What the posterior needs of each player's episodes."""

    mean: np.ndarray
    """(P, K) mean sub-reward return vector."""
    cov: np.ndarray
    """(P, K, K) sample covariance of the episodes' return vectors (zeros for one episode)."""
    count: np.ndarray
    """(P,) number of episodes."""

    def select(self, index: np.ndarray | slice) -> PlayerStats:
        return PlayerStats(self.mean[index], self.cov[index], self.count[index])


@dataclass(frozen=True)
class Features:
    """The per-episode feature map T: (..., K) returns -> (..., D)."""

    kind: str
    """``"quantiles"`` or ``"returns"``."""
    thresholds: tuple[tuple[float, ...], ...]
    """Per sub-reward, the cut points q of the indicators 1{r_k <= q}."""
    names: tuple[str, ...]
    """Name of every feature."""

    @staticmethod
    def fit(model: ResponseModel, kind: str = "quantiles",
            levels: Sequence[float] = QUANTILE_LEVELS) -> Features:
        """Cut points from the design's pooled returns (the model's, never a player's)."""
        if kind == "returns":
            return Features("returns", (), tuple(model.subreward_names))
        flat = model.returns.reshape(-1, model.returns.shape[2])
        cuts, names = [], []
        for k, name in enumerate(model.subreward_names):
            q = np.unique(np.quantile(flat[:, k], list(levels)))
            q = q[q < flat[:, k].max()]  # a cut at the maximum is always 1: no information
            cuts.append(tuple(float(x) for x in q))
            names += [f"{name}<={x:.4g}" for x in q]
        return Features("quantiles", tuple(cuts), tuple(names))

    def __call__(self, returns: np.ndarray) -> np.ndarray:
        r = np.asarray(returns, np.float64)
        if self.kind == "returns":
            return r
        cols = [r[..., k:k + 1] <= np.asarray(q) for k, q in enumerate(self.thresholds)]
        return np.concatenate(cols, axis=-1).astype(np.float32)  # 0/1, exact in float32


def player_stats(returns: np.ndarray | Sequence[np.ndarray], k: int,
                 features: Features) -> PlayerStats:
    """Validate raw returns ((P, N, K), or one (n_i, K) array per player) and summarise their
    features; NaN/inf, a player without episodes and a wrong K raise ValueError naming the
    player. A (P, N, K) array is summarised in one vectorised pass."""
    if isinstance(returns, np.ndarray) and returns.ndim == 3:
        r = np.asarray(returns, np.float64)
        if r.shape[2] != k or r.shape[1] == 0 or r.shape[0] == 0:
            raise ValueError(f"returns have shape {r.shape}, expected (players, n >= 1, {k})")
        bad = ~np.isfinite(r).all(axis=(1, 2))
        if bad.any():
            raise ValueError(f"player {int(np.argmax(bad))}: returns contain NaN or infinite "
                             f"values ({int(bad.sum())} players in all)")  # fmt: skip
        f = features(r)
        n = f.shape[1]
        mean = f.mean(axis=1, dtype=np.float64)
        if features.kind == "returns":
            d = f - mean[:, None]
            cov = np.matmul(np.swapaxes(d, 1, 2), d) / max(n - 1, 1)
        else:  # 0/1 indicators: float32 products are exact counts (up to 2^24 episodes)
            m2 = np.matmul(np.swapaxes(f, 1, 2), f).astype(np.float64)
            cov = (m2 - n * mean[:, :, None] * mean[:, None, :]) / max(n - 1, 1)
        return PlayerStats(mean, cov, np.full(len(f), n, np.int64))
    players = [np.asarray(x, np.float64) for x in returns]
    if not players:
        raise ValueError("no players given")
    for i, x in enumerate(players):
        if x.ndim != 2 or x.shape[1] != k:
            raise ValueError(f"player {i}: returns have shape {x.shape}, expected (n, {k})")
        if len(x) == 0:
            raise ValueError(f"player {i}: no episodes")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"player {i}: returns contain NaN or infinite values")
    parts = [player_stats(x[None], k, features) for x in players]
    return PlayerStats(np.concatenate([p.mean for p in parts]),
                       np.concatenate([p.cov for p in parts]),
                       np.concatenate([p.count for p in parts]))  # fmt: skip
