"""How well recovered reward weights match the true ones (Sections 4.1.3, 4.2.4, Appendix D).

* :func:`skl`: symmetric KL (Jeffreys) divergence between weight vectors, Figure 2 (middle);
* :func:`skl_baseline`: its value for the naive prediction 1/K, E_{p~Dir(alpha)} sKL(p, 1/K);
* :func:`pearson`, :func:`mae`, :func:`per_subreward`: the Derk numbers (rho = 0.9, MAE 0.08);
* :func:`regret`, :func:`normalised_regret`: Appendix D, the ground-truth return of the policy
  played with the recovered weights, raw and relative to playing the true weights.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

SKL_EPS = 1e-6
"""Floor for weights before the logs of :func:`skl`. A weight of exactly 0 (a one-hot truth,
or a softmax that underflowed) would make the divergence infinite; clipping at 1e-6 and
renormalising caps a single zero's contribution at about log(1e6) ~ 14 instead and changes
weights above ~1e-4 by a negligible amount."""


def _simplex_floor(p: np.ndarray, eps: float) -> np.ndarray:
    p = np.maximum(np.asarray(p, dtype=np.float64), eps)
    return p / p.sum(axis=-1, keepdims=True)


def skl(p: np.ndarray, q: np.ndarray, eps: float = SKL_EPS) -> np.ndarray:
    """Jeffreys divergence sum_i p_i log(p_i/q_i) + q_i log(q_i/p_i) = sum_i (p_i - q_i)
    log(p_i / q_i) over the last axis; p and q broadcast. Entries are floored at ``eps`` and
    renormalised first (see :data:`SKL_EPS`). Symmetric, >= 0, 0 iff p == q."""
    p, q = _simplex_floor(p, eps), _simplex_floor(q, eps)
    return np.sum((p - q) * (np.log(p) - np.log(q)), axis=-1)


def skl_baseline(alpha: float | Sequence[float], num_subrewards: int,
                 samples: int = 100_000, seed: int = 0, eps: float = SKL_EPS) -> float:
    """Monte Carlo E_{p ~ Dir(alpha)} [sKL(p, 1/K)]: the divergence of always predicting the
    uniform weights, the paper's upper reference line in Figure 2 (middle). Seeded."""
    k = int(num_subrewards)
    a = np.broadcast_to(np.asarray(alpha, dtype=np.float64), (k,))
    p = np.random.default_rng(seed).dirichlet(a, size=int(samples))
    return float(np.mean(skl(p, np.full(k, 1.0 / k), eps)))


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of two 1-D samples (NaN if either is constant)."""
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    if x.shape != y.shape or x.size < 2:
        raise ValueError(f"pearson: need two equal-length samples of >= 2, got {x.size}, {y.size}")
    dx, dy = x - x.mean(), y - y.mean()
    denom = np.sqrt(np.sum(dx * dx) * np.sum(dy * dy))
    return float(np.sum(dx * dy) / denom) if denom > 0 else float("nan")


def mae(x: np.ndarray, y: np.ndarray) -> float:
    """Mean absolute error."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    return float(np.mean(np.abs(x - y)))


def per_subreward(true_w: np.ndarray, recovered_w: np.ndarray, names: Sequence[str]
                  ) -> dict[str, dict[str, float]]:
    """{name: {"rho": Pearson, "mae": MAE}} over users for each sub-reward weight, plus
    ``"_all"`` with the mean sKL. ``true_w`` and ``recovered_w`` are (U, K)."""
    t, r = np.asarray(true_w, np.float64), np.asarray(recovered_w, np.float64)
    if t.shape != r.shape or t.ndim != 2 or t.shape[1] != len(names):
        raise ValueError(f"per_subreward: shapes {t.shape} and {r.shape} for {len(names)} names")
    out = {n: {"rho": pearson(t[:, i], r[:, i]) if len(t) > 1 else float("nan"),
               "mae": mae(t[:, i], r[:, i])} for i, n in enumerate(names)}  # fmt: skip
    out["_all"] = {"skl_mean": float(np.mean(skl(t, r)))}
    return out


def regret(returns_hat: np.ndarray, w_gen: np.ndarray) -> float:
    """Appendix D: E_{tau ~ pi(., w_hat)} [r_{w_gen}(tau)], the true-weight return of episodes
    played with the recovered weights. ``returns_hat`` is (N, K) sub-reward returns of those
    episodes; ``w_gen`` the generating weights (K,). Higher is better despite the name."""
    r = np.asarray(returns_hat, np.float64)
    return float(np.mean(r @ np.asarray(w_gen, np.float64)))


def normalised_regret(r_hat: float, r_gen: float) -> float:
    """Appendix D's normalised regret: 1 = as good as the policy played with the true
    weights, < 1 worse, > 1 better; increasing in ``r_hat`` for either sign of the returns.

    ``r_hat`` = E_{pi(w_hat)}[r_wgen], ``r_gen`` = E_{pi(w_gen)}[r_wgen]. The paper writes
    (r_hat / r_gen)^-1 = r_gen / r_hat because its navigation returns are negative: there a
    worse policy has a *more* negative r_hat and the ratio drops below 1. For positive
    returns (e.g. Derk's damage) the same ordering needs r_hat / r_gen, which is used when
    r_gen > 0. Edge cases: r_gen < 0 <= r_hat (better than the reference by an unbounded
    factor) gives inf; r_gen == 0 gives NaN (no scale to normalise by).
    """
    r_hat, r_gen = float(r_hat), float(r_gen)
    if r_gen > 0:
        return r_hat / r_gen
    if r_gen < 0:
        return r_gen / r_hat if r_hat < 0 else float("inf")
    return float("nan")


def interval_scores(truth: np.ndarray, estimate: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray) -> dict[str, float]:
    """Accuracy and calibration of one weight over players: Pearson rho and MAE of the point
    estimates, the share of true values inside their intervals and the intervals' mean
    width (all arrays (U,))."""
    t, lo, hi = np.asarray(truth, float), np.asarray(lower, float), np.asarray(upper, float)
    return {"rho": pearson(t, estimate) if len(t) > 1 else float("nan"),
            "mae": mae(t, estimate), "coverage": float(np.mean((t >= lo) & (t <= hi))),
            "width": float(np.mean(hi - lo))}


def mean_scores(truth: np.ndarray, estimate: np.ndarray, lower: np.ndarray | None = None,
                upper: np.ndarray | None = None) -> dict[str, float]:
    """:func:`interval_scores` of each of the K weights (arrays (U, K)), averaged over the
    K: rho and MAE, and coverage and width where intervals are given."""
    k = truth.shape[1]
    lo = estimate if lower is None else lower
    hi = estimate if upper is None else upper
    per = [interval_scores(truth[:, i], estimate[:, i], lo[:, i], hi[:, i]) for i in range(k)]
    keys = ("rho", "mae") if lower is None else ("rho", "mae", "coverage", "width")
    return {key: float(np.mean([p[key] for p in per])) for key in keys}
