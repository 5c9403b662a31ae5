"""The moment-matching likelihood of the amortised posterior (:mod:`irl.amortised.estimator`'s
docstring gives the model): every player's covariance of their mean features, and the
Gaussian log likelihood of those means at every support point, computed row by row so that
a player's numbers do not depend on which players share the batch."""

from __future__ import annotations

import numpy as np

from irl.amortised.config import AmortisedConfig
from irl.amortised.features import PlayerStats
from irl.amortised.surrogate import SupportTables, sym_pairs

__all__ = ["floored", "log_likelihood_of", "normalise", "player_sigma",
           "quadratic_log_likelihood", "rowdot"]


def floored(own: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(P, D, D): ``own`` with every eigenvalue relative to ``floor`` raised to >= 1."""
    low = np.linalg.cholesky(floor)
    inv = np.linalg.inv(low)
    white = inv @ own @ np.swapaxes(inv, -1, -2)
    vals, vecs = np.linalg.eigh(0.5 * (white + np.swapaxes(white, -1, -2)))
    core = (vecs * np.maximum(vals, 1.0)[:, None, :]) @ np.swapaxes(vecs, 1, 2)
    return low @ core @ np.swapaxes(low, -1, -2)


def rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, M) a @ b.T by numpy's own loops, never BLAS: BLAS kernels sum a row's products in
    an order that depends on where the row sits in the batch (measured: 1e-13 apart), which
    would make shards differ."""
    return np.einsum("pt,mt->pm", a, b, optimize=False)


def quadratic_log_likelihood(t: SupportTables, mean: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """(P, M): -0.5 (rbar - m)' A (rbar - m) for every player and support point, expanded as
    rbar'A rbar - 2 rbar'A m + m'A m so that it is one matrix product of a per-player row
    with a fixed table (each output element is its own dot product over the same terms in
    the same order, whichever players share the batch)."""
    ia, ib, mult = sym_pairs(mean.shape[1])
    am = np.einsum("pab,pb->pa", prec, mean)
    rows = np.concatenate([prec[:, ia, ib] * mult, -2.0 * am,
                           np.einsum("pa,pa->p", am, mean)[:, None]], axis=1)  # fmt: skip
    q = rowdot(rows, t.quad)
    return -0.5 * np.maximum(q, 0.0)


def normalise(logp: np.ndarray) -> np.ndarray:
    p = np.exp(logp - logp.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


def log_likelihood_of(t: SupportTables, stats: PlayerStats, sigma: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The unflattened log likelihood's quadratic part on the support, -q / 2 (P, M), the
    players' precisions (with the model error averaged over the support) and, where the
    model error is read at each point (``t.err_at``), the log-determinants (P, M)."""
    n = stats.count.astype(np.float64)[:, None, None]
    prec = np.linalg.inv(sigma / n + t.model_err[None])
    if t.err_at is None:
        return quadratic_log_likelihood(t, stats.mean, prec), prec, None
    ll, logdet = np.empty((len(n), len(t.w))), np.empty((len(n), len(t.w)))
    step = 8  # players at a time: memory 8 x M x D^2
    for i in range(0, len(n), step):
        v = (sigma[i:i + step] / n[i:i + step])[:, None] + t.err_at[None]
        d = stats.mean[i:i + step, None, :] - t.m[None]
        ll[i:i + step] = -0.5 * np.maximum(np.einsum("pma,pmab,pmb->pm", d, np.linalg.inv(v), d,
                                                     optimize=False), 0.0)  # fmt: skip
        logdet[i:i + step] = np.linalg.slogdet(v)[1]
    return ll, prec, logdet


def player_sigma(t: SupportTables, stats: PlayerStats, config: AmortisedConfig) -> np.ndarray:
    """(P, D, D) every player's per-episode covariance (``config.covariance``)."""
    p_count, dim = stats.mean.shape
    pooled = np.broadcast_to(t.pooled, (p_count, dim, dim))
    if config.covariance == "pooled":
        return pooled
    n = stats.count.astype(np.float64)[:, None, None]
    nu0 = config.prior_episodes
    floor = pooled
    if config.floor == "local":
        # S(w) averaged over the posterior of a first pass on the pooled covariance.
        first = normalise(log_likelihood_of(t, stats, pooled)[0])
        floor = rowdot(first, t.s.reshape(len(t.s), -1).T).reshape(p_count, dim, dim)
    shrunk = (nu0 * floor + (n - 1.0) * stats.cov) / np.maximum(nu0 + n - 1.0, 1e-12)
    return floored(shrunk, floor)
