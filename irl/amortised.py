"""Amortised population IRL: every player's posterior over w from one shared response model.

The contextual policy is the same for every player, so its response m(w) = E_pi(w)[phi] and
per-episode covariance S(w) (:mod:`irl.response`, simulated once) are all a player's
episodes need to be compared with: no per-player simulation. For a player with n episodes,
mean feature vector rbar and sample covariance S_i:

* features (``features="quantiles"``, the default): per sub-reward, the indicators
  1{r_k <= q} at the design's pooled ``levels`` quantiles of r_k, so rbar is the player's
  empirical distribution of each return at a few cut points. The mean return alone wastes
  most of the information: on the shipped policy r_dmg is bimodal (a body near -3 to -9
  and rare episodes near -100 that dominate its variance), and the standard-error floor of
  one player at 64 episodes, sqrt(1 / (64 J(w))) with J the Fisher information of the
  matched moments, falls from 0.129 (mean returns) to 0.056 (these indicators), computed
  on the response model alone. ``features="returns"`` matches the mean returns.
* likelihood (moment matching): rbar ~ N(m(w), V_i), V_i = Sigma_i / n + C, with one
  covariance Sigma_i per player that does not vary with w, and C the response model's own
  estimation error of m (averaged over w). We match the mean rather than treat each episode
  as N(m(w), S(w)): the per-episode returns are far from Gaussian, and the log-determinant
  and trace terms of a w-dependent S(w) pull every player towards where the returns vary
  least (measured on the shipped policy: rho 0.75 and 90% coverage 0.42 for that
  likelihood, against 0.91 and 0.91 for moment matching). rbar itself is close to Gaussian
  by the central limit theorem at the tens of episodes a player has.
* Sigma_i (``covariance="sandwich"``, the default): the player's own episode spread, shrunk
  towards the model for few episodes, ``(nu0 F + (n - 1) S_i) / (nu0 + n - 1)``, and floored
  by the model's F in every direction (eigenvalues of F^-1/2 Sigma_i F^-1/2 clipped at 1). F
  is S(w) averaged over a first pass's posterior (``floor="local"``). A player noisier than
  the policy widens their own interval; a player quieter than it never narrows it below what
  the policy's own randomness allows. ``covariance="pooled"`` uses F = S averaged over the
  design for everyone (the measurements' estimator).
* posterior: a uniform prior on the simplex, evaluated exactly on a lattice (K <= 3; 401
  points of w_0 for K = 2), or on ``samples`` seeded uniform draws on the simplex for
  K > 3 (a self-normalised Monte Carlo posterior). Reported: the posterior mean, sd,
  marginal ``level`` credible interval per weight, and ``wide`` where any interval is wider
  than ``wide_width`` (the policy cannot tell those w apart at this player's n).

All players are one numpy batch (``chunk`` players at a time, to bound memory); every step
acts row by row (elementwise products and row sums, batched LAPACK on K x K matrices), so a
player's result does not depend on which other players share the batch: shards give
identical numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from irl.response import ResponseModel, simplex_lattice

QUANTILE_LEVELS = (0.1, 0.25, 0.5, 0.75, 0.9)


@dataclass(frozen=True)
class AmortisedConfig:
    """Settings of the amortised posterior."""

    features: str = "quantiles"
    """What is matched: ``"quantiles"`` (indicators at the design's quantiles of every
    sub-reward's return) or ``"returns"`` (the mean return vector)."""
    levels: tuple[float, ...] = QUANTILE_LEVELS
    """Quantile levels of the indicator features."""
    smoother: str = "auto"
    """m(w) between design points: ``"auto"`` (the lowest polynomial degree from 3 to
    ``max_degree`` whose lack of fit is within chance, else straight lines between the
    design points for K = 2), ``"poly"`` (the model's degree) or ``"linear"``."""
    max_degree: int = 6
    """Highest polynomial degree ``"auto"`` tries."""
    interval: str = "hpd"
    """Credible intervals: ``"hpd"`` (highest posterior density) or ``"equal-tailed"``."""
    divisions: int | None = None
    """Lattice divisions of the posterior's support for K <= 3 (default 400 for K = 2,
    60 for K = 3)."""
    samples: int = 4096
    """Support points drawn uniformly on the simplex for K > 3."""
    level: float = 0.9
    """Credible level of the intervals."""
    covariance: str = "sandwich"
    """``"sandwich"`` (each player's own spread, floored by the model's) or ``"pooled"``."""
    floor: str = "local"
    """Floor of the sandwich: ``"local"`` (S(w) averaged over a first pass's posterior) or
    ``"pooled"`` (S averaged over the design)."""
    prior_episodes: float = 4.0
    """nu0: episodes' worth of the model's covariance the player's own is shrunk towards."""
    misfit: str = "scale"
    """``"scale"``: flatten the likelihood of a player whose moments no w reproduces by their
    misfit ratio (min distance / its degrees of freedom, at least 1); ``"none"``."""
    model_error: bool = True
    """Add the response model's estimation error of m(w) to every player's covariance."""
    wide_width: float = 0.5
    """A player is flagged ``wide`` when an interval is wider than this."""
    chunk: int = 8192
    """Players per batch: memory is about 6 x chunk x support points x 8 bytes."""
    seed: int = 0
    """Seed of the K > 3 support points."""

    def __post_init__(self) -> None:
        if self.features not in ("quantiles", "returns"):
            raise ValueError(f"features must be 'quantiles' or 'returns', got {self.features!r}")
        if self.smoother not in ("auto", "poly", "linear"):
            raise ValueError(f"smoother must be 'auto', 'poly' or 'linear', got {self.smoother!r}")
        if self.interval not in ("hpd", "equal-tailed"):
            raise ValueError(f"interval must be 'hpd' or 'equal-tailed', got {self.interval!r}")
        if self.misfit not in ("scale", "none"):
            raise ValueError(f"misfit must be 'scale' or 'none', got {self.misfit!r}")
        if self.covariance not in ("sandwich", "pooled"):
            raise ValueError(f"covariance must be 'sandwich' or 'pooled', got {self.covariance!r}")
        if self.floor not in ("local", "pooled"):
            raise ValueError(f"floor must be 'local' or 'pooled', got {self.floor!r}")
        if not 0 < self.level < 1:
            raise ValueError(f"level must lie in (0, 1), got {self.level}")
        if self.chunk < 1 or self.samples < 2 or self.prior_episodes < 0:
            raise ValueError("chunk >= 1, samples >= 2 and prior_episodes >= 0 are required")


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
class Posterior:
    """Every player's posterior over w."""

    mean: np.ndarray
    """(P, K) posterior mean of w."""
    sd: np.ndarray
    """(P, K) posterior standard deviation of each weight."""
    lower: np.ndarray
    """(P, K) lower end of each weight's credible interval."""
    upper: np.ndarray
    """(P, K) upper end."""
    wide: np.ndarray
    """(P,) bool: some interval is wider than ``AmortisedConfig.wide_width``."""
    count: np.ndarray
    """(P,) episodes each player had."""
    level: float
    """Credible level of the intervals."""

    @staticmethod
    def concat(parts: Sequence[Posterior]) -> Posterior:
        return Posterior(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                           ("mean", "sd", "lower", "upper", "wide", "count")),
                         level=parts[0].level)  # fmt: skip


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
    def fit(model: ResponseModel, config: AmortisedConfig) -> Features:
        """Cut points from the design's pooled returns (the model's, never a player's)."""
        if config.features == "returns":
            return Features("returns", (), tuple(model.subreward_names))
        flat = model.returns.reshape(-1, model.returns.shape[2])
        cuts, names = [], []
        for k, name in enumerate(model.subreward_names):
            q = np.unique(np.quantile(flat[:, k], config.levels))
            q = q[q < flat[:, k].max()]  # a cut at the maximum is always 1: no information
            cuts.append(tuple(float(x) for x in q))
            names += [f"{name}<={x:.4g}" for x in q]
        return Features("quantiles", tuple(cuts), tuple(names))

    def __call__(self, returns: np.ndarray) -> np.ndarray:
        r = np.asarray(returns, np.float64)
        if self.kind == "returns":
            return r
        cols = [r[..., k:k + 1] <= np.asarray(q) for k, q in enumerate(self.thresholds)]
        return np.concatenate(cols, axis=-1).astype(np.float64)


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
        mean = f.mean(axis=1)
        d = f - mean[:, None]
        cov = np.einsum("pnd,pne->pde", d, d) / max(n - 1, 1)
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


