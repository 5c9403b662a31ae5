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
  by the model's F (S averaged over the design) in every direction: the eigenvalues of
  F^-1/2 Sigma_i F^-1/2 are clipped at 1. A player noisier than the policy widens their own
  interval; a player quieter than it never narrows it below the policy's own randomness.
  ``covariance="pooled"`` uses F for everyone (the measurements' estimator).
* misfit (``misfit="scale"``): D moments against K - 1 free weights over-identify w; a
  player no w reproduces (a minimum distance far above its D - K + 1 degrees of freedom,
  e.g. a player who is not the policy) has their likelihood flattened by that ratio.
* m(w) between design points: the lowest polynomial degree (3 up to ``max_degree``) whose
  lack of fit to the design means is within chance, else straight lines (K = 2).
* posterior: a uniform prior on the simplex, evaluated exactly on a lattice (K <= 3; 201
  points of w_0 for K = 2), or on ``samples`` seeded uniform draws on the simplex for
  K > 3 (a self-normalised Monte Carlo posterior). Reported: the posterior mean, sd, the
  shortest ``level`` credible interval of each weight's marginal (a weight at 0 or 1 is
  covered, which an equal-tailed interval never does), and ``wide`` where an interval is
  wider than ``wide_width`` (the policy cannot tell those w apart at this player's n).
* rationality levels: response models of the policy sampling its actions and acting
  greedily are inferred jointly (:class:`AmortisedEstimator`), with each level's posterior
  probability per player.

All players are one numpy batch (``chunk`` players at a time, to bound memory). Every step
acts row by row: matrix products of a player's row with fixed tables (each output element
its own dot product), batched LAPACK on D x D matrices, and quantiles searched with exact
row offsets, so a player's result does not depend on which players share the batch: shards
give identical numbers (tested, and checked on a million players by
``benchmarks/bench_amortised.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from irl.design import poly_features, simplex_lattice
from irl.intervals import credible_interval
from irl.player_stats import QUANTILE_LEVELS, Features, PlayerStats, player_stats
from irl.response import ResponseModel
from irl.seeds import SeedTag

__all__ = ["AmortisedConfig", "AmortisedEstimator", "Features", "PlayerStats", "Posterior",
           "infer_returns", "player_stats"]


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
    """Credible intervals: ``"hpd"`` (the shortest interval holding ``level``: the highest
    posterior density one for a one-peaked posterior) or ``"equal-tailed"``."""
    divisions: int | None = None
    """Lattice divisions of the posterior's support for K <= 3 (default 200 for K = 2, a
    step of 0.005, about a tenth of the narrowest posterior sd measured; 60 for K = 3)."""
    samples: int = 4096
    """Support points drawn uniformly on the simplex for K > 3."""
    level: float = 0.9
    """Credible level of the intervals."""
    covariance: str = "sandwich"
    """``"sandwich"`` (each player's own spread, floored by the model's) or ``"pooled"``."""
    floor: str = "pooled"
    """Floor of the sandwich: ``"pooled"`` (S averaged over the design) or ``"local"`` (S(w)
    averaged over a first pass's posterior: a second pass, and no better calibrated on the
    validation populations)."""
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
    rationality: np.ndarray
    """(P, R) posterior probability of each rationality level (columns: ``levels``)."""
    level: float
    """Credible level of the intervals."""
    levels: tuple[str, ...] = ("sampled",)
    """Rationality level of each response model: how the policy chose its actions."""

    ARRAYS = ("mean", "sd", "lower", "upper", "wide", "count", "rationality")

    def select(self, index: slice | np.ndarray) -> Posterior:
        return replace(self, **{f: getattr(self, f)[index] for f in self.ARRAYS})

    @staticmethod
    def concat(parts: Sequence[Posterior]) -> Posterior:
        return replace(parts[0], **{f: np.concatenate([getattr(p, f) for p in parts])
                                    for f in Posterior.ARRAYS})  # fmt: skip


def support(k: int, config: AmortisedConfig) -> np.ndarray:
    """The points the posterior is evaluated on: a lattice (K <= 3) or uniform draws."""
    if k <= 3:
        return simplex_lattice(k, config.divisions or (200 if k == 2 else 60))
    seq = np.random.SeedSequence(config.seed, spawn_key=(SeedTag.SIMPLEX_GRID,))
    rng = np.random.default_rng(seq)
    return rng.dirichlet(np.ones(k), size=config.samples)


@dataclass(frozen=True)
class _Tables:
    """The response model's features evaluated once on the support."""

    w: np.ndarray  # (M, K) support points
    m: np.ndarray  # (M, D) m(w)
    s: np.ndarray  # (M, D, D) S(w)
    pooled: np.ndarray  # (D, D) S averaged over the design
    model_err: np.ndarray  # (D, D) estimation error of m, averaged over the support
    quad: np.ndarray  # (M, T) rows [m_a m_b (a <= b), m, 1] of the expanded quadratic form
    order: list[np.ndarray]  # per weight: support indices sorted by that weight
    bins: list[tuple[np.ndarray, np.ndarray]]  # per weight: its distinct values, where each
    # starts in ``order`` (support points sharing a value form one bin of the marginal)
    levels: int = 1  # rationality levels: the support is R consecutive copies of the w grid


def choose_smoother(fm: ResponseModel, config: AmortisedConfig) -> tuple[ResponseModel, float]:
    """The smoother of the features' response, and the factor (chi2 / dof, at least 1) by
    which its lack of fit inflates the model's estimation error."""
    if config.smoother != "auto":
        fm = replace(fm, smoother=config.smoother)
        chi2, dof = fm.lack_of_fit()
        return fm, max(1.0, chi2 / dof) if dof > 0 else 1.0
    k, best = fm.design.shape[1], None
    for degree in range(3, config.max_degree + 1):
        if poly_features(fm.design[:1], degree).shape[1] >= len(fm.design):
            break  # no degrees of freedom left to judge the fit by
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


def _tables(models: Sequence[ResponseModel], features: Features, config: AmortisedConfig
            ) -> tuple[_Tables, list[ResponseModel]]:
    """The support (every w once per rationality level) and each model's features there."""
    w = support(models[0].design.shape[1], config)
    dim = len(features.names)
    ms, ss, pooled, err, smoothed = [], [], [], [], []
    for model in models:
        fm = replace(model, returns=features(model.returns).astype(np.float64),
                     subreward_names=features.names)
        fm, inflate = choose_smoother(fm, config)
        smoothed.append(fm)
        ms.append(fm.mean(w))
        ss.append(fm.cov(w))
        pooled.append(fm.pooled_cov())
        err.append(inflate * fm.mean_error_cov(w).mean(axis=0) if config.model_error
                   else np.zeros((dim, dim)))  # fmt: skip
    pool = np.mean(pooled, axis=0)
    # A small ridge, relative to each feature's own variance: indicators can be collinear.
    ridge = np.diag(1e-3 * np.diag(pool) + 1e-12)
    w_all = np.tile(w, (len(models), 1))
    order = [np.argsort(w_all[:, k], kind="stable") for k in range(w.shape[1])]
    bins = []
    for k, o in enumerate(order):
        # Lattice values repeat exactly; random (K > 3) support is binned to 1/200.
        v = w_all[o, k] if w.shape[1] <= 3 else np.round(w_all[o, k] * 200) / 200
        starts = np.flatnonzero(np.r_[True, np.diff(v) > 1e-12])
        bins.append((v[starts], starts))
    m = np.concatenate(ms)
    ia, ib, _ = _sym_pairs(dim)
    quad = np.concatenate([m[:, ia] * m[:, ib], m, np.ones((len(m), 1))], axis=1)
    tables = _Tables(w_all, m, np.concatenate(ss) + ridge, pool + ridge, np.mean(err, axis=0),
                     quad, order, bins, len(models))  # fmt: skip
    return tables, smoothed


def _policy_spread(model: ResponseModel, ensemble: list[ResponseModel], features: Features,
                   config: AmortisedConfig) -> np.ndarray:
    """(D, D) how far other, independently trained policies' feature expectations lie from
    this policy's, ``mean_j mean_w (m_j(w) - m(w))(m_j(w) - m(w))^T``: the part of a real
    player's returns that no w of this one policy explains (0 without an ensemble).

    A player is not the policy: at best another policy trained the same way. The spread of
    such policies around the one inferred with is added to every player's covariance, so the
    intervals cover that misspecification too."""
    dim = len(features.names)
    if not ensemble:
        return np.zeros((dim, dim))
    for other in ensemble:
        model.check(subreward_names=other.subreward_names, env_config=other.env_config,
                    where="response models of the ensemble")  # fmt: skip
        if other.design.shape[1] != model.design.shape[1]:
            raise ValueError("ensemble response models must have the same K")
        if other.policy_sha256 == model.policy_sha256:
            raise ValueError("an ensemble member is the policy itself: give other policies")
    w = support(model.design.shape[1], config)

    def means(m: ResponseModel) -> np.ndarray:
        fm = replace(m, returns=features(m.returns).astype(np.float64),
                     subreward_names=features.names)
        return choose_smoother(fm, config)[0].mean(w)

    base = means(model)
    d = np.stack([means(m) - base for m in ensemble])  # (J, M, D)
    return np.einsum("jma,jmb->ab", d, d) / (d.shape[0] * d.shape[1])


def _floored(own: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(P, D, D): ``own`` with every eigenvalue relative to ``floor`` raised to >= 1."""
    low = np.linalg.cholesky(floor)
    inv = np.linalg.inv(low)
    white = inv @ own @ np.swapaxes(inv, -1, -2)
    vals, vecs = np.linalg.eigh(0.5 * (white + np.swapaxes(white, -1, -2)))
    core = (vecs * np.maximum(vals, 1.0)[:, None, :]) @ np.swapaxes(vecs, 1, 2)
    return low @ core @ np.swapaxes(low, -1, -2)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, M) a @ b.T by numpy's own loops, never BLAS: BLAS kernels sum a row's products in
    an order that depends on where the row sits in the batch (measured: 1e-13 apart), which
    would make shards differ."""
    return np.einsum("pt,mt->pm", a, b, optimize=False)


def _sym_pairs(dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index pairs a <= b of a symmetric D x D matrix and their multiplicity (1 or 2)."""
    ia, ib = np.triu_indices(dim)
    return ia, ib, np.where(ia == ib, 1.0, 2.0)


def _log_likelihood(t: _Tables, mean: np.ndarray, prec: np.ndarray) -> np.ndarray:
    """(P, M): -0.5 (rbar - m)' A (rbar - m) for every player and support point, expanded as
    rbar'A rbar - 2 rbar'A m + m'A m so that it is one matrix product of a per-player row
    with a fixed table (each output element is its own dot product over the same terms in
    the same order, whichever players share the batch)."""
    ia, ib, mult = _sym_pairs(mean.shape[1])
    am = np.einsum("pab,pb->pa", prec, mean)
    rows = np.concatenate([prec[:, ia, ib] * mult, -2.0 * am,
                           np.einsum("pa,pa->p", am, mean)[:, None]], axis=1)  # fmt: skip
    q = _rowdot(rows, t.quad)
    return -0.5 * np.maximum(q, 0.0)


def _normalise(logp: np.ndarray) -> np.ndarray:
    p = np.exp(logp - logp.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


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
            floor = _rowdot(first, t.s.reshape(len(t.s), -1).T).reshape(p_count, dim, dim)
        shrunk = (nu0 * floor + (n - 1.0) * stats.cov) / np.maximum(nu0 + n - 1.0, 1e-12)
        post = _posterior_of(t, stats, _floored(shrunk, floor), config.misfit)
    mean, second = _rowdot(post, t.w.T), _rowdot(post, (t.w**2).T)
    lower, upper = np.zeros((p_count, k)), np.zeros((p_count, k))
    for j in range(k):
        if k == 2 and j == 1:  # w_1 = 1 - w_0: its interval mirrors w_0's
            lower[:, 1], upper[:, 1] = 1.0 - upper[:, 0], 1.0 - lower[:, 0]
            continue
        vals, starts = t.bins[j]
        marg = post[:, t.order[j]]
        if len(starts) < len(t.w):  # support points sharing a value of w_j form one bin
            marg = np.add.reduceat(marg, starts, axis=1)
        lower[:, j], upper[:, j] = credible_interval(marg, vals, config.level, config.interval)
    wide = (upper - lower).max(axis=1) > config.wide_width
    rationality = post.reshape(p_count, t.levels, -1).sum(axis=2)
    return Posterior(mean, np.sqrt(np.maximum(second - mean**2, 0.0)), lower, upper, wide,
                     stats.count.copy(), rationality, config.level)  # fmt: skip


def level_name(model: ResponseModel) -> str:
    """The rationality level a response model was simulated at: ``"greedy"``,
    ``"sampled"``, or ``"random0.25"`` for a rate of random actions 0.25."""
    if model.info.get("deterministic"):
        return "greedy"
    eps = float(model.info.get("epsilon", 0.0))
    return f"random{eps:g}" if eps > 0 else "sampled"


class AmortisedEstimator:
    """Response models made ready for inference: features fitted, tables evaluated once.

    Several models of one policy at different rationality levels (the policy sampling its
    actions, or acting greedily: ``python -m irl.response --deterministic``) are inferred
    jointly: the support is every (level, w) pair under a uniform prior, the w posterior is
    the mixture over levels, and ``Posterior.rationality`` says how likely each level is.
    A greedy player is then compared with the greedy policy instead of being forced onto
    the sampling policy's returns (which biases w and undercovers it).
    """

    def __init__(self, model: ResponseModel | Sequence[ResponseModel],
                 config: AmortisedConfig = AmortisedConfig(),
                 ensemble: Sequence[ResponseModel] = ()) -> None:
        models = [model] if isinstance(model, ResponseModel) else list(model)
        if not models:
            raise ValueError("no response model given")
        for other in models[1:]:
            models[0].check(subreward_names=other.subreward_names, env_config=other.env_config,
                            where="response models of different levels")  # fmt: skip
            if other.policy_sha256 != models[0].policy_sha256:
                raise ValueError("response models of different policies cannot be combined")
            if other.design.shape[1] != models[0].design.shape[1]:
                raise ValueError("response models with different K cannot be combined")
        self.models, self.model, self.config = models, models[0], config
        self.levels = tuple(level_name(m) for m in models)
        if len(set(self.levels)) != len(self.levels):
            raise ValueError(f"two response models of the same level: {self.levels}")
        self.features = Features.fit(models[0], config.features, config.levels)
        self.tables, smoothed = _tables(models, self.features, config)
        self.smoothed = smoothed[0]
        self.policy_spread = _policy_spread(models[0], list(ensemble), self.features, config)
        self.tables = replace(self.tables, model_err=self.tables.model_err + self.policy_spread)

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
        post = Posterior.concat([_chunk(self.tables, stats.select(slice(i, i + step)),
                                        self.config)
                                 for i in range(0, len(stats.count), step)])  # fmt: skip
        return replace(post, levels=self.levels)

    def __call__(self, returns: np.ndarray | Sequence[np.ndarray],
                 subreward_names: Sequence[str] | None = None) -> Posterior:
        return self.infer(self.stats(returns, subreward_names))


def infer_returns(model: ResponseModel | Sequence[ResponseModel],
                  returns: np.ndarray | Sequence[np.ndarray],
                  subreward_names: Sequence[str] | None = None,
                  config: AmortisedConfig = AmortisedConfig()) -> Posterior:
    """Every player's posterior from raw episode returns ((P, N, K) or one (n_i, K) array
    per player); ``subreward_names`` (the demos') must equal the model's."""
    return AmortisedEstimator(model, config)(returns, subreward_names)