def support(k: int, config: AmortisedConfig) -> np.ndarray:
    """The points the posterior is evaluated on: a lattice (K <= 3) or uniform draws."""
    if k <= 3:
        return simplex_lattice(k, config.divisions or (400 if k == 2 else 60))
    rng = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(7,)))
    return rng.dirichlet(np.ones(k), size=config.samples)


@dataclass(frozen=True)
class _Tables:
    """The response model's features evaluated once on the support."""

    w: np.ndarray  # (M, K) support points
    m: np.ndarray  # (M, D) m(w)
    s: np.ndarray  # (M, D, D) S(w)
    pooled: np.ndarray  # (D, D) S averaged over the design
    model_err: np.ndarray  # (D, D) estimation error of m, averaged over the support
    order: list[np.ndarray]  # per weight: support indices sorted by that weight
    bins: list[tuple[np.ndarray, np.ndarray]]  # per weight: its distinct values, where each
    # starts in ``order`` (support points sharing a value form one bin of the marginal)


def choose_smoother(fm: ResponseModel, config: AmortisedConfig) -> tuple[ResponseModel, float]:
    """The smoother of the features' response, and the factor (chi2 / dof, at least 1) by
    which its lack of fit inflates the model's estimation error."""
    if config.smoother != "auto":
        fm = replace(fm, smoother=config.smoother)
        chi2, dof = fm.lack_of_fit()
        return fm, max(1.0, chi2 / dof) if dof > 0 else 1.0
    k, best = fm.design.shape[1], None
    for degree in range(3, config.max_degree + 1):
        cand = replace(fm, smoother="poly", degree=degree)
        chi2, dof = cand.lack_of_fit()
        if dof <= 0:
            break
        best = (cand, max(1.0, chi2 / dof))
        if chi2 <= dof + 2.0 * np.sqrt(2.0 * dof):  # within two sd of chance
            return best
    if k == 2:
        return replace(fm, smoother="linear"), 1.0
    if best is None:
        raise ValueError(f"{len(fm.design)} design points are too few for a cubic response")
    return best


def _tables(model: ResponseModel, features: Features, config: AmortisedConfig
            ) -> tuple[_Tables, ResponseModel]:
    fm = replace(model, returns=features(model.returns), subreward_names=features.names)
    fm, inflate = choose_smoother(fm, config)
    w = support(model.design.shape[1], config)
    pooled = fm.pooled_cov()
    # A small ridge, relative to each feature's own variance: indicators can be collinear.
    ridge = np.diag(1e-3 * np.diag(pooled) + 1e-12)
    dim = len(features.names)
    err = inflate * fm.mean_error_cov(w).mean(axis=0) if config.model_error else np.zeros(
        (dim, dim))  # fmt: skip
    order = [np.argsort(w[:, k], kind="stable") for k in range(w.shape[1])]
    bins = []
    for k, o in enumerate(order):
        # Lattice values repeat exactly; random (K > 3) support is binned to 1/200.
        v = w[o, k] if w.shape[1] <= 3 else np.round(w[o, k] * 200) / 200
        starts = np.flatnonzero(np.r_[True, np.diff(v) > 1e-12])
        bins.append((v[starts], starts))
    return _Tables(w, fm.mean(w), fm.cov(w) + ridge, pooled + ridge, err, order, bins), fm


def _floored(own: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(P, D, D): ``own`` with every eigenvalue relative to ``floor`` raised to >= 1."""
    low = np.linalg.cholesky(floor)
    inv = np.linalg.inv(low)
    white = inv @ own @ np.swapaxes(inv, -1, -2)
    vals, vecs = np.linalg.eigh(0.5 * (white + np.swapaxes(white, -1, -2)))
    core = (vecs * np.maximum(vals, 1.0)[:, None, :]) @ np.swapaxes(vecs, 1, 2)
    return low @ core @ np.swapaxes(low, -1, -2)


def _log_likelihood(t: _Tables, mean: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """(P, M): -0.5 (rbar - m)' A (rbar - m) per player and support point, elementwise so
    each row is computed alone (no BLAS blocking across players)."""
    d = mean[:, None, :] - t.m[None, :, :]  # (P, M, D)
    dim = mean.shape[1]
    q = np.zeros(d.shape[:2])
    for a in range(dim):
        q += prec[:, a, a, None] * d[:, :, a] ** 2
        for b in range(a + 1, dim):
            q += 2.0 * prec[:, a, b, None] * d[:, :, a] * d[:, :, b]
    return -0.5 * q


def _normalise(logp: np.ndarray) -> np.ndarray:
    p = np.exp(logp - logp.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


def _interval(marg: np.ndarray, vals: np.ndarray, config: AmortisedConfig
              ) -> tuple[np.ndarray, np.ndarray]:
    """Ends of each row's credible interval over the sorted values ``vals``. ``"hpd"``: the
    hull of the fewest values holding ``level`` of the mass, so a weight at 0 or 1 (where an
    equal-tailed interval always leaves it out) is covered; ``"equal-tailed"``: quantiles."""
    if config.interval == "equal-tailed":
        cdf = np.cumsum(marg, axis=1)
        alpha, last = 0.5 * (1.0 - config.level), len(vals) - 1
        return (vals[np.minimum((cdf < alpha).sum(axis=1), last)],
                vals[np.minimum((cdf < 1.0 - alpha).sum(axis=1), last)])
    rank_order = np.argsort(-marg, axis=1, kind="stable")
    cum = np.cumsum(np.take_along_axis(marg, rank_order, axis=1), axis=1)
    keep = (cum < config.level).sum(axis=1) + 1  # values needed to reach the level
    ranks = np.empty_like(rank_order)
    np.put_along_axis(ranks, rank_order, np.arange(marg.shape[1])[None, :], axis=1)
    inside = ranks < keep[:, None]
    return (np.where(inside, vals[None, :], np.inf).min(axis=1),
            np.where(inside, vals[None, :], -np.inf).max(axis=1))


def _posterior_of(t: _Tables, stats: PlayerStats, sigma: np.ndarray, misfit: str = "none"
                  ) -> np.ndarray:
    n = stats.count.astype(np.float64)[:, None, None]
    v = sigma / n + t.model_err[None]
    ll = _log_likelihood(t, stats.mean, np.linalg.inv(v))
    if misfit == "scale":
        # Overidentified: D moments, K - 1 free weights. A player the policy cannot
        # reproduce at any w (min distance far above its D - K + 1 degrees of freedom) gets
        # a likelihood flattened by that ratio, as a quasi-likelihood with an estimated
        # dispersion (floored at 1, so a player who fits is left as is).
        dof = max(1, stats.mean.shape[1] - t.w.shape[1] + 1)
        ll = ll / np.maximum(1.0, -2.0 * ll.max(axis=1) / dof)[:, None]
    return _normalise(ll)


def _chunk(t: _Tables, stats: PlayerStats, config: AmortisedConfig) -> Posterior:
    p_count, dim = stats.mean.shape
    k = t.w.shape[1]
    pooled = np.broadcast_to(t.pooled, (p_count, dim, dim))
    if config.covariance == "pooled":
        post = _posterior_of(t, stats, pooled, config.misfit)
    else:
        n = stats.count.astype(np.float64)[:, None, None]
        nu0 = config.prior_episodes
        floor = pooled
        if config.floor == "local":
            # S(w) averaged over the posterior of a first pass on the pooled covariance.
            first = _posterior_of(t, stats, pooled)
            floor = np.stack([np.stack([(first * t.s[:, a, b]).sum(axis=1)
                                        for b in range(dim)], axis=1)
                              for a in range(dim)], axis=1)  # fmt: skip
        shrunk = (nu0 * floor + (n - 1.0) * stats.cov) / np.maximum(nu0 + n - 1.0, 1e-12)
        post = _posterior_of(t, stats, _floored(shrunk, floor), config.misfit)
    mean = np.stack([(post * t.w[:, j]).sum(axis=1) for j in range(k)], axis=1)
    second = np.stack([(post * t.w[:, j] ** 2).sum(axis=1) for j in range(k)], axis=1)
    lower, upper = np.zeros((p_count, k)), np.zeros((p_count, k))
    for j in range(k):
        vals, starts = t.bins[j]
        marg = np.add.reduceat(post[:, t.order[j]], starts, axis=1)  # (P, B) marginal of w_j
        lower[:, j], upper[:, j] = _interval(marg, vals, config)
    wide = (upper - lower).max(axis=1) > config.wide_width
    return Posterior(mean, np.sqrt(np.maximum(second - mean**2, 0.0)), lower, upper, wide,
                     stats.count.copy(), config.level)  # fmt: skip


class AmortisedEstimator:
    """A response model made ready for inference: features fitted, tables evaluated once."""

    def __init__(self, model: ResponseModel, config: AmortisedConfig = AmortisedConfig()):
        self.model, self.config = model, config
        self.features = Features.fit(model, config)
        self.tables, self.smoothed = _tables(model, self.features, config)

    @property
    def num_subrewards(self) -> int:
        return int(self.model.design.shape[1])

    def stats(self, returns: np.ndarray | Sequence[np.ndarray],
              subreward_names: Sequence[str] | None = None) -> PlayerStats:
        """Per-player feature statistics; ``subreward_names`` (the demos') must equal the
        model's."""
        if subreward_names is not None:
            self.model.check(subreward_names=subreward_names, where="response model vs demos")
        return player_stats(returns, self.num_subrewards, self.features)

    def infer(self, stats: PlayerStats) -> Posterior:
        """Every player's posterior, ``config.chunk`` players at a time."""
        dim = len(self.features.names)
        if stats.mean.ndim != 2 or stats.mean.shape[1] != dim:
            raise ValueError(f"player statistics have shape {stats.mean.shape}, expected "
                             f"(players, {dim}) features of this estimator")  # fmt: skip
        if not (np.all(np.isfinite(stats.mean)) and np.all(np.isfinite(stats.cov))):
            raise ValueError("player statistics contain NaN or infinite values")
        if np.any(stats.count < 1):
            raise ValueError("every player needs at least one episode")
        step = self.config.chunk
        return Posterior.concat([_chunk(self.tables, stats.select(slice(i, i + step)),
                                        self.config)
                                 for i in range(0, len(stats.count), step)])  # fmt: skip

    def __call__(self, returns: np.ndarray | Sequence[np.ndarray],
                 subreward_names: Sequence[str] | None = None) -> Posterior:
        return self.infer(self.stats(returns, subreward_names))


def infer_returns(model: ResponseModel, returns: np.ndarray | Sequence[np.ndarray],
                  subreward_names: Sequence[str] | None = None,
                  config: AmortisedConfig = AmortisedConfig()) -> Posterior:
    """Every player's posterior from raw episode returns ((P, N, K) or one (n_i, K) array
    per player); ``subreward_names`` (the demos') must equal the model's."""
    return AmortisedEstimator(model, config)(returns, subreward_names)
